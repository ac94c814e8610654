"""Failures grouped by mechanism, so that a person reads distinct failure modes.

A failure's mechanism is (outcome, the supervisor's phase, the obstacle involved),
all read from its trace at the moment that decides it: the period of least
clearance for a collision, the last period otherwise.

- phase: which controllers were blended in then (eq. 18): ``vs`` (μ_oa = μ_ob = 0),
  ``oa``, ``ob`` or ``oa+ob``;
- obstacle: the kind of the nearest one to the robot then (``cylinder``, ``box``,
  ``wall``: a box of the base scenario; ``none``). Its rank along the start→target
  line (``cylinder#2``: the second met) is recorded with each failure, not in the
  key: one mechanism met at another obstacle of a layout is the same mechanism.
"""

from __future__ import annotations

import math

import numpy as np

from harness.scenario import Scenario
from harness.trace import TRACE_COLUMNS

_COL = {c: i for i, c in enumerate(TRACE_COLUMNS)}


def _cell(row, name: str) -> float:
    v = row[_COL[name]]
    return float(v) if v != "" else math.nan


def _moment(rows, outcome: str) -> int:
    if outcome == "collision":
        clear = [_cell(r, "clearance_m") for r in rows]
        clear = [c if math.isfinite(c) else math.inf for c in clear]
        return int(np.argmin(clear))
    return len(rows) - 1


def _phase(row) -> str:
    oa, ob = _cell(row, "mu_oa") > 0, _cell(row, "mu_ob") > 0
    return "oa+ob" if oa and ob else "oa" if oa else "ob" if ob else "vs"


def _box_gap(b, x: float, y: float) -> float:
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    lx, ly = c * (x - b.x) + s * (y - b.y), -s * (x - b.x) + c * (y - b.y)
    dx, dy = abs(lx) - 0.5 * b.size_x, abs(ly) - 0.5 * b.size_y
    return math.hypot(max(dx, 0.0), max(dy, 0.0)) + min(max(dx, dy), 0.0)


def _obstacle(sc: Scenario, base_boxes: int, x: float, y: float) -> str:
    """The nearest obstacle to M at (x, y), named by kind and rank along the line."""
    sx, sy = sc.start.x, sc.start.y
    tx, ty, _ = sc.target.position
    L = math.hypot(tx - sx, ty - sy) or 1.0
    ux, uy = (tx - sx) / L, (ty - sy) / L
    found = [("cylinder", math.hypot(x - c.x, y - c.y) - c.radius, (c.x - sx) * ux + (c.y - sy) * uy)
             for c in sc.obstacles]
    for i, b in enumerate(sc.boxes):
        kind = "wall" if i < base_boxes else "box"
        found.append((kind, _box_gap(b, x, y), (b.x - sx) * ux + (b.y - sy) * uy))
    if not found:
        return "none"
    kind, _, along = min(found, key=lambda f: f[1])
    rank = 1 + sum(1 for k, _, a in found if k == kind and a < along)
    return f"{kind}#{rank}" if kind != "wall" else "wall"


def mechanism(sc: Scenario, base_boxes: int, outcome: str, trace_rows) -> tuple[str, str, str]:
    """(outcome, phase, obstacle) of one failure (its trace's rows, as trace.csv's)."""
    if not trace_rows:
        return (outcome, "none", "none")
    row = trace_rows[_moment(trace_rows, outcome)]
    x, y = _cell(row, "x"), _cell(row, "y")
    obstacle = _obstacle(sc, base_boxes, x, y) if math.isfinite(x) and math.isfinite(y) else "unknown"
    return (outcome, _phase(row), obstacle)


def kind(obstacle: str) -> str:
    """``cylinder#2`` → ``cylinder``."""
    return obstacle.split("#", 1)[0]


def clusters(failures: list[tuple[tuple, float, object]]) -> list[dict]:
    """Failures given as (mechanism, robustness, id) grouped by mechanism, most
    numerous first: {mechanism, count, ids, representative (the lowest robustness)}."""
    groups: dict[tuple, list] = {}
    for mech, rho, ident in failures:
        outcome, phase, obstacle = mech
        groups.setdefault((outcome, phase, kind(obstacle)), []).append((rho, ident))
    out = []
    for mech, members in groups.items():
        members.sort(key=lambda m: (m[0] if math.isfinite(m[0]) else math.inf))
        out.append({"mechanism": list(mech), "count": len(members), "ids": [i for _, i in members],
                    "representative": members[0][1]})
    out.sort(key=lambda c: (-c["count"], c["mechanism"]))
    return out
