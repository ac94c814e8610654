"""Pan backlash compensation: the play taken up when the pan's command reverses.

Between the pan motor (its encoder) and the platform there is play b: after the motor
reverses, it turns b before the platform follows. The image loop sees the platform
stand still, asks for more, and once the play is taken up the platform overshoots:
with a dead time in the loop, the robot hunts about s*. The compensation is the play's inverse: when the command's sign changes, the
motor is sent b more (b/2 on the first command, the motor's place in the play being
unknown), at up to the pan's speed bound, spread over as many periods as that takes.
The prediction over the dead time (harness.control.predictor) is given the command
without it, the platform's motion.
"""

from __future__ import annotations

import math


class BacklashCompensator:
    """The pan's command through a play of ``b`` (rad), one period of ``Ts`` at a time,
    at most ``varpi_max`` (rad/s) in all."""

    def __init__(self, b: float, Ts: float, varpi_max: float):
        self.b, self.Ts, self.varpi_max = b, Ts, varpi_max
        self.reset()

    def reset(self) -> None:
        self.side = 0.0      # the sense the motor last drove the platform in (0: not yet known)
        self.owed = 0.0      # rad of play still to take up, signed

    def __call__(self, varpi: float) -> float:
        """The motor's speed for the platform speed ``varpi``; the take-up is ``varpi``'s
        difference from it."""
        if varpi != 0.0 and math.copysign(1.0, varpi) != self.side:
            sense = math.copysign(1.0, varpi)
            # across the play: all of it from the far side, less what a take-up still
            # owed has not crossed; half of it the first time
            self.owed = sense * (self.b - abs(self.owed) if self.side else 0.5 * self.b)
            self.side = sense
        if self.owed == 0.0:
            return varpi
        room = max(0.0, self.varpi_max - abs(varpi))
        extra = max(-room, min(room, self.owed / self.Ts))
        self.owed = 0.0 if abs(self.owed - extra * self.Ts) < 1e-15 else self.owed - extra * self.Ts
        return varpi + extra
