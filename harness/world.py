"""Exact geometry of the paper's world: unicycle + pan kinematics (eq. 1), the
hand-eye camera, the 4-point target, cylinders and boxes (a wall is a thin box)
as occluders and obstacles.

Shared by the kinematic backend, the geometric sensors of simulators, the
ground truth and the scenario checks. Pure numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np


def wrap(a: float) -> float:
    """An angle in [−π, π): the one wrap every module uses."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class RobotState:
    x: float
    y: float
    theta: float
    phi: float          # pan angle relative to the base, θ_pl − θ
    l: float = 0.0      # curvilinear abscissa

    @property
    def theta_pl(self) -> float:
        return self.theta + self.phi

    def copy(self) -> "RobotState":
        return RobotState(self.x, self.y, self.theta, self.phi, self.l)


@dataclass(frozen=True)
class Cylinder:
    x: float
    y: float
    radius: float
    height: float


@dataclass(frozen=True)
class Box:
    """An upright box on the floor (a wall is a thin one): its centre (x, y), the
    direction ``yaw`` of its own x axis, ``size_x`` along that axis, ``size_y`` across."""

    x: float
    y: float
    yaw: float
    size_x: float
    size_y: float
    height: float

    @functools.cached_property
    def corners(self) -> tuple[tuple[float, float], ...]:
        """The four corners, counter-clockwise from (+x, −y) in the box's own frame
        (``harness.sonar_ring.box_faces``'s order: its faces' normals point out)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = 0.5 * self.size_x, 0.5 * self.size_y
        return tuple((self.x + c * u - s * v, self.y + s * u + c * v)
                     for u, v in ((hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)))

    def nearest_point(self, px: float, py: float) -> tuple[float, float, float]:
        """(qx, qy, d): the point Q of the box's outline nearest to (px, py) and the
        signed distance to it (< 0 inside)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = px - self.x, py - self.y
        u, v = c * dx + s * dy, -s * dx + c * dy            # in the box's frame
        hx, hy = 0.5 * self.size_x, 0.5 * self.size_y
        ex, ey = abs(u) - hx, abs(v) - hy
        if ex <= 0 and ey <= 0:          # inside: the nearer face
            if ex >= ey:
                u = math.copysign(hx, u)
            else:
                v = math.copysign(hy, v)
            d = max(ex, ey)
        else:
            u, v = min(max(u, -hx), hx), min(max(v, -hy), hy)
            d = math.hypot(max(ex, 0.0), max(ey, 0.0))
        return self.x + c * u - s * v, self.y + s * u + c * v, d


def integrate(st: RobotState, v: float, omega: float, varpi: float, dt: float) -> RobotState:
    """Exact solution of eq. 1 over dt for constant (v, ω, ϖ)."""
    th = st.theta
    dth = omega * dt
    if abs(dth) < 1e-9:
        c = 1.0 - dth * dth / 6.0           # sin(x)/x
        s = dth / 2.0                        # (1 − cos x)/x
    else:
        c = math.sin(dth) / dth
        s = (1.0 - math.cos(dth)) / dth
    dx = v * dt * (c * math.cos(th) - s * math.sin(th))
    dy = v * dt * (c * math.sin(th) + s * math.cos(th))
    return RobotState(st.x + dx, st.y + dy, th + dth, st.phi + varpi * dt, st.l + v * dt)


def wheel_speeds(v: float, omega: float, r: float, s: float) -> tuple[float, float]:
    """(v, ω) → (left, right) wheel angular velocities (positive drives forward):
    the differential drive of eq. 1, wheels of radius r, s apart."""
    return (v - 0.5 * s * omega) / r, (v + 0.5 * s * omega) / r


def body_velocity(left: float, right: float, r: float, s: float) -> tuple[float, float]:
    """(left, right) wheel angular velocities → (v, ω); on wheel angles turned, the
    distance driven and the heading turned (odometry)."""
    return 0.5 * r * (left + right), r * (right - left) / s


def camera_pose(st: RobotState, Dx: float, a: float, b: float, height: float):
    """Optical centre C (world) and R whose rows are x_C (down), y_C (left), z_C (pan direction)."""
    tp = st.theta_pl
    cp, sp = math.cos(tp), math.sin(tp)
    C = np.array([
        st.x + Dx * math.cos(st.theta) + a * cp - b * sp,
        st.y + Dx * math.sin(st.theta) + a * sp + b * cp,
        height,
    ])
    return C, camera_rotation(tp)


def camera_rotation(theta_pl: float) -> np.ndarray:
    """R whose rows are the camera axes in the world: x_C down, y_C to the left of the
    pan direction θ_pl, z_C along it (horizontal optical axis, fig. 1)."""
    cp, sp = math.cos(theta_pl), math.sin(theta_pl)
    return np.array([[0.0, 0.0, -1.0], [-sp, cp, 0.0], [cp, sp, 0.0]])


def board_axes(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(n, left) of a vertical board facing direction ``yaw``: its horizontal unit
    normal, towards the viewer, and the viewer's left (the viewer looks along −n)."""
    n = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return n, np.array([n[1], -n[0], 0.0])


def target_points(center, yaw: float, size: float) -> np.ndarray:
    """The 4 corners of a square board of side ``size`` facing direction ``yaw``,
    ordered as seen by a viewer in front of it: top-left, top-right, bottom-right,
    bottom-left (the order of an ArUco marker's corners)."""
    c = np.asarray(center, float)
    _, left = board_axes(yaw)
    up = np.array([0.0, 0.0, 1.0])
    h = 0.5 * size
    return np.array([c + h * left + h * up, c - h * left + h * up, c - h * left - h * up, c + h * left - h * up])


def columns(*cols) -> np.ndarray:
    """``np.column_stack`` of 1-D arrays of one length: the same new (n, k) array,
    without the wrapper, which costs more than the copy (it runs several times a period)."""
    out = np.empty((len(cols[0]), len(cols)), np.result_type(*cols))
    for k, c in enumerate(cols):
        out[:, k] = c
    return out


def project(points: np.ndarray, C: np.ndarray, R: np.ndarray):
    """Camera-frame coordinates → the paper's normalized (X, Y) and depth z."""
    pc = (np.asarray(points, float) - C) @ R.T
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return pc[:, 0] / z, pc[:, 1] / z, z


def segment_hits_cylinder(p0: np.ndarray, p1: np.ndarray, cyl: Cylinder) -> bool:
    """Whether the segment p0→p1 (3-D) passes through the cylinder's volume."""
    # a segment whose box (x, y) lies farther than the radius from the axis cannot
    # meet the circle (the 1e-9 m margin dwarfs the rounding of the exact test below,
    # so the answer is the same, at a fraction of the cost)
    x0, y0, x1, y1 = float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1])
    reach = cyl.radius + 1e-9
    if (cyl.x < min(x0, x1) - reach or cyl.x > max(x0, x1) + reach
            or cyl.y < min(y0, y1) - reach or cyl.y > max(y0, y1) + reach):
        return False
    d = p1[:2] - p0[:2]
    f = p0[:2] - np.array([cyl.x, cyl.y])
    A = float(d @ d)
    if A < 1e-18:
        return False
    B = 2.0 * float(f @ d)
    Cc = float(f @ f) - cyl.radius ** 2
    disc = B * B - 4 * A * Cc
    if disc <= 0:
        return False
    sq = math.sqrt(disc)
    t1 = (-B - sq) / (2 * A)
    t2 = (-B + sq) / (2 * A)
    lo, hi = max(t1, 0.0), min(t2, 1.0)
    if lo >= hi:
        return False
    # lowest height of the segment inside the circle
    z_lo = min(p0[2] + lo * (p1[2] - p0[2]), p0[2] + hi * (p1[2] - p0[2]))
    return z_lo <= cyl.height


def cylinder_table(cylinders) -> np.ndarray:
    """(M, 4) rows (x, y, radius, height) of the cylinders: the arrays
    ``segments_hidden`` tests a whole probe grid against at once."""
    return np.array([(c.x, c.y, c.radius, c.height) for c in cylinders], float).reshape(-1, 4)


def segments_hidden(C: np.ndarray, points: np.ndarray, table: np.ndarray,
                    boxes: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: whether the segment C→p of each point p passes through a cylinder of
    ``table`` (``cylinder_table``) or a box of ``boxes`` (``box_table``)."""
    hidden = segments_hit_cylinders(C, points, table)
    if boxes is not None and len(boxes):
        hidden |= segments_hit_boxes(C, points, boxes)
    return hidden


def segments_hit_cylinders(C: np.ndarray, points: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(N,) bool: whether the segment C→p of each point p passes through a cylinder's
    volume, for the cylinders of ``table`` (``cylinder_table``). The test of
    ``segment_hits_cylinder``, every segment against every cylinder in one pass:
    the segment's parameters t ∈ [0, 1] inside the circle, then its lowest height
    there (it is linear in t: at one end of the interval) against the cylinder's."""
    n = len(points)
    if not len(table):
        return np.zeros(n, bool)
    d = points[:, :2] - C[:2]                                  # (N, 2)
    f = C[:2] - table[:, :2]                                   # (M, 2)
    A = (d * d).sum(axis=1)[:, None]                           # (N, 1)
    # the line through C and p meets the circle where its distance to the axis,
    # |d × f| / |d|, is below the radius: most periods, no line does
    cr = d @ np.array([[0.0, 1.0], [-1.0, 0.0]]) @ f.T        # (N, M): d × f
    cross = (cr * cr < A * (table[:, 2] * table[:, 2])) & (A >= 1e-18)
    if not cross.any():
        return np.zeros(n, bool)
    B = 2.0 * (d @ f.T)
    disc = B * B - 4.0 * A * ((f * f).sum(axis=1) - table[:, 2] * table[:, 2])
    cross &= disc > 0                  # the same condition, as the segment's own test computes it
    sq = np.sqrt(np.where(cross, disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.maximum((-B - sq) / (2.0 * A), 0.0)
        hi = np.minimum((-B + sq) / (2.0 * A), 1.0)
    dz = (points[:, 2] - C[2])[:, None]
    z_lo = C[2] + np.minimum(lo * dz, hi * dz)
    return (cross & (lo < hi) & (z_lo <= table[:, 3])).any(axis=1)


def box_table(boxes) -> np.ndarray:
    """(K, 7) rows (x, y, cos yaw, sin yaw, size_x / 2, size_y / 2, height) of the
    boxes: the arrays ``segments_hit_boxes`` tests a probe grid against at once."""
    return np.array([(b.x, b.y, math.cos(b.yaw), math.sin(b.yaw), 0.5 * b.size_x, 0.5 * b.size_y, b.height)
                     for b in boxes], float).reshape(-1, 7)


def segments_hit_boxes(C: np.ndarray, points: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(N,) bool: whether the segment C→p of each point p passes through a box's
    volume, for the boxes of ``table`` (``box_table``): in each box's frame, the
    segment's parameters t ∈ [0, 1] inside both slabs |u| < size_x / 2 and
    |v| < size_y / 2, then its lowest height there (linear in t: at one end of the
    interval) against the box's; every segment against every box in one pass."""
    n = len(points)
    if not len(table):
        return np.zeros(n, bool)
    c, s = table[:, 2], table[:, 3]
    w = C[:2] - table[:, :2]                                   # (K, 2): C from each centre
    d = points[:, :2] - C[:2]                                  # (N, 2)
    lo, hi = np.zeros((n, len(table))), np.ones((n, len(table)))
    for p0, dp, h in ((c * w[:, 0] + s * w[:, 1], np.outer(d[:, 0], c) + np.outer(d[:, 1], s), table[:, 4]),
                      (c * w[:, 1] - s * w[:, 0], np.outer(d[:, 1], c) - np.outer(d[:, 0], s), table[:, 5])):
        # a segment parallel to a slab lies in it for every t, or for none
        par = dp == 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - p0) / dp, (h - p0) / dp
        inside = np.abs(p0) < h
        lo = np.maximum(lo, np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)))
        hi = np.minimum(hi, np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)))
    dz = (points[:, 2] - C[2])[:, None]
    # where lo < hi both lie in [0, 1]; elsewhere the clip keeps ±inf · 0 out
    z_lo = C[2] + np.minimum(np.clip(lo, 0.0, 1.0) * dz, np.clip(hi, 0.0, 1.0) * dz)
    return ((lo < hi) & (z_lo <= table[:, 6])).any(axis=1)


@dataclass(frozen=True)
class Silhouette:
    """An obstacle's image in normalized ordinates, clipped to the image sides."""

    index: int          # in the scenario's list of its kind
    Y_minus: float
    Y_plus: float
    z_minus: float
    z_plus: float
    range: float        # distance from C to the closest point of the obstacle (horizontal)
    kind: str = "cylinder"      # or "box"


def silhouette(C: np.ndarray, R: np.ndarray, cyl: Cylinder, index: int, Y_min: float, Y_max: float) -> Silhouette | None:
    """Borders of the cylinder's silhouette: tangent lines from C (exact for a circle).
    None when it is behind the camera or outside the horizontal field of view."""
    w = np.array([cyl.x - C[0], cyl.y - C[1]])
    d = math.hypot(*w)
    if d <= cyl.radius:
        return None
    zc = w @ R[2, :2]
    yc = w @ R[1, :2]
    beta = math.atan2(yc, zc)
    gamma = math.asin(cyl.radius / d)
    lo, hi = beta - gamma, beta + gamma
    if lo >= 0.5 * math.pi or hi <= -0.5 * math.pi:
        return None
    L = math.sqrt(d * d - cyl.radius ** 2)

    def border(angle: float):
        # beyond ±π/2 the border lies behind the image plane: clip to that side
        Y = math.tan(angle) if abs(angle) < 0.5 * math.pi else math.copysign(math.inf, angle)
        if Y <= Y_min:
            return Y_min, max(zc, 1e-3)
        if Y >= Y_max:
            return Y_max, max(zc, 1e-3)
        return Y, L * math.cos(angle)

    Ym, zm = border(lo)
    Yp, zp = border(hi)
    if Yp <= Ym:          # entirely beyond one side of the image
        return None
    return Silhouette(index, Ym, Yp, zm, zp, d - cyl.radius)


def _border(angle: float, depth: float, Y_min: float, Y_max: float, z_clip: float) -> tuple[float, float]:
    """(Y, z) of a silhouette's border at bearing ``angle`` from the optical axis and
    depth ``depth``; beyond an image side (or ±π/2, behind the image plane) it is
    clipped to that side, at depth ``z_clip``."""
    Y = math.tan(angle) if abs(angle) < 0.5 * math.pi else math.copysign(math.inf, angle)
    if Y <= Y_min:
        return Y_min, z_clip
    if Y >= Y_max:
        return Y_max, z_clip
    return Y, depth


def box_silhouette(C: np.ndarray, R: np.ndarray, box: Box, index: int, Y_min: float, Y_max: float) -> Silhouette | None:
    """Borders of the box's silhouette in the horizontal model (as a cylinder's): the
    corners of extreme bearing from C, at their depths along the optical axis; a
    border beyond an image side is clipped to it, at the depth of the box's outline
    seen along that side. None when C is inside the box, or the box is behind the
    camera or outside the horizontal field of view."""
    rng = box.nearest_point(C[0], C[1])[2]
    if rng <= 0:
        return None
    zc = np.array([(x - C[0]) * R[2, 0] + (y - C[1]) * R[2, 1] for x, y in box.corners])
    yc = np.array([(x - C[0]) * R[1, 0] + (y - C[1]) * R[1, 1] for x, y in box.corners])
    beta = math.atan2((box.y - C[1]) * R[1, 1] + (box.x - C[0]) * R[1, 0],
                      (box.x - C[0]) * R[2, 0] + (box.y - C[1]) * R[2, 1])
    # seen from outside a convex outline, every corner lies within π/2 of the centre's bearing
    rel = np.array([wrap(math.atan2(y, z) - beta) for y, z in zip(yc, zc)])
    k_lo, k_hi = int(np.argmin(rel)), int(np.argmax(rel))
    lo, hi = beta + rel[k_lo], beta + rel[k_hi]
    if lo >= 0.5 * math.pi or hi <= -0.5 * math.pi:
        return None
    Ym, zm = _border(lo, float(zc[k_lo]), Y_min, Y_max, _side_depth(C, R, box, Y_min))
    Yp, zp = _border(hi, float(zc[k_hi]), Y_min, Y_max, _side_depth(C, R, box, Y_max))
    if Yp <= Ym:          # entirely beyond one side of the image
        return None
    return Silhouette(index, Ym, Yp, zm, zp, rng, "box")


def _side_depth(C: np.ndarray, R: np.ndarray, box: Box, Y: float) -> float:
    """Depth along the optical axis where the horizontal ray of ordinate Y (an image
    side) first meets the box's outline; the centre's depth where it misses it (the
    border is then not on that side)."""
    t = _box_depth(C, R, box, Y)
    return t if math.isfinite(t) else max((box.x - C[0]) * R[2, 0] + (box.y - C[1]) * R[2, 1], 1e-3)


def _box_depth(C: np.ndarray, R: np.ndarray, box: Box, Y: float) -> float:
    """Depth along the optical axis where the horizontal ray of ordinate Y first meets
    the box's outline (slab test in its frame); inf where it misses it."""
    ray = R[2, :2] + Y * R[1, :2]                      # the ray's direction, unit depth
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    w = (C[0] - box.x, C[1] - box.y)
    lo, hi = 0.0, math.inf
    for p0, dp, h in ((c * w[0] + s * w[1], c * ray[0] + s * ray[1], 0.5 * box.size_x),
                      (c * w[1] - s * w[0], c * ray[1] - s * ray[0], 0.5 * box.size_y)):
        if dp == 0.0:
            if abs(p0) >= h:
                lo, hi = math.inf, 0.0
            continue
        t1, t2 = sorted(((-h - p0) / dp, (h - p0) / dp))
        lo, hi = max(lo, t1), min(hi, t2)
    return max(lo, 1e-3) if lo < hi else math.inf


OCCLUDER_MARGIN = 0.25     # m: an occluder's pixels are nearer than the target's by this (the depth image's rule)
NEAR_SAMPLES = 64          # columns a backdrop's silhouette is sampled at for its near part


def _ray_depth(C: np.ndarray, R: np.ndarray, shape, Y: float) -> float:
    """Depth along the optical axis where the horizontal ray of ordinate Y first meets
    the object (inf where it misses)."""
    return _box_depth(C, R, shape, Y) if isinstance(shape, Box) else _cylinder_depth(C, R, shape, Y)


def _behind(C: np.ndarray, R: np.ndarray, shape, Y: np.ndarray, z: np.ndarray) -> bool:
    """Whether the object lies beyond each depth ``z`` along the horizontal ray of ordinate ``Y``."""
    return all(_ray_depth(C, R, shape, float(y)) > float(zk) for y, zk in zip(Y, z))


def _near_part(C: np.ndarray, R: np.ndarray, shape, sil: Silhouette, Y: np.ndarray,
               z_max: float) -> Silhouette | None:
    """The run of the silhouette's columns where the object is nearer than ``z_max``,
    the one closest to the features' ordinates ``Y``; its borders found by bisection
    to 1e-6. None where no column is: a near part narrower than one of the
    ``NEAR_SAMPLES`` columns (1/63 of the silhouette) is not found."""
    ys = np.linspace(sil.Y_minus, sil.Y_plus, NEAR_SAMPLES)
    near = np.array([_ray_depth(C, R, shape, float(y)) < z_max for y in ys])
    if not near.any():
        return None
    starts = np.flatnonzero(near & ~np.r_[False, near[:-1]])
    ends = np.flatnonzero(near & ~np.r_[near[1:], False])
    gap = [min(abs(Y - ys[a]).min(), abs(Y - ys[b]).min()) for a, b in zip(starts, ends)]
    a, b = starts[int(np.argmin(gap))], ends[int(np.argmin(gap))]
    lo = ys[a] if a == 0 else _crossing(C, R, shape, float(ys[a - 1]), float(ys[a]), z_max)
    hi = ys[b] if b == NEAR_SAMPLES - 1 else _crossing(C, R, shape, float(ys[b + 1]), float(ys[b]), z_max)
    z_lo = sil.z_minus if a == 0 else _ray_depth(C, R, shape, lo)
    z_hi = sil.z_plus if b == NEAR_SAMPLES - 1 else _ray_depth(C, R, shape, hi)
    return replace(sil, Y_minus=float(lo), Y_plus=float(hi), z_minus=float(z_lo), z_plus=float(z_hi))


def _crossing(C: np.ndarray, R: np.ndarray, shape, far: float, near: float, z_max: float) -> float:
    """The ordinate between ``far`` (beyond z_max) and ``near`` (nearer) where the object's depth is z_max."""
    for _ in range(40):
        mid = 0.5 * (far + near)
        if abs(near - far) < 1e-6:
            break
        if _ray_depth(C, R, shape, mid) < z_max:
            near = mid
        else:
            far = mid
    return near


def _cylinder_depth(C: np.ndarray, R: np.ndarray, cyl: Cylinder, Y: float) -> float:
    """Depth along the optical axis where the horizontal ray of ordinate Y first meets
    the cylinder's circle (0 from inside it; inf where it misses)."""
    dx, dy = R[2, 0] + Y * R[1, 0], R[2, 1] + Y * R[1, 1]        # the ray's direction, unit depth
    wx, wy = C[0] - cyl.x, C[1] - cyl.y
    a, b, c = dx * dx + dy * dy, wx * dx + wy * dy, wx * wx + wy * wy - cyl.radius ** 2
    if c <= 0.0:
        return 0.0
    disc = b * b - a * c
    if disc < 0.0:
        return math.inf
    t = (-b - math.sqrt(disc)) / a
    return t if t > 0.0 else math.inf


def nearest_obstacle(st: RobotState, cylinders: list[Cylinder], boxes: list[Box] = ()):
    """(d_av, normal_angle, radius, index) of the closest obstacle to M, or None.
    normal_angle is the direction of Q→M in the robot frame; a box's radius is inf
    (its faces are flat; at a corner too, where its outline's curvature is not a
    circle's); index counts the cylinders, then the boxes."""
    best = None
    for i, c in enumerate(cylinders):
        dx, dy = st.x - c.x, st.y - c.y
        rho = math.hypot(dx, dy)
        d_av = rho - c.radius
        if best is None or d_av < best[0]:
            normal = math.atan2(dy, dx) - st.theta
            best = (d_av, wrap(normal), c.radius, i)
    for k, b in enumerate(boxes):
        d_av, normal = box_model(st, b)
        if best is None or d_av < best[0]:
            best = (d_av, normal, math.inf, len(cylinders) + k)
    return best


def outline_distance(obstacle: Cylinder | Box, x: float, y: float) -> float:
    """Signed horizontal distance from (x, y) to a cylinder's or a box's outline (< 0 inside)."""
    if isinstance(obstacle, Box):
        return obstacle.nearest_point(x, y)[2]
    return math.hypot(x - obstacle.x, y - obstacle.y) - obstacle.radius


def box_model(st: RobotState, box: Box) -> tuple[float, float]:
    """(d_av, normal_angle) of a box: the distance from M to the nearest point Q of
    its outline (< 0 inside) and the direction Q→M in the robot frame (M inside: the
    nearest face's outward normal, the way out)."""
    qx, qy, d = box.nearest_point(st.x, st.y)
    dx, dy = st.x - qx, st.y - qy
    if d < 0:
        dx, dy = -dx, -dy
    return d, wrap(math.atan2(dy, dx) - st.theta)


@dataclass(frozen=True)
class FootprintPart:
    """One collision element of the robot, as the ground truth needs it: the convex
    polygon ``vertices`` (a single vertex for a sphere or a vertical cylinder) grown by
    ``radius``, in the frame of the link that carries it (base_link at M, or the pan
    link turned by φ about ``Footprint.pan_origin``), with its height range above the
    floor at rest. A sphere (``sphere``) is round in height too, so that a low obstacle
    meets it as PyBullet's sphere would; any other part is a vertical prism."""

    name: str
    vertices: tuple[tuple[float, float], ...]
    radius: float
    z_min: float
    z_max: float
    sphere: bool = False
    on_pan: bool = False


@dataclass(frozen=True)
class Footprint:
    """The robot's collision geometry (see ``harness.urdf``): what the ground truth's
    clearance and collision are measured from, on every backend."""

    parts: tuple[FootprintPart, ...]
    pan_origin: tuple[float, float] = (0.0, 0.0)

    @staticmethod
    def disc(radius: float, height: float = math.inf) -> "Footprint":
        """A round body centred on M (a robot described without a URDF)."""
        return Footprint((FootprintPart("body", ((0.0, 0.0),), radius, 0.0, height),))

    @functools.cached_property
    def reach(self) -> float:
        """The farthest footprint point from M, over every pan angle."""
        px, py = self.pan_origin
        return max(max(math.hypot(x, y) for x, y in part.vertices) + part.radius
                   + (math.hypot(px, py) if part.on_pan else 0.0) for part in self.parts)


def _polygon_distance(px: float, py: float, vertices) -> float:
    """Signed distance from a point to a convex polygon (< 0 inside; one vertex: a point)."""
    if len(vertices) == 1:
        return math.hypot(px - vertices[0][0], py - vertices[0][1])
    best, sides = math.inf, set()
    for (ax, ay), (bx, by) in zip(vertices, vertices[1:] + vertices[:1]):
        ex, ey, wx, wy = bx - ax, by - ay, px - ax, py - ay
        t = min(max((wx * ex + wy * ey) / (ex * ex + ey * ey), 0.0), 1.0)
        best = min(best, math.hypot(wx - t * ex, wy - t * ey))
        sides.add(ex * wy - ey * wx > 0)
    return -best if len(sides) == 1 else best


def _part_clearance(part: FootprintPart, px: float, py: float, cyl: Cylinder) -> float:
    """Signed distance between one part and a solid cylinder standing on the floor whose
    axis is at (px, py) in the part's frame: exact while apart (3-D, so that a part
    above a low cylinder's top keeps its gap), penetration depth when they overlap."""
    return _prism_clearance(part, _polygon_distance(px, py, part.vertices) - cyl.radius, cyl.height)


def _prism_clearance(part: FootprintPart, dh: float, top: float) -> float:
    """Signed distance between one part and a solid vertical prism standing on the
    floor up to ``top``, from ``dh``: the signed horizontal distance between the
    prism's outline and the part's polygon, before the part's radius."""
    if part.sphere:
        # the centre against the solid prism, less the sphere's radius
        zc = 0.5 * (part.z_min + part.z_max)
        dz = zc - top
        if dh <= 0 and dz <= 0:
            return max(dh, dz) - part.radius
        return math.hypot(max(dh, 0.0), max(dz, 0.0)) - part.radius
    dh -= part.radius
    dz = part.z_min - top
    return dh if dz <= 0 else math.hypot(max(dh, 0.0), dz)


def _convex_distance(P, Q) -> float:
    """Signed distance between two convex polygons (vertex lists in either turning
    sense; P may be a single point): while apart, the least distance from a vertex of
    one to an edge of the other; overlapping, minus the penetration depth, the least
    overlap along the polygons' edge normals (separating-axis theorem)."""
    if len(P) == 1:
        return _polygon_distance(P[0][0], P[0][1], list(Q))
    gap = max(_axis_gap(P, Q), _axis_gap(Q, P))
    if gap <= 0:
        return gap
    return min(_segment_distance(v, a, b) for A, B in ((P, Q), (Q, P)) for v in A for a, b in _edges(B))


def box_gap(a: Box, b: Box) -> float:
    """Signed horizontal distance between two boxes' outlines (< 0: they overlap)."""
    return _convex_distance(a.corners, b.corners)


def _edges(P):
    P = list(P)
    return list(zip(P, P[1:] + P[:1]))


def _axis_gap(P, Q) -> float:
    """The largest gap between the polygons along the outward normals of P's edges."""
    area = sum(ax * by - bx * ay for (ax, ay), (bx, by) in _edges(P))
    sense = -1.0 if area < 0 else 1.0          # a counter-clockwise edge turned clockwise points out
    best = -math.inf
    for (ax, ay), (bx, by) in _edges(P):
        nx, ny = sense * (by - ay), -sense * (bx - ax)
        n = math.hypot(nx, ny)
        best = max(best, min(((qx - ax) * nx + (qy - ay) * ny) / n for qx, qy in Q))
    return best


def _segment_distance(p, a, b) -> float:
    ex, ey, wx, wy = b[0] - a[0], b[1] - a[1], p[0] - a[0], p[1] - a[1]
    t = min(max((wx * ex + wy * ey) / (ex * ex + ey * ey), 0.0), 1.0)
    return math.hypot(wx - t * ex, wy - t * ey)


def footprint_clearance(st: RobotState, cylinders: list[Cylinder], fp: Footprint, boxes: list[Box] = ()) -> float:
    """Distance between the robot's collision geometry in pose ``st`` (pan angle
    included) and the nearest cylinder or box; < 0: collision. It is what PyBullet's
    closest points give over every link of the same URDF."""
    best = _cylinders_clearance(st, cylinders, fp)
    for box in boxes:
        best = min(best, _box_clearance(st, box, fp))
    return best


def _box_clearance(st: RobotState, box: Box, fp: Footprint) -> float:
    """The least signed distance between the footprint's parts and one box: its
    corners in each part's frame, against the part's polygon."""
    c, s = math.cos(st.theta), math.sin(st.theta)
    cp, sp = math.cos(st.phi), math.sin(st.phi)
    ox, oy = fp.pan_origin
    base = [(c * (x - st.x) + s * (y - st.y), -s * (x - st.x) + c * (y - st.y)) for x, y in box.corners]
    pan = [(cp * (x - ox) + sp * (y - oy), -sp * (x - ox) + cp * (y - oy)) for x, y in base]
    return min(_prism_clearance(part, _convex_distance(part.vertices, pan if part.on_pan else base), box.height)
               for part in fp.parts)


def _cylinders_clearance(st: RobotState, cylinders: list[Cylinder], fp: Footprint) -> float:
    """The least signed distance between the footprint's parts and the cylinders."""
    best = math.inf
    c, s = math.cos(st.theta), math.sin(st.theta)
    cp, sp = math.cos(st.phi), math.sin(st.phi)
    ox, oy = fp.pan_origin
    # no part lies farther than ``reach`` from M, so a cylinder's clearance is at least
    # its axis's distance less its radius and the reach: nearest bound first, and the
    # cylinders whose bound is above the best found (by more than any rounding) cannot
    # lower it: the same min, without the parts of the cylinders far off
    bound = sorted((math.hypot(cyl.x - st.x, cyl.y - st.y) - cyl.radius - fp.reach, k)
                   for k, cyl in enumerate(cylinders))
    for lower, k in bound:
        if lower - 1e-9 > best:
            break
        cyl = cylinders[k]
        dx, dy = cyl.x - st.x, cyl.y - st.y
        bx, by = c * dx + s * dy, -s * dx + c * dy              # the axis in the base frame
        qx, qy = cp * (bx - ox) + sp * (by - oy), -sp * (bx - ox) + cp * (by - oy)   # pan frame
        for part in fp.parts:
            best = min(best, _part_clearance(part, qx, qy, cyl) if part.on_pan
                       else _part_clearance(part, bx, by, cyl))
    return best


@dataclass(frozen=True)
class Markers:
    """What must be in sight for each target point to be seen (``harness.board.markers``):
    its marker's probe grid (4, K, 3) and the marker's 4 corners (4, 4, 3), in the world."""

    probes: np.ndarray
    corners: np.ndarray

    @functools.cached_property
    def flat(self) -> np.ndarray:
        """(4·K, 3): every probe, marker by marker."""
        return self.probes.reshape(-1, 3)


@dataclass(frozen=True)
class View:
    """What the exact camera sees of the target at one instant."""

    X: np.ndarray
    Y: np.ndarray
    z: np.ndarray
    u: np.ndarray
    v: np.ndarray
    in_image: np.ndarray      # bool per point (with markers: its whole marker)
    occluded: np.ndarray      # bool per point (ground truth: a segment from C blocked by a cylinder or a box)


def in_image(u, v, z, intr) -> np.ndarray:
    """Points in front of the camera and inside the image (edges included), per point."""
    u, v, z = np.asarray(u), np.asarray(v), np.asarray(z)
    return (z > 0) & (u >= 0) & (u <= intr.width) & (v >= 0) & (v <= intr.height)


def observe_target(points: np.ndarray, C, R, cylinders, intr, markers: Markers | None = None, boxes=()) -> View:
    """The exact view of the target points from (C, R) among ``cylinders`` (a list of
    ``Cylinder`` or their ``cylinder_table``) and ``boxes`` (a list of ``Box`` or their
    ``box_table``). With ``markers`` (the board's), point i is seen as the detector
    sees it: in the image only with its whole marker (its 4 corners: the marker is a
    convex plane square), hidden when the segment from C to any probe of its grid is
    blocked; without, the point alone (the paper's 4-point target)."""
    table = cylinders if isinstance(cylinders, np.ndarray) else cylinder_table(cylinders)
    solids = boxes if isinstance(boxes, np.ndarray) else box_table(boxes)
    if markers is None:
        X, Y, z = project(points, C, R)
        u, v = intr.to_pixels(X, Y)
        return View(X, Y, z, u, v, in_image(u, v, z, intr), segments_hidden(C, points, table, solids))
    n = len(points)
    # the points and the markers' corners in one projection
    X, Y, z = project(np.concatenate([points, markers.corners.reshape(-1, 3)]), C, R)
    u, v = intr.to_pixels(X, Y)
    whole = in_image(u[n:], v[n:], z[n:], intr).reshape(n, -1).all(axis=1)
    hidden = segments_hidden(C, markers.flat, table, solids).reshape(n, -1).any(axis=1)
    return View(X[:n], Y[:n], z[:n], u[:n], v[:n], whole, hidden)


def select_occluder(view: View, C, R, cylinders: list[Cylinder], intr, min_height: float,
                    boxes: list[Box] = ()) -> Silhouette | None:
    """The occluding object O of section III-B: among the cylinders and boxes in the
    image, nearer than the target and taller than ``min_height`` (so that they can
    hide it: they are treated by their 2-D silhouette), the one closest in the image
    to the features (on a tie, the first: cylinders before boxes)."""
    if not (view.z > 0).all():
        return None
    return nearest_silhouette(view.Y, float(view.z.min()), C, R, cylinders, intr, min_height, boxes, view.z)


def nearest_silhouette(Y: np.ndarray, dist_target: float, C, R, cylinders: list[Cylinder], intr,
                       min_height: float = 0.0, boxes: list[Box] = (), z: np.ndarray | None = None) -> Silhouette | None:
    """``select_occluder``'s rule on the features' ordinates ``Y`` and the target's
    distance ``dist_target``: among the cylinders and boxes taller than ``min_height`` whose
    silhouette is in the image and whose closest point is nearer than the target,
    the one closest in the image to the features (0 where a feature lies inside).
    With the features' depths ``z``, an object behind every feature whose column its
    silhouette covers is the target's backdrop (the wall the board hangs on, seen
    obliquely, comes nearer than the board at one end, yet no line of sight to the
    board crosses it): it counts by its part nearer than the board by
    ``OCCLUDER_MARGIN``, as the depth image's rule finds it (``_near_part``)."""
    best, best_d = None, math.inf
    candidates = [(silhouette, c, i) for i, c in enumerate(cylinders)] + \
                 [(box_silhouette, b, k) for k, b in enumerate(boxes)]
    for shape, c, i in candidates:
        if c.height < min_height:
            continue
        sil = shape(C, R, c, i, intr.Y_min, intr.Y_max)
        if sil is None or sil.range >= dist_target:
            continue
        over = (Y >= sil.Y_minus) & (Y <= sil.Y_plus)
        if over.any() and z is not None and _behind(C, R, c, Y[over], z[over]):
            sil = _near_part(C, R, c, sil, Y, float(np.mean(z)) - OCCLUDER_MARGIN)    # the board's centre
            if sil is None:
                continue
            over = (Y >= sil.Y_minus) & (Y <= sil.Y_plus)
        inside = bool(over.any())
        d = 0.0 if inside else float(min(np.abs(Y - sil.Y_minus).min(), np.abs(Y - sil.Y_plus).min()))
        if d < best_d:
            best, best_d = sil, d
    return best
