"""Shrinking a failure: the simplest scenario near it that still fails the same way.

``shrink`` is generic (Hypothesis's greedy loop): from a failing input, try its
candidate simplifications in order, a few at a time (one batch of runs), keep the
first that still fails, and start again from it; stop when no candidate of the
current input fails (a local minimum over the candidates) or the run budget is
spent. ``scenario_steps`` gives a scenario's candidates, simplest first: an obstacle
the family drew removed, then each drawn value moved to the family's nominal one
(a uniform's middle, a choice's first), then halfway there, then every value rounded.
A candidate outside the paper's scope (``check_scope``) is not one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

from harness.campaign.dist import Dist
from harness.config import ConfigError
from harness.scenario import Scenario, StartCfg, TargetCfg, check_scope
from harness.world import wrap


@dataclass
class Shrunk:
    value: Any                      # the simplest failing input found
    runs: int = 0                   # the re-runs it took
    steps: list[str] = field(default_factory=list)     # the simplifications kept, in order
    local_minimum: bool = False     # no candidate of ``value`` fails (False: the budget ran out first)


def shrink(x, steps: Callable[[Any], Iterable[tuple[str, Any]]],
           fails: Callable[[list[Any]], list[bool]], max_runs: int = 40, batch: int = 2) -> Shrunk:
    """Greedy shrinking of the failing input ``x``: ``steps(x)`` its candidates (label,
    input), ``fails(inputs)`` runs a batch and says which still fail."""
    out = Shrunk(x)
    while out.runs < max_runs:
        cands = list(steps(out.value))
        kept, tried = None, 0
        for i in range(0, len(cands), batch):
            chunk = cands[i:i + batch][: max_runs - out.runs]
            if not chunk:
                break
            verdicts = fails([c for _, c in chunk])
            out.runs += len(chunk)
            tried += len(chunk)
            kept = next(((lab, c) for (lab, c), bad in zip(chunk, verdicts) if bad), None)
            if kept is not None or out.runs >= max_runs:
                break
        if kept is None:
            out.local_minimum = tried == len(cands)      # every candidate tried, none fails
            return out
        out.steps.append(kept[0])
        out.value = kept[1]
    return out


# -- a scenario's candidates ---------------------------------------------------
def _nominal(v) -> float | None:
    """The family's nominal value of a key: a number itself, a uniform's middle, a
    choice's first; None where the family does not draw it."""
    if v is None:
        return None
    if isinstance(v, Dist):
        return 0.5 * (v.uniform[0] + v.uniform[1]) if v.uniform is not None else float(v.choice[0])
    return float(v)


def _bearing(a, b) -> float:
    return math.atan2(b[1] - a[1], b[0] - a[0])


def _params(sc: Scenario, fam) -> dict[str, float]:
    """The drawn values a scenario of ``fam`` is built from (the family's own keys)."""
    tx, ty, _ = sc.target.position
    b = _bearing((sc.start.x, sc.start.y), (tx, ty))
    p = {"target.x": tx, "target.y": ty, "start.x": sc.start.x, "start.y": sc.start.y,
         "start.heading_offset": wrap(sc.start.theta - b), "start.pan_offset": wrap(sc.start.theta + sc.start.pan - b)}
    if fam.target.yaw is None:
        p["target.yaw_offset"] = wrap(sc.target.yaw - _bearing((tx, ty), (sc.start.x, sc.start.y)))
    p["noise.pixel_noise_px"] = sc.sensors.pixel_noise_px
    p["noise.sonar_noise_m"] = sc.sensors.sonar.noise_m
    return p


def _build(sc: Scenario, fam, p: dict[str, float]) -> Scenario:
    tx, ty = p["target.x"], p["target.y"]
    b = _bearing((p["start.x"], p["start.y"]), (tx, ty))
    theta = wrap(b + p["start.heading_offset"])
    yaw = sc.target.yaw if "target.yaw_offset" not in p else \
        wrap(_bearing((tx, ty), (p["start.x"], p["start.y"])) + p["target.yaw_offset"])
    sensors = replace(sc.sensors, pixel_noise_px=p["noise.pixel_noise_px"],
                      sonar=replace(sc.sensors.sonar, noise_m=p["noise.sonar_noise_m"]))
    return replace(sc, target=TargetCfg((tx, ty, sc.target.position[2]), yaw, sc.target.size),
                   start=StartCfg(p["start.x"], p["start.y"], theta, wrap(b + p["start.pan_offset"] - theta)),
                   sensors=sensors)


def _family_nominals(fam) -> dict[str, float | None]:
    return {"target.x": _nominal(fam.target.x), "target.y": _nominal(fam.target.y),
            "start.x": _nominal(fam.start.x), "start.y": _nominal(fam.start.y),
            "start.heading_offset": _nominal(fam.start.heading_offset),
            "start.pan_offset": _nominal(fam.start.pan_offset),
            "target.yaw_offset": _nominal(fam.target.yaw_offset),
            "noise.pixel_noise_px": _nominal(fam.noise.pixel_noise_px),
            "noise.sonar_noise_m": _nominal(fam.noise.sonar_noise_m)}


_GRID = {"target.x": 0.05, "target.y": 0.05, "start.x": 0.05, "start.y": 0.05, "start.heading_offset": 0.05,
         "start.pan_offset": 0.05, "target.yaw_offset": 0.05, "noise.pixel_noise_px": 0.05,
         "noise.sonar_noise_m": 0.001}
_OBSTACLE_GRID = 0.05          # m: an obstacle's place and (0.01 m) radius


def _in_scope(sc: Scenario) -> bool:
    try:
        check_scope(sc)
        return True
    except ConfigError:
        return False


def _candidates(sc: Scenario, fam, base_boxes: int) -> Iterable[tuple[str, Scenario]]:
    for i in range(len(sc.obstacles)):
        yield f"remove cylinder {i}", replace(sc, obstacles=sc.obstacles[:i] + sc.obstacles[i + 1:])
    for i in range(base_boxes, len(sc.boxes)):
        yield f"remove box {i - base_boxes}", replace(sc, boxes=sc.boxes[:i] + sc.boxes[i + 1:])
    p, nom = _params(sc, fam), _family_nominals(fam)
    for share, how in ((1.0, "to"), (0.5, "halfway to")):
        for k, v in p.items():
            if nom.get(k) is not None and abs(v - nom[k]) > 0.5 * _GRID[k]:
                yield f"{k} {how} {nom[k]:g}", _build(sc, fam, {**p, k: v + share * (nom[k] - v)})
    rounded = {k: round(v / _GRID[k]) * _GRID[k] if nom.get(k) is not None else v for k, v in p.items()}
    cyl = [replace(c, x=round(c.x / _OBSTACLE_GRID) * _OBSTACLE_GRID, y=round(c.y / _OBSTACLE_GRID) * _OBSTACLE_GRID,
                   radius=max(0.01, round(c.radius, 2))) for c in sc.obstacles]
    # already rounded: the angles come back from the scenario through wrap() a few ulps off
    moved = any(abs(rounded[k] - p[k]) > 1e-9 for k in p) or any(
        abs(a - b) > 1e-9 for c, o in zip(cyl, sc.obstacles) for a, b in ((c.x, o.x), (c.y, o.y), (c.radius, o.radius)))
    if moved:
        yield "every value rounded", replace(_build(sc, fam, rounded), obstacles=cyl)


def scenario_steps(fam, base: Scenario) -> Callable[[Scenario], Iterable[tuple[str, Scenario]]]:
    """The candidates of a scenario of ``fam`` (whose base scenario is ``base``), in scope."""
    def steps(sc: Scenario):
        return [(lab, c) for lab, c in _candidates(sc, fam, len(base.boxes)) if _in_scope(c)]
    return steps
