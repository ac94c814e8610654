"""Per-stage wall time of the loop's ticks (for ``harness bench``, the summary and a
campaign's runs)."""

from __future__ import annotations

import math

#: stages named so are the simulator's own calls (PyBullet's physics, render, rays,
#: contacts): everything else in a tick is the harness's work
SIMULATOR_PREFIX = "pb_"


class Stages:
    """Accumulated seconds per named stage; ``ticks`` counts loop periods."""

    def __init__(self):
        self.total: dict[str, float] = {}
        self.ticks = 0

    def add(self, name: str, seconds: float) -> None:
        self.total[name] = self.total.get(name, 0.0) + seconds

    def per_tick_ms(self) -> dict[str, float]:
        n = max(self.ticks, 1)
        return {k: round(1e3 * v / n, 4) for k, v in sorted(self.total.items())}


def simulator_ms(per_tick: dict[str, float]) -> float:
    """The simulator's calls in a tick (ms), from ``Stages.per_tick_ms``."""
    return sum(v for k, v in per_tick.items() if k.startswith(SIMULATOR_PREFIX))


def harness_ms(tick_ms: float | None, per_tick: dict[str, float]) -> float:
    """The harness's own work in a tick (ms): the tick's wall time less the simulator's
    calls (perception, control, the sensor models, ground truth, logging, the loop).
    NaN without a tick time, and for a backend with no simulator stages (the
    kinematic one integrates its plant inside the loop: there is no split to make)."""
    sim = simulator_ms(per_tick)
    if tick_ms is None or not math.isfinite(tick_ms) or not any(k.startswith(SIMULATOR_PREFIX) for k in per_tick):
        return math.nan
    return tick_ms - sim
