"""The ultrasonic ring as a real ring gives it, in exact geometry (no rays): each
sensor's first echo comes from the nearest point of an obstacle inside its beam
whose surface faces the sensor within the specular cut-off.

An ultrasonic transducer hears an echo only from surface that sends the sound back
along its own path, so a surface seen at more than the cut-off angle off its
normal returns nothing (the sound glances away), however near it is; a surface
that does face it anywhere inside the cone echoes, however thin it is (a post
between any number of rays). Obstacles are circles (cylinders) and segments (the
faces of boxes and walls, each with its outward normal) in the plane of the
ring, each with its height: an obstacle lower than the beam's lowest edge at its
distance is not heard. A candidate point hidden from the sensor behind another
obstacle is not heard either (that obstacle may echo itself, or not).

Positions are in one frame (the world's or the robot's); a sensor is its position
(x, y), axis direction ``yaw`` and height. Ranges below ``range_min`` (the
transducer's blanking time) are no echo, as are those at or beyond ``range_max``:
``inf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Circle:
    x: float            # m: the centre
    y: float
    radius: float       # m
    height: float = math.inf    # m: its top above the floor


@dataclass(frozen=True)
class Segment:
    """One flat face from (x0, y0) to (x1, y1); its outward normal is the direction
    90° clockwise from p0→p1 (a box's faces listed counter-clockwise face out)."""

    x0: float
    y0: float
    x1: float
    y1: float
    height: float = math.inf

    @property
    def normal(self) -> tuple[float, float]:
        dx, dy = self.x1 - self.x0, self.y1 - self.y0
        n = math.hypot(dx, dy)
        return dy / n, -dx / n


def box_faces(cx: float, cy: float, size_x: float, size_y: float, yaw: float,
              height: float = math.inf) -> list[Segment]:
    """The four faces of a box centred at (cx, cy), ``size_x`` along its own x axis
    (at ``yaw``) and ``size_y`` across, counter-clockwise (normals out)."""
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = 0.5 * size_x, 0.5 * size_y
    corners = [(cx + c * u - s * v, cy + s * u + c * v) for u, v in ((hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy))]
    return [Segment(*corners[k], *corners[(k + 1) % 4], height) for k in range(4)]


@dataclass(frozen=True)
class Beam:
    """The ring's cone: horizontal half-angle, the specular cut-off, the vertical
    half-angle (for low obstacles) and the range limits."""

    half_beam: float        # rad
    cutoff: float           # rad: the largest angle off a surface's normal that still echoes
    half_vertical: float    # rad
    range_min: float        # m: the blanking range
    range_max: float        # m


def _critical(sx: np.ndarray, sy: np.ndarray, ob, cutoff: float) -> list[np.ndarray]:
    """The bearings (rad, world) from each sensor (sx, sy arrays) where what a ray
    meets of ``ob`` can change: its nearest point, its silhouette's edges, and where
    the angle off its normal reaches the cut-off (NaN where there is none). Between
    two such bearings of every obstacle (and the cone's edges, and where outlines
    cross), the first surface a ray meets is one obstacle's, wholly echoing or wholly
    not, and its range is unimodal with its minimum at the nearest point: the ring's
    nearest echo lies on one of these bearings."""
    if isinstance(ob, Circle):
        wx, wy = ob.x - sx, ob.y - sy
        dist = np.maximum(np.hypot(wx, wy), ob.radius)
        c = np.arctan2(wy, wx)
        edge, cut = np.arcsin(ob.radius / dist), np.arcsin(ob.radius * math.sin(cutoff) / dist)
        return [c, c - edge, c + edge, c - cut, c + cut]
    nx, ny = ob.normal
    length = math.hypot(ob.x1 - ob.x0, ob.y1 - ob.y0)
    ux, uy = (ob.x1 - ob.x0) / length, (ob.y1 - ob.y0) / length
    d_perp = (sx - ob.x0) * nx + (sy - ob.y0) * ny
    t_foot = (sx - ob.x0) * ux + (sy - ob.y0) * uy
    w = np.abs(d_perp) * math.tan(cutoff)
    out = []
    for t in (np.zeros_like(sx), np.full_like(sx, length), t_foot, t_foot - w, t_foot + w):
        t = np.where((t >= 0.0) & (t <= length), t, np.nan)
        out.append(np.arctan2(ob.y0 + t * uy - sy, ob.x0 + t * ux - sx))
    return out


def _crossings(obstacles) -> list[tuple[float, float]]:
    """Where two obstacles' outlines cross (obstacles may overlap: a post against a
    wall): a ray's first surface changes there too."""
    pts = []
    for i, a in enumerate(obstacles):
        for b in obstacles[i + 1:]:
            if isinstance(a, Segment) and isinstance(b, Segment):
                pts += _seg_seg(a, b)
            elif isinstance(a, Circle) and isinstance(b, Circle):
                pts += _circle_circle(a, b)
            else:
                c, f = (a, b) if isinstance(a, Circle) else (b, a)
                pts += _circle_seg(c, f)
    return pts


def _seg_seg(a: Segment, b: Segment) -> list:
    ex, ey, fx, fy = a.x1 - a.x0, a.y1 - a.y0, b.x1 - b.x0, b.y1 - b.y0
    den = ex * fy - ey * fx
    if abs(den) < 1e-15:
        return []
    t = ((b.x0 - a.x0) * fy - (b.y0 - a.y0) * fx) / den
    u = ((b.x0 - a.x0) * ey - (b.y0 - a.y0) * ex) / den
    return [(a.x0 + t * ex, a.y0 + t * ey)] if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0 else []


def _circle_circle(a: Circle, b: Circle) -> list:
    d = math.hypot(b.x - a.x, b.y - a.y)
    if d == 0.0 or d > a.radius + b.radius or d < abs(a.radius - b.radius):
        return []
    m = (a.radius ** 2 - b.radius ** 2 + d * d) / (2 * d)
    h = math.sqrt(max(a.radius ** 2 - m * m, 0.0))
    ux, uy = (b.x - a.x) / d, (b.y - a.y) / d
    px, py = a.x + m * ux, a.y + m * uy
    return [(px - h * uy, py + h * ux), (px + h * uy, py - h * ux)]


def _circle_seg(c: Circle, f: Segment) -> list:
    dx, dy = f.x1 - f.x0, f.y1 - f.y0
    gx, gy = f.x0 - c.x, f.y0 - c.y
    a, b, cc = dx * dx + dy * dy, 2 * (gx * dx + gy * dy), gx * gx + gy * gy - c.radius ** 2
    disc = b * b - 4 * a * cc
    if disc < 0.0 or a == 0.0:
        return []
    sq = math.sqrt(disc)
    return [(f.x0 + t * dx, f.y0 + t * dy) for t in ((-b - sq) / (2 * a), (-b + sq) / (2 * a)) if 0.0 <= t <= 1.0]


def _first_hits(ox, oy, dx, dy, obstacles, passed=None):
    """Each ray's (from (ox, oy) along unit (dx, dy), arrays) first hit: its distance
    (inf: none), the cosine of the angle off the hit surface's normal back along the
    ray (negative on a face's back) and the obstacle's index. ``passed`` (rays ×
    obstacles, bool): the obstacles each ray looks past."""
    n = len(dx)
    best_t, best_cos, best_k = np.full(n, np.inf), np.full(n, -1.0), np.full(n, -1)
    for k, ob in enumerate(obstacles):
        if isinstance(ob, Circle):
            fx, fy = ox - ob.x, oy - ob.y
            b = fx * dx + fy * dy
            disc = b * b - (fx * fx + fy * fy - ob.radius * ob.radius)
            with np.errstate(invalid="ignore"):
                t = np.where(disc > 0.0, -b - np.sqrt(disc), np.inf)
            t = np.where(t > 0.0, t, np.inf)
            hit = np.where(np.isfinite(t), t, 0.0)          # no hit: its cosine is never read
            cos_inc = -((fx + hit * dx) * dx + (fy + hit * dy) * dy) / ob.radius
        else:
            ex, ey = ob.x1 - ob.x0, ob.y1 - ob.y0
            den = dx * ey - dy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((ob.x0 - ox) * ey - (ob.y0 - oy) * ex) / den
                u = ((ob.x0 - ox) * dy - (ob.y0 - oy) * dx) / den
            t = np.where((t > 0.0) & (u >= 0.0) & (u <= 1.0) & np.isfinite(t), t, np.inf)
            nx, ny = ob.normal
            cos_inc = -(nx * dx + ny * dy)
        if passed is not None:
            t = np.where(passed[:, k], np.inf, t)
        nearer = t < best_t
        best_t = np.where(nearer, t, best_t)
        best_cos = np.where(nearer, cos_inc, best_cos)
        best_k = np.where(nearer, k, best_k)
    return best_t, best_cos, best_k


# the bearings either side of a critical one a ray is also cast at: a silhouette's
# edge is a jump in what the first hit is
_EPS = 1e-9


def ring_ranges(x, y, yaw, z: float, beam: Beam, obstacles) -> np.ndarray:
    """Each sensor's first echo (m; inf: none) from ``obstacles`` (Circles and
    Segments), the sensors at (x[i], y[i]) looking along yaw[i], at height ``z``: the
    nearest of the first hits, along the bearings ``_critical`` gives, whose surface
    faces the sensor within the cut-off. A hit on an obstacle lower than the beam's
    lowest edge at its distance is looked past (the sound passes over it)."""
    x, y, yaw = (np.asarray(v, float) for v in (x, y, yaw))
    obstacles = list(obstacles)
    n = len(x)
    if not obstacles or not n:
        return np.full(n, np.inf)
    bearings = [yaw - beam.half_beam, yaw + beam.half_beam]
    bearings += [np.arctan2(py - y, px - x) for px, py in _crossings(obstacles)]
    for ob in obstacles:
        bearings += _critical(x, y, ob, beam.cutoff)
    rel = np.remainder(np.stack(bearings, axis=1) - yaw[:, None] + math.pi, 2 * math.pi) - math.pi
    rel = np.concatenate([rel, rel - _EPS, rel + _EPS], axis=1)          # (sensors, candidates)
    ok = np.abs(rel) <= beam.half_beam + _EPS                            # NaN: none there
    sensor, col = np.nonzero(ok)
    ang = yaw[sensor] + np.clip(rel[sensor, col], -beam.half_beam, beam.half_beam)
    ox, oy, dx, dy = x[sensor], y[sensor], np.cos(ang), np.sin(ang)
    heights = np.array([ob.height for ob in obstacles], float)
    tan_v = math.tan(beam.half_vertical)
    passed = np.zeros((len(ang), len(obstacles)), bool)
    for _ in range(len(obstacles) + 1):
        t, cos_inc, k = _first_hits(ox, oy, dx, dy, obstacles, passed)
        # a hit under the beam's lowest edge there: that ray looks past the obstacle
        low = np.isfinite(t) & (heights[np.maximum(k, 0)] < z - t * tan_v)
        if not low.any():
            break
        passed[np.flatnonzero(low), k[low]] = True
    echo = np.isfinite(t) & (cos_inc >= math.cos(beam.cutoff) - 1e-12)
    out = np.full(n, np.inf)
    np.minimum.at(out, sensor[echo], t[echo])
    return np.where((out >= beam.range_min) & (out < beam.range_max), out, np.inf)
