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
    bottom: float = 0.0         # m: its lowest edge above the floor (a board on a post)


@dataclass(frozen=True)
class Segment:
    """One flat face from (x0, y0) to (x1, y1); its outward normal is the direction
    90° clockwise from p0→p1 (a box's faces listed counter-clockwise face out)."""

    x0: float
    y0: float
    x1: float
    y1: float
    height: float = math.inf
    bottom: float = 0.0

    @property
    def normal(self) -> tuple[float, float]:
        dx, dy = self.x1 - self.x0, self.y1 - self.y0
        n = math.hypot(dx, dy)
        return dy / n, -dx / n


def box_faces(cx: float, cy: float, size_x: float, size_y: float, yaw: float,
              height: float = math.inf, bottom: float = 0.0) -> list[Segment]:
    """The four faces of a box centred at (cx, cy), ``size_x`` along its own x axis
    (at ``yaw``) and ``size_y`` across, counter-clockwise (normals out)."""
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = 0.5 * size_x, 0.5 * size_y
    corners = [(cx + c * u - s * v, cy + s * u + c * v) for u, v in ((hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy))]
    return [Segment(*corners[k], *corners[(k + 1) % 4], height, bottom) for k in range(4)]


@dataclass(frozen=True)
class Beam:
    """The ring's cone: horizontal half-angle, the specular cut-off, the vertical
    half-angle (for low obstacles) and the range limits."""

    half_beam: float        # rad
    cutoff: float           # rad: the largest angle off a surface's normal that still echoes
    half_vertical: float    # rad
    range_min: float        # m: the blanking range
    range_max: float        # m


def _crossings(obstacles) -> list[tuple[float, float, int, int]]:
    """Where two obstacles' outlines cross (obstacles may overlap: a post against a
    wall), and which two (their indices): a ray's first surface changes there too."""
    pts = []
    for i, a in enumerate(obstacles):
        for j, b in enumerate(obstacles[i + 1:], i + 1):
            if isinstance(a, Segment) and isinstance(b, Segment):
                found = _seg_seg(a, b)
            elif isinstance(a, Circle) and isinstance(b, Circle):
                found = _circle_circle(a, b)
            else:
                c, f = (a, b) if isinstance(a, Circle) else (b, a)
                found = _circle_seg(c, f)
            pts += [(x, y, i, j) for x, y in found]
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
    bottoms: np.ndarray     # (m + q,)
    crossings: np.ndarray   # (p, 2)
    crossed: np.ndarray     # (p, 2) int: the two obstacles (in the order of ``heights``) that cross there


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
    bottoms = np.array([o.bottom for o in circles + faces], float)
    cross = np.array(_crossings(circles + faces), float).reshape(-1, 4)
    return _Scene(circ, face, heights, bottoms, cross[:, :2], cross[:, 2:].astype(int))


#: a circle this thin is a point (a box's edge): the ray to its centre is the only one
#: that can find its nearest echo
POINT_RADIUS = 0.005


def _critical(sx: np.ndarray, sy: np.ndarray, sc: _Scene, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """The bearings (rad, world; sensors × candidates) from each sensor where what a
    ray meets can change (NaN where there is none): (smooth, jumps). Smooth: each
    obstacle's nearest point and where the angle off its normal reaches the cut-off;
    jumps, where the first surface a ray meets changes: silhouettes' edges and where
    outlines cross. Between two such bearings (and the cone's edges) the first surface
    a ray meets is one obstacle's, wholly echoing or wholly not, and its range is
    unimodal with its minimum at the nearest point: the ring's nearest echo lies on one
    of them, or just either side of a jump."""
    sx, sy = sx[:, None], sy[:, None]
    smooth, jumps = [], []
    if len(sc.crossings):
        jumps.append(np.arctan2(sc.crossings[:, 1] - sy, sc.crossings[:, 0] - sx))
    if len(sc.circ):
        s, j = _circle_bearings(sx, sy, sc.circ, cutoff)
        smooth.append(s)
        jumps.append(j)
    if len(sc.face):
        s, j = _face_bearings(sx, sy, sc.face, cutoff)
        smooth.append(s)
        jumps.append(j)
    return np.concatenate(smooth, axis=1), np.concatenate(jumps, axis=1)


def _circle_bearings(sx, sy, circ: np.ndarray, cutoff: float):
    """``_critical``'s bearings on circles: (the nearest point and the cut-off's two;
    the silhouette's edges), NaN on a point-thin circle but its centre's."""
    cx, cy, rho = circ.T
    wx, wy = cx - sx, cy - sy
    dist = np.maximum(np.hypot(wx, wy), rho)
    c = np.arctan2(wy, wx)
    off = np.arcsin(np.stack([rho * math.sin(cutoff), rho])[:, None, :] / dist)     # (2, sensors, circles)
    side = np.where(rho > POINT_RADIUS, c + np.stack([-off, off], axis=1), np.nan)   # (2, 2, …)
    return np.concatenate([c, side[0, 0], side[0, 1]], axis=1), np.concatenate([side[1, 0], side[1, 1]], axis=1)


def _face_bearings(sx, sy, face: np.ndarray, cutoff: float):
    """``_critical``'s bearings on faces: (the foot of the perpendicular and the
    cut-off's two points; the ends), NaN where a point lies off the face."""
    x0, y0, _, _, ux, uy, length, nx, ny = face.T
    d_perp = (sx - x0) * nx + (sy - y0) * ny
    t_foot = (sx - x0) * ux + (sy - y0) * uy
    w = np.abs(d_perp) * math.tan(cutoff)
    t = np.stack([np.zeros_like(t_foot), np.broadcast_to(length, t_foot.shape), t_foot, t_foot - w, t_foot + w])
    t = np.where((t >= 0.0) & (t <= length), t, np.nan)
    b = np.arctan2(y0 + t * uy - sy, x0 + t * ux - sx)
    return np.concatenate(b[2:], axis=1), np.concatenate(b[:2], axis=1)


def _first_hits(ox, oy, dx, dy, sc: _Scene, z: float, tan_v: float):
    """Each ray's (from (ox, oy) along unit (dx, dy), arrays) first hit: its distance
    (inf: none), the cosine of the angle off the hit surface's normal back along the
    ray (negative on a face's back) and the obstacle's index (circles, then faces).
    A ray looks past an obstacle lower than the beam's lowest edge (z − t·tan_v) where
    it meets it, or whose bottom is above the highest (z + t·tan_v): the sound passes
    over or under it, and what lies behind is what the ray meets first."""
    ox, oy, dx, dy = ox[:, None], oy[:, None], dx[:, None], dy[:, None]
    hits = [h(ox, oy, dx, dy, arr) for h, arr in ((_circle_hits, sc.circ), (_face_hits, sc.face)) if len(arr)]
    t = np.concatenate([h[0] for h in hits], axis=1) if len(hits) > 1 else hits[0][0]
    cos_all = np.concatenate([h[1] for h in hits], axis=1) if len(hits) > 1 else hits[0][1]
    with np.errstate(invalid="ignore"):                # inf · 0 where tan_v is 0
        past = (sc.heights < z - t * tan_v) | (sc.bottoms > z + t * tan_v)
    t = np.where(past, np.inf, t)
    k = np.argmin(t, axis=1)
    rows = np.arange(len(t))
    return t[rows, k], cos_all[rows, k], k


def _circle_hits(ox, oy, dx, dy, circ: np.ndarray):
    """Rays (columns) against circles: the distance to the near crossing (inf: none
    ahead) and the cosine there off the outward normal, back along the ray."""
    cx, cy, rho = circ.T
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    disc = b * b - (fx * fx + fy * fy - rho * rho)
    with np.errstate(invalid="ignore"):
        tc = np.where(disc > 0.0, -b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    tc = np.where(tc > 0.0, tc, np.inf)
    hit = np.where(np.isfinite(tc), tc, 0.0)          # no hit: its cosine is never read
    return tc, -((fx + hit * dx) * dx + (fy + hit * dy) * dy) / rho


def _face_hits(ox, oy, dx, dy, face: np.ndarray):
    """Rays against faces: the distance to the crossing (inf: none ahead) and the
    cosine off the face's outward normal, back along the ray (negative: its back)."""
    x0, y0, x1, y1, _, _, _, nx, ny = face.T
    ex, ey = x1 - x0, y1 - y0
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = ((x0 - ox) * ey - (y0 - oy) * ex) / den
        u = ((x0 - ox) * dy - (y0 - oy) * dx) / den
    tf = np.where((tf > 0.0) & (u >= 0.0) & (u <= 1.0) & np.isfinite(tf), tf, np.inf)
    return tf, np.broadcast_to(-(nx * dx + ny * dy), tf.shape)


# the bearings either side of a critical one a ray is also cast at: a silhouette's
# edge is a jump in what the first hit is
_EPS = 1e-9


def ring_ranges(x, y, yaw, z: float, beam: Beam, obstacles, scene: _Scene | None = None) -> np.ndarray:
    """Each sensor's first echo (m; inf: none) from ``obstacles`` (Circles and
    Segments), the sensors at (x[i], y[i]) looking along yaw[i], at height ``z``: the
    nearest of the first hits, along the bearings ``_critical`` gives, whose surface
    faces the sensor within the cut-off. A hit on an obstacle lower than the beam's
    lowest edge at its distance is looked past (the sound passes over it), as is one
    whose bottom is above the beam's highest edge there (under it). ``scene``: the
    obstacles already as arrays (``SimulatedRing``), instead of ``obstacles``."""
    x, y, yaw = (np.asarray(v, float) for v in (x, y, yaw))
    n = len(x)
    sc = scene if scene is not None else _scene(tuple(obstacles)) if len(obstacles) else None
    if sc is None or not len(sc.heights) or not n:
        return np.full(n, np.inf)
    edges = np.stack([yaw - beam.half_beam, yaw + beam.half_beam], axis=1)
    smooth, jumps = _critical(x, y, sc, beam.cutoff)
    rel = np.concatenate([edges, smooth, jumps], axis=1) - yaw[:, None]
    rel = np.remainder(rel + math.pi, 2 * math.pi) - math.pi
    rel_j = rel[:, 2 + smooth.shape[1]:]
    rel = np.concatenate([rel, rel_j - _EPS, rel_j + _EPS], axis=1)      # (sensors, candidates)
    ok = np.abs(rel) <= beam.half_beam + _EPS                            # NaN: none there
    sensor, col = np.nonzero(ok)
    ang = yaw[sensor] + np.clip(rel[sensor, col], -beam.half_beam, beam.half_beam)
    ox, oy = x[sensor], y[sensor]
    t, cos_inc, _ = _first_hits(ox, oy, np.cos(ang), np.sin(ang), sc, z, math.tan(beam.half_vertical))
    echo = np.isfinite(t) & (cos_inc >= math.cos(beam.cutoff) - 1e-12)
    out = np.full(n, np.inf)
    np.minimum.at(out, sensor[echo], t[echo])
    return np.where((out >= beam.range_min) & (out < beam.range_max), out, np.inf)


class SimulatedRing:
    """The ring as its firmware runs it: the sensors fire in groups, in turn, one
    group every ``fire_interval_s`` (sensor k in group k mod ``groups``), each
    reading taken from the pose of its own firing time and kept, with that time,
    until its sensor fires again. Each reading then meets the transducer's
    imperfections: range noise of σ = noise_m + noise_per_m · r, a dropout (no
    echo), crosstalk (a spurious echo nearer than the true one: another sensor's
    sound) or multipath (a farther one: the sound came back by another surface).

    ``x``, ``y``, ``yaw``: the sensors in the base frame (M at the origin, x ahead),
    ``z`` their height above the floor; ``cfg``: the scenario's ``sensors.sonar``;
    ``obstacles``: Circles and Segments in the world."""

    def __init__(self, x, y, yaw, z: float, cfg, obstacles, seed):
        self.bx, self.by, self.byaw = (np.asarray(v, float) for v in (x, y, yaw))
        self.z, self.cfg, self.beam = float(z), cfg, cfg.beam
        self.obstacles = tuple(obstacles)
        # the whole world as arrays once (circles, then faces, as _Scene orders them): a
        # batch of firings is evaluated on the obstacles within the ring's reach whose
        # surface can face it (``_near``)
        circles = [o for o in self.obstacles if isinstance(o, Circle)]
        faces = [o for o in self.obstacles if not isinstance(o, Circle)]
        self._full = _scene(tuple(circles + faces)) if self.obstacles else None
        self._scenes: dict[bytes, _Scene] = {}
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        n = len(self.bx)
        self.n_groups = max(1, min(int(cfg.groups), n))
        self.members = [np.arange(g, n, self.n_groups) for g in range(self.n_groups)]
        self.ranges = np.full(n, np.inf)
        self.stamps = np.full(n, np.nan)
        self._next = 0          # the index of the next firing: it happens at _next · interval

    def start(self, x: float, y: float, theta: float) -> None:
        """A whole cycle fired from the start pose, its last group at t = 0 (the
        ring runs before the mission does)."""
        self.rng = np.random.default_rng(self.seed)      # the same run from the same seed, each activation
        self.ranges[:] = np.inf
        self.stamps[:] = np.nan
        self.fire_all([(n, x, y, theta) for n in range(1 - self.n_groups, 1)])
        self._next = 1

    def due(self, t: float) -> list[tuple[int, float]]:
        """The firings (index, time) up to time ``t``, not yet fired, in order."""
        dt = self.cfg.fire_interval_s
        out = []
        while self._next * dt <= t + 1e-9:
            out.append((self._next, self._next * dt))
            self._next += 1
        return out

    def fire(self, n: int, x: float, y: float, theta: float) -> None:
        """Firing ``n``: its group's readings from the base pose (x, y, θ)."""
        self.fire_all([(n, x, y, theta)])

    def fire_all(self, firings) -> None:
        """Several firings ``(n, x, y, θ)``, each from its own pose, in one evaluation
        of the ring (its cost is mostly per evaluation, not per sensor)."""
        if not firings:
            return
        n, x, y, theta = (np.array(col, float) for col in zip(*firings))
        groups = [self.members[int(k) % self.n_groups] for k in n]
        idx = np.concatenate(groups)
        per = np.repeat(np.arange(len(groups)), [len(g) for g in groups])      # each sensor's firing
        c, s = np.cos(theta)[per], np.sin(theta)[per]
        bx, by = self.bx[idx], self.by[idx]
        px, py = x[per] + c * bx - s * by, y[per] + s * bx + c * by
        sc = self._near(px, py)
        r = ring_ranges(px, py, theta[per] + self.byaw[idx], self.z, self.beam, (), sc) if sc is not None \
            else np.full(len(idx), np.inf)
        # a sensor fired twice in one batch keeps its later reading, as it would have
        self.ranges[idx] = self._imperfect(r)
        self.stamps[idx] = (n * self.cfg.fire_interval_s)[per]

    def _near(self, px: np.ndarray, py: np.ndarray) -> _Scene | None:
        """The world some sensor at (px, py) may hear: the obstacles whose bounding
        circle (a face: its nearest point) comes within range_max of the sensors'
        bounding circle, less the faces that turn their back on every sensor (a ray
        from outside a box meets a front face first: a back face is never the first
        hit), and where two kept outlines cross (a crossing on a culled one is out of
        reach, or on a face turned away, in its own box's shadow). Subsets are kept
        by their members."""
        full = self._full
        if full is None:
            return None
        cx, cy = 0.5 * (px.min() + px.max()), 0.5 * (py.min() + py.max())
        reach = self.beam.range_max + 0.5 * math.hypot(px.max() - px.min(), py.max() - py.min())
        m = len(full.circ)
        c, f = full.circ, full.face
        keep = np.empty(len(full.heights), bool)
        keep[:m] = np.hypot(c[:, 0] - cx, c[:, 1] - cy) - c[:, 2] <= reach
        # a face by its nearest point to the batch's centre (a wall's bounding circle is the room)
        t = np.clip((cx - f[:, 0]) * f[:, 4] + (cy - f[:, 1]) * f[:, 5], 0.0, f[:, 6])
        keep[m:] = np.hypot(f[:, 0] + t * f[:, 4] - cx, f[:, 1] + t * f[:, 5] - cy) <= reach
        keep[m:] &= ((px[:, None] - f[:, 0]) * f[:, 7] + (py[:, None] - f[:, 1]) * f[:, 8] > 0.0).any(axis=0)
        # a crossing on a face turned away is inside that box's shadow (a box is convex)
        near_x = keep[full.crossed].all(axis=1)
        key = keep.tobytes()
        sc = self._scenes.get(key)
        if sc is None:
            if len(self._scenes) > 256:
                self._scenes.clear()
            sc = self._scenes[key] = _Scene(c[keep[:m]], f[keep[m:]], full.heights[keep], full.bottoms[keep],
                                            full.crossings[near_x], np.empty((0, 2), int))
        return sc

    def _imperfect(self, r: np.ndarray) -> np.ndarray:
        """The transducer's readings of true first echoes ``r`` (inf: none). Three
        draws per reading whatever its outcome, so that one reading's fate never
        shifts another's."""
        cfg, b = self.cfg, self.beam
        u, w = self.rng.random((2, len(r)))
        g = self.rng.standard_normal(len(r))
        true = np.minimum(r, b.range_max)
        out = r + g * (cfg.noise_m + cfg.noise_per_m * true)          # inf stays inf: no echo
        if cfg.dropout or cfg.crosstalk or cfg.multipath:
            k1, k2 = cfg.dropout, cfg.dropout + cfg.crosstalk
            k3 = k2 + cfg.multipath
            out = np.where(u < k1, np.inf, out)
            out = np.where((u >= k1) & (u < k2), b.range_min + w * (true - b.range_min), out)
            out = np.where((u >= k2) & (u < k3), true + w * (b.range_max - true), out)
        return np.where((out >= b.range_min) & (out < b.range_max), out, np.inf)

    def reading(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sensor's latest reading (m; inf: no echo) and its firing time (s)."""
        return self.ranges.copy(), self.stamps.copy()
