"""Deadband compensation: the motion that the motors' stiction would swallow, sent in
whole quanta of the slowest speed they turn at.

A motor whose reference stays below its deadband d does not turn (harness.motor's
model: stiction holds the shaft until the reference exceeds d, then it follows the
reference). Near the goal eq. 7's command is proportional to the error, so the robot
stops where the command falls below d, at an error of about d/λ.

Lifting each slow request to ±d (the dead zone's inverse) reaches the goal but is a
relay: its gain d/|x| grows without bound as the request x shrinks, and with a dead
time in the loop it holds the robot in a limit cycle about s*. Here
a shaft asked for less than d rests, and the motion it was asked for is owed: a
period's request adds x·Ts to the shaft's debt, and once the debt reaches half a
quantum (d·Ts/2) the shaft turns at ±d for that period and the quantum is paid off.
The shaft's mean speed is the request (a first-order sigma-delta modulator), so the
loop keeps eq. 7's gain; the motion lags the request by at most half a quantum
(0.6 mrad at the pan for d = 0.008 rad/s: 0.3 px), and a request that changes sign
about zero, as pixel noise at the goal makes it, mostly cancels in the debt instead
of stepping the robot to and fro. A request of at least d is sent as it is and
clears the debt.

Shaft speeds are those of eq. 1's differential drive: the wheels' (v ∓ sω/2)/r and
the pan's ϖ.
"""

from __future__ import annotations

import math

import numpy as np


class DeadbandCompensator:
    """The command's shaft speeds (left wheel, right wheel, pan) through the deadband
    ``d`` (rad/s), one period of ``Ts`` at a time; its state is each shaft's debt (rad)."""

    def __init__(self, d: float, wheel_radius: float, wheel_separation: float, Ts: float):
        self.d, self.r, self.s, self.Ts = d, wheel_radius, wheel_separation, Ts
        self.debt = np.zeros(3)

    def reset(self) -> None:
        self.debt[:] = 0.0

    def shaft(self, i: int, x: float) -> float:
        """The reference sent to shaft ``i`` for a request of ``x`` rad/s."""
        if abs(x) >= self.d:
            self.debt[i] = 0.0
            return x
        self.debt[i] += x * self.Ts
        if abs(self.debt[i]) < 0.5 * self.d * self.Ts:
            return 0.0
        sent = math.copysign(self.d, self.debt[i])
        self.debt[i] -= sent * self.Ts
        return sent

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(v, ω, ϖ) to send for the request ``q``."""
        v, omega, varpi = (float(x) for x in q)
        r, s = self.r, self.s
        left = self.shaft(0, (v - 0.5 * s * omega) / r)
        right = self.shaft(1, (v + 0.5 * s * omega) / r)
        return np.array([0.5 * r * (left + right), r * (right - left) / s, self.shaft(2, varpi)])
