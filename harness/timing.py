"""Per-stage wall time of the loop's ticks (for ``harness bench`` and the summary)."""

from __future__ import annotations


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
