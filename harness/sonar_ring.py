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

import functools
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


@dataclass(frozen=True)
class _Scene:
    """The obstacles as arrays, built once for a world that does not move: circles
    (x, y, ρ), faces (x0, y0, x1, y1, their unit direction, length and outward
    normal), every height in the order circles then faces, and where outlines cross."""

    circ: np.ndarray        # (m, 3)
    face: np.ndarray        # (q, 9): x0, y0, x1, y1, ux, uy, length, nx, ny
    heights: np.ndarray     # (m + q,)
    crossings: np.ndarray   # (p, 2)


@functools.lru_cache(maxsize=64)
def _scene(obstacles: tuple) -> _Scene:
    circles = [o for o in obstacles if isinstance(o, Circle)]
    faces = [o for o in obstacles if not isinstance(o, Circle)]
    circ = np.array([(o.x, o.y, o.radius) for o in circles], float).reshape(-1, 3)
    rows = []
    for o in faces:
        length = math.hypot(o.x1 - o.x0, o.y1 - o.y0)
        ux, uy = (o.x1 - o.x0) / length, (o.y1 - o.y0) / length
        rows.append((o.x0, o.y0, o.x1, o.y1, ux, uy, length, *o.normal))
    face = np.array(rows, float).reshape(-1, 9)
    heights = np.array([o.height for o in circles + faces], float)
    return _Scene(circ, face, heights, np.array(_crossings(circles + faces), float).reshape(-1, 2))


def _critical(sx: np.ndarray, sy: np.ndarray, sc: _Scene, cutoff: float) -> np.ndarray:
    """The bearings (rad, world; sensors × candidates) from each sensor where what a
    ray meets can change: each obstacle's nearest point, its silhouette's edges, where
    the angle off its normal reaches the cut-off, and where outlines cross (NaN where
    there is none). Between two such bearings (and the cone's edges) the first surface
    a ray meets is one obstacle's, wholly echoing or wholly not, and its range is
    unimodal with its minimum at the nearest point: the ring's nearest echo lies on
    one of these bearings."""
    sx, sy = sx[:, None], sy[:, None]
    out = [np.arctan2(sc.crossings[:, 1] - sy, sc.crossings[:, 0] - sx)]
    cx, cy, rho = sc.circ.T
    wx, wy = cx - sx, cy - sy
    dist = np.maximum(np.hypot(wx, wy), rho)
    c = np.arctan2(wy, wx)
    edge, cut = np.arcsin(rho / dist), np.arcsin(rho * math.sin(cutoff) / dist)
    out += [c, c - edge, c + edge, c - cut, c + cut]
    x0, y0, _, _, ux, uy, length, nx, ny = sc.face.T
    d_perp = (sx - x0) * nx + (sy - y0) * ny
    t_foot = (sx - x0) * ux + (sy - y0) * uy
    w = np.abs(d_perp) * math.tan(cutoff)
    for t in (np.zeros_like(t_foot), np.broadcast_to(length, t_foot.shape), t_foot, t_foot - w, t_foot + w):
        t = np.where((t >= 0.0) & (t <= length), t, np.nan)
        out.append(np.arctan2(y0 + t * uy - sy, x0 + t * ux - sx))
    return np.concatenate(out, axis=1)


def _first_hits(ox, oy, dx, dy, sc: _Scene, passed):
    """Each ray's (from (ox, oy) along unit (dx, dy), arrays) first hit: its distance
    (inf: none), the cosine of the angle off the hit surface's normal back along the
    ray (negative on a face's back) and the obstacle's index (circles, then faces).
    ``passed`` (rays × obstacles, bool): the obstacles each ray looks past."""
    ox, oy, dx, dy = ox[:, None], oy[:, None], dx[:, None], dy[:, None]
    cx, cy, rho = sc.circ.T
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    disc = b * b - (fx * fx + fy * fy - rho * rho)
    with np.errstate(invalid="ignore"):
        tc = np.where(disc > 0.0, -b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    tc = np.where(tc > 0.0, tc, np.inf)
    hit = np.where(np.isfinite(tc), tc, 0.0)          # no hit: its cosine is never read
    cos_c = -((fx + hit * dx) * dx + (fy + hit * dy) * dy) / rho
    x0, y0, x1, y1, _, _, _, nx, ny = sc.face.T
    ex, ey = x1 - x0, y1 - y0
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = ((x0 - ox) * ey - (y0 - oy) * ex) / den
        u = ((x0 - ox) * dy - (y0 - oy) * dx) / den
    tf = np.where((tf > 0.0) & (u >= 0.0) & (u <= 1.0) & np.isfinite(tf), tf, np.inf)
    cos_f = np.broadcast_to(-(nx * dx + ny * dy), tf.shape)
    t = np.where(passed, np.inf, np.concatenate([tc, tf], axis=1))
    k = np.argmin(t, axis=1)
    rows = np.arange(len(t))
    return t[rows, k], np.concatenate([cos_c, cos_f], axis=1)[rows, k], k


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
    obstacles = tuple(obstacles)
    n = len(x)
    if not obstacles or not n:
        return np.full(n, np.inf)
    sc = _scene(obstacles)
    edges = np.stack([yaw - beam.half_beam, yaw + beam.half_beam], axis=1)
    rel = np.concatenate([edges, _critical(x, y, sc, beam.cutoff)], axis=1) - yaw[:, None]
    rel = np.remainder(rel + math.pi, 2 * math.pi) - math.pi
    rel = np.concatenate([rel, rel - _EPS, rel + _EPS], axis=1)          # (sensors, candidates)
    ok = np.abs(rel) <= beam.half_beam + _EPS                            # NaN: none there
    sensor, col = np.nonzero(ok)
    ang = yaw[sensor] + np.clip(rel[sensor, col], -beam.half_beam, beam.half_beam)
    ox, oy, dx, dy = x[sensor], y[sensor], np.cos(ang), np.sin(ang)
    tan_v = math.tan(beam.half_vertical)
    passed = np.zeros((len(ang), len(sc.heights)), bool)
    for _ in range(len(sc.heights) + 1):
        t, cos_inc, k = _first_hits(ox, oy, dx, dy, sc, passed)
        # a hit under the beam's lowest edge there: that ray looks past the obstacle
        low = np.isfinite(t) & (sc.heights[k] < z - t * tan_v)
        if not low.any():
            break
        passed[np.flatnonzero(low), k[low]] = True
    echo = np.isfinite(t) & (cos_inc >= math.cos(beam.cutoff) - 1e-12)
    out = np.full(n, np.inf)
    np.minimum.at(out, sensor[echo], t[echo])
    return np.where((out >= beam.range_min) & (out < beam.range_max), out, np.inf)
