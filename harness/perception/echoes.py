"""The ring's confirmed echoes as points, for the clutter barrier.

The sonar fit models every object as one circle. A box or a wall is not one, and
a real ring hears it from its faces only where they face a sensor and from its
edges: a circle fitted to a box's edge and a wall behind it can place the box
well away from where the echoes say it is, and the barrier, fed that circle,
lets the base drive into the box. So the barrier also keeps the base off the
echoes themselves, whatever object they came from.

An echo at range r from a sensor lies somewhere on the arc of radius r across
the sensor's cone: each confirmed echo stands as ``ARC_POINTS`` points spread
over that arc (the barrier treats each as an obstacle of radius 0, so the arc's
worst point binds). A point the ring can no longer hear is kept on the
odometry for a while: an obstacle the base has come close to falls inside the
blanking range, where it gives no echo, or between two cones.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from harness.perception.tracker import _motion
from harness.sensors import SonarLayout

ARC_POINTS = 5          # points across a cone's arc (its edges, its axis and between)


def carry(points: np.ndarray, odo: tuple, l: float, heading: float) -> np.ndarray:
    """Points (N, 2) in the robot frame at odometry ``odo`` = (l, heading) carried to
    the robot frame at (l, heading), by the tracker's arc (``tracker._motion``)."""
    _, dth, (dx, dy) = _motion(odo, l, heading)
    x, y = points[:, 0] - dx, points[:, 1] - dy
    c, s = math.cos(dth), math.sin(dth)
    return np.column_stack([c * x + s * y, -s * x + c * y])


@functools.lru_cache(maxsize=8)
def _spread(half_beam: float) -> np.ndarray:
    """The arc's ``ARC_POINTS`` bearings off a sensor's axis (read-only: shared)."""
    a = np.linspace(-half_beam, half_beam, ARC_POINTS)
    a.flags.writeable = False
    return a


def arc_points(ranges: np.ndarray, layout: SonarLayout) -> np.ndarray:
    """Each finite reading's arc as ``ARC_POINTS`` points (robot frame, (N, 2))."""
    i = np.flatnonzero(np.isfinite(ranges))
    if not len(i):
        return np.empty((0, 2))
    spread = _spread(layout.half_beam)
    ang = layout.yaw[i, None] + spread[None, :]
    r = ranges[i, None]
    return np.column_stack([(layout.x[i, None] + r * np.cos(ang)).ravel(),
                            (layout.y[i, None] + r * np.sin(ang)).ravel()])


def audible(points: np.ndarray, layout: SonarLayout, margin: float) -> np.ndarray:
    """Which points (N, 2) some sensor of ``layout`` would hear if they echoed: inside
    its cone (its edges included), farther than ``margin`` beyond the blanking range
    and within range."""
    dx = points[:, 0, None] - layout.x[None, :]
    dy = points[:, 1, None] - layout.y[None, :]
    dist = np.hypot(dx, dy)
    off = np.abs(np.remainder(np.arctan2(dy, dx) - layout.yaw[None, :] + math.pi, 2 * math.pi) - math.pi)
    return ((off <= layout.half_beam + 1e-9) & (dist > layout.range_min + margin) & (dist < layout.range_max)).any(axis=1)


class EchoMemory:
    """Each sensor's latest confirmed echo as arc points, and the earlier points that
    now lie where no sensor can hear them (the blanking range, between cones),
    carried on the odometry while the base has driven less than ``keep_m`` since
    they were heard (obstacles are static: a base standing still keeps them, one
    that drives accumulates the odometry's error on them); those within ``within``
    of M (m). An earlier point that some sensor can hear is the business of that
    sensor's latest reading: a surface still there echoes again (or faces away)."""

    MARGIN = 0.05       # m: a point this close to the blanking range may not be heard (the range's noise)
    TURN_M = 0.5        # m of path a radian of turn counts for (a point half a metre from M)

    def __init__(self, keep_m: float = 1.0, within: float = 0.7):
        self.keep_m, self.within = float(keep_m), float(within)
        self.reset()

    def reset(self) -> None:
        # the points, the path driven when each was heard, the odometry then, the path so far
        self._pts, self._born, self._odo, self._path = np.empty((0, 2)), np.empty(0), None, 0.0

    def __call__(self, ranges: np.ndarray, layout: SonarLayout, now: SonarLayout, l: float,
                 heading: float | None) -> np.ndarray:
        """This period's confirmed ``ranges`` (inf: none, or unconfirmed) from sensors
        at ``layout`` (where each fired, in the current robot frame); ``now``: the
        ring where it is now. Returns the points (N, 2), robot frame."""
        fresh = arc_points(ranges, layout)
        if heading is None:             # no odometry: nothing can be carried
            self.reset()
            return fresh
        old, born = self._pts, self._born
        if self._odo is not None:
            self._path += abs(l - self._odo[0]) + self.TURN_M * abs(heading - self._odo[1])
        if len(old):
            old = carry(old, self._odo, l, heading)
            keep = (self._path - born <= self.keep_m + 1e-9) & (np.hypot(old[:, 0], old[:, 1]) <= self.within)
            keep &= ~audible(old, now, self.MARGIN)
            old, born = old[keep], born[keep]
        fresh = fresh[np.hypot(fresh[:, 0], fresh[:, 1]) <= self.within]
        self._pts = np.concatenate([old, fresh])
        self._born = np.concatenate([born, np.full(len(fresh), self._path)])
        self._odo = (l, heading)
        return self._pts
