"""Exact geometry of the paper's world: unicycle + pan kinematics (eq. 1), the
hand-eye camera, the 4-point target, cylinders as occluders and obstacles.

Shared by the kinematic backend, the geometric sensors of simulators, the
ground truth and the scenario checks. Pure numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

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


def segments_hidden(C: np.ndarray, points: np.ndarray, table: np.ndarray) -> np.ndarray:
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


@dataclass(frozen=True)
class Silhouette:
    """A cylinder's image in normalized ordinates, clipped to the image sides."""

    index: int
    Y_minus: float
    Y_plus: float
    z_minus: float
    z_plus: float
    range: float        # distance from C to the closest point of the cylinder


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


def nearest_obstacle(st: RobotState, cylinders: list[Cylinder]):
    """(d_av, normal_angle, radius, index) of the closest cylinder to M, or None.
    normal_angle is the direction of Q→M in the robot frame."""
    best = None
    for i, c in enumerate(cylinders):
        dx, dy = st.x - c.x, st.y - c.y
        rho = math.hypot(dx, dy)
        d_av = rho - c.radius
        if best is None or d_av < best[0]:
            normal = math.atan2(dy, dx) - st.theta
            best = (d_av, wrap(normal), c.radius, i)
    return best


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
    dh = _polygon_distance(px, py, part.vertices) - cyl.radius
    if part.sphere:
        # the centre against the solid cylinder, less the sphere's radius
        zc = 0.5 * (part.z_min + part.z_max)
        dz = zc - cyl.height
        if dh <= 0 and dz <= 0:
            return max(dh, dz) - part.radius
        return math.hypot(max(dh, 0.0), max(dz, 0.0)) - part.radius
    dh -= part.radius
    dz = part.z_min - cyl.height
    return dh if dz <= 0 else math.hypot(max(dh, 0.0), dz)


def footprint_clearance(st: RobotState, cylinders: list[Cylinder], fp: Footprint) -> float:
    """Distance between the robot's collision geometry in pose ``st`` (pan angle
    included) and the nearest cylinder; < 0: collision. It is what PyBullet's closest
    points give over every link of the same URDF."""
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
    occluded: np.ndarray      # bool per point (ground truth: a segment from C blocked by a cylinder)


def in_image(u, v, z, intr) -> np.ndarray:
    """Points in front of the camera and inside the image (edges included), per point."""
    u, v, z = np.asarray(u), np.asarray(v), np.asarray(z)
    return (z > 0) & (u >= 0) & (u <= intr.width) & (v >= 0) & (v <= intr.height)


def observe_target(points: np.ndarray, C, R, cylinders, intr, markers: Markers | None = None) -> View:
    """The exact view of the target points from (C, R) among ``cylinders`` (a list of
    ``Cylinder`` or their ``cylinder_table``). With ``markers`` (the board's), point i
    is seen as the detector sees it: in the image only with its whole marker (its 4
    corners: the marker is a convex plane square), hidden when the segment from C to
    any probe of its grid is blocked; without, the point alone (the paper's 4-point
    target)."""
    table = cylinders if isinstance(cylinders, np.ndarray) else cylinder_table(cylinders)
    if markers is None:
        X, Y, z = project(points, C, R)
        u, v = intr.to_pixels(X, Y)
        return View(X, Y, z, u, v, in_image(u, v, z, intr), segments_hidden(C, points, table))
    n = len(points)
    # the points and the markers' corners in one projection
    X, Y, z = project(np.concatenate([points, markers.corners.reshape(-1, 3)]), C, R)
    u, v = intr.to_pixels(X, Y)
    whole = in_image(u[n:], v[n:], z[n:], intr).reshape(n, -1).all(axis=1)
    hidden = segments_hidden(C, markers.flat, table).reshape(n, -1).any(axis=1)
    return View(X[:n], Y[:n], z[:n], u[:n], v[:n], whole, hidden)


def select_occluder(view: View, C, R, cylinders: list[Cylinder], intr, min_height: float) -> Silhouette | None:
    """The occluding object O of section III-B: among the cylinders in the image,
    nearer than the target and taller than ``min_height`` (so that they can hide
    it: cylinders are treated by their 2-D silhouette), the one closest in the
    image to the features."""
    if not (view.z > 0).all():
        return None
    return nearest_silhouette(view.Y, float(view.z.min()), C, R, cylinders, intr, min_height)


def nearest_silhouette(Y: np.ndarray, dist_target: float, C, R, cylinders: list[Cylinder], intr,
                       min_height: float = 0.0) -> Silhouette | None:
    """``select_occluder``'s rule on the features' ordinates ``Y`` and the target's
    distance ``dist_target``: among the cylinders taller than ``min_height`` whose
    silhouette is in the image and whose closest point is nearer than the target,
    the one closest in the image to the features (0 where a feature lies inside)."""
    best, best_d = None, math.inf
    for i, c in enumerate(cylinders):
        if c.height < min_height:
            continue
        sil = silhouette(C, R, c, i, intr.Y_min, intr.Y_max)
        if sil is None or sil.range >= dist_target:
            continue
        inside = ((Y >= sil.Y_minus) & (Y <= sil.Y_plus)).any()
        d = 0.0 if inside else float(min(np.abs(Y - sil.Y_minus).min(), np.abs(Y - sil.Y_plus).min()))
        if d < best_d:
            best, best_d = sil, d
    return best
