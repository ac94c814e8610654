"""From what the sensors give to what the controller needs.

- ``perceive``: pixels → the paper's normalized (X, Y) (geometric sensors).
- ``TargetDetector``: the 4 target points from a camera image (OpenCV ArUco, sub-pixel
  corners in the marker's fixed order) and their depths (solvePnP on the known size).
- ``occluder_from_depth``: the occluding object's borders Y_obs−, Y_obs+ and depths
  from a linear depth image, as an RGB-D camera gives them.
- ``obstacle_from_sonar``: the local obstacle model of section III-C (d_av, the
  normal at Q, curvature radius, σ) from the ultrasonic ring's ranges.
- ``Perception``: the pipeline the loop runs on each observation.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from drivers.base import Observation, OccluderPx, TargetFeatures
from harness.control import ControlInput, Intrinsics, ObstacleModel, Occluder


def perceive(obs: Observation, intr: Intrinsics) -> ControlInput:
    """Pixels → the paper's (X, Y): X = (v − cy)/fy (down), Y = (cx − u)/fx (left)."""
    if obs.features is None:
        nan = np.full(4, np.nan)
        X, Y, z = nan, nan, nan
    else:
        px = obs.features.points_px
        X, Y = intr.to_normalized(px[:, 0], px[:, 1])
        z = np.asarray(obs.features.depths, float)
    occ = None
    if obs.occluder is not None:
        o = obs.occluder
        occ = Occluder(Y_minus=(intr.cx - o.u_right) / intr.fx, Y_plus=(intr.cx - o.u_left) / intr.fx,
                       z_minus=o.z_right, z_plus=o.z_left)
    return ControlInput(obs.t, X, Y, z, obs.phi, obs.l, occ, obs.obstacle, tuple(obs.obstacles))


# -- camera ---------------------------------------------------------------------------

def camera_matrix(intr: Intrinsics) -> np.ndarray:
    return np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])


def _rgba_parent(image: np.ndarray) -> np.ndarray | None:
    """The (h, w, 4) view over the same pixels when ``image`` is the RGB part of an
    RGBA buffer (what the PyBullet renderer returns: ``rgba[:, :, :3]``), else None.
    OpenCV copies such a 3-channel view with a 4-byte pixel stride before converting
    it (0.28 ms for the detector's window against 0.02 ms from the RGBA pixels)."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or image.strides[1:] != (4, 1):
        return None
    root = image
    while isinstance(root.base, np.ndarray):
        root = root.base
    if not (root.flags.c_contiguous and root.dtype == np.uint8):
        return None
    lo = image.__array_interface__["data"][0]
    h, w = image.shape[:2]
    end = lo + (h - 1) * image.strides[0] + 4 * w if h and w else lo
    r0 = root.__array_interface__["data"][0]
    if image.strides[0] < 4 * w or lo < r0 or end > r0 + root.nbytes:
        return None
    return np.lib.stride_tricks.as_strided(image, shape=(h, w, 4), strides=(image.strides[0], 4, 1),
                                           writeable=False)


def _gray(cv2, image: np.ndarray) -> np.ndarray:
    """RGB (or the RGB part of RGBA) → 8-bit gray; OpenCV's RGB2GRAY and RGBA2GRAY
    weigh R, G, B with the same fixed-point coefficients (the alpha byte is unused)."""
    if image.ndim != 3:
        return image
    rgba = _rgba_parent(image)
    if rgba is not None:
        return cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


class TargetDetector:
    """One ArUco marker whose outer corners are the 4 target points (top-left,
    top-right, bottom-right, bottom-left as the viewer sees them, the order of
    ``harness.world.target_points``)."""

    def __init__(self, intr: Intrinsics, size: float, dictionary: int | None = None, marker_id: int = 0,
                 distortion=None):
        import cv2

        self.cv2 = cv2
        self.intr = intr
        self.K = camera_matrix(intr)
        # a real lens: corners are found in the raw image, then undistorted to the
        # pinhole pixels the controller's (X, Y) assume
        d = np.zeros(5) if distortion is None else np.asarray(distortion, float).reshape(-1)
        self.distortion = d if np.any(d != 0) else None
        self.dist = np.zeros(5)
        self.marker_id = marker_id
        h = 0.5 * size
        self.obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 3
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50 if dictionary is None else dictionary)
        self.detector = cv2.aruco.ArucoDetector(d, params)
        # Tried first: one adaptive-threshold window (3 px) instead of ArUco's three
        # (3, 13, 23). It costs a third less, and on the shipped rendered missions it
        # is also more accurate: where a cylinder's edge meets the marker's border, the
        # wider windows merge the two into one contour and bend a corner by 6-7 px
        # (BENCHMARKS.md). The three-window detector stays the fallback, for images
        # (a real camera's lighting) where one window finds nothing.
        fast = cv2.aruco.DetectorParameters()
        for k in ("cornerRefinementMethod", "cornerRefinementWinSize", "cornerRefinementMaxIterations",
                  "cornerRefinementMinAccuracy"):
            setattr(fast, k, getattr(params, k))
        fast.adaptiveThreshWinSizeMin = fast.adaptiveThreshWinSizeMax = 3
        self.detectors = (cv2.aruco.ArucoDetector(d, fast), self.detector)
        self.last: np.ndarray | None = None      # last detected corners: where to look first

    def _find(self, image: np.ndarray, u0: int = 0, v0: int = 0, half: bool = False) -> np.ndarray | None:
        """Marker corners in ``image`` (offset by u0, v0). ``half``: detect at half
        resolution (a large marker: a quarter of the work), then refine the corners
        at full resolution."""
        cv2 = self.cv2
        gray = _gray(cv2, image)
        small = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) if half else gray
        for detector in self.detectors:
            corners, ids, _ = detector.detectMarkers(small)
            found = [] if ids is None else ids.ravel().tolist()
            if self.marker_id in found:
                break
        else:
            return None
        c = corners[found.index(self.marker_id)].reshape(4, 2).astype(np.float32)
        if half:
            c = (c + 0.5) * 2.0 - 0.5             # pixel centres at integers at both scales
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01)
            c = cv2.cornerSubPix(gray, c.reshape(-1, 1, 2), (5, 5), (-1, -1), crit).reshape(4, 2)
        return c.astype(float) + (u0, v0)

    def detect(self, image: np.ndarray) -> TargetFeatures | None:
        """Look first in a window around the last detection (the marker moves a few
        pixels a period), then in the whole image."""
        px = None
        if self.last is not None:
            H, W = image.shape[:2]
            us, vs = zip(*self.last.tolist())      # the 4 corners (finite: a detection), as floats
            lo, hi = (min(us), min(vs)), (max(us), max(vs))
            size = max(hi[0] - lo[0], hi[1] - lo[1])
            pad = 0.3 * size + 16
            u0, v0 = int(max(lo[0] - pad, 0)), int(max(lo[1] - pad, 0))
            u1, v1 = int(min(hi[0] + pad, W)), int(min(hi[1] + pad, H))
            if u1 - u0 < W or v1 - v0 < H:
                px = self._find(image[v0:v1, u0:u1], u0, v0, half=size > 90)
        if px is None:
            px = self._find(image)
        self.last = px
        if px is None:
            return None
        cv2 = self.cv2
        if self.distortion is not None:
            px = cv2.undistortImagePoints(px.reshape(-1, 1, 2), self.K, self.distortion).reshape(4, 2).astype(float)
        ok, rvec, tvec = cv2.solvePnP(self.obj, px, self.K, self.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            return None
        Rm, _ = cv2.Rodrigues(rvec)
        depths = (self.obj @ Rm.T + tvec.reshape(1, 3))[:, 2]
        return TargetFeatures(px, depths)


def target_depth_from_image(depth: np.ndarray, target_px: np.ndarray) -> float:
    """Median depth over the central half of the target's image box: the board itself,
    as the RGB-D camera measures it (robust where a far, small marker makes PnP's
    depth uncertain by decimetres)."""
    H, W = depth.shape
    c = target_px.mean(axis=0)
    half = 0.25 * (target_px.max(axis=0) - target_px.min(axis=0))
    u0, u1 = int(max(c[0] - half[0], 0)), int(min(c[0] + half[0], W - 1)) + 1
    v0, v1 = int(max(c[1] - half[1], 0)), int(min(c[1] + half[1], H - 1)) + 1
    if u1 <= u0 or v1 <= v0:
        return math.nan
    return _median(depth[v0:v1, u0:u1])


def _median(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a non-empty float array by np.median's own steps (a
    partition that also puts the largest value, or a NaN, last, then the mean of
    the middle one or two), without its wrapper's 15–20 µs."""
    sz = a.size
    kth = [sz // 2 - 1, sz // 2, -1] if sz % 2 == 0 else [(sz - 1) // 2, -1]
    part = np.partition(a, kth, axis=None)
    i = sz // 2
    m = np.mean(part[i - 1:i + 1] if sz % 2 == 0 else part[i:i + 1])
    return float(part[-1]) if np.isnan(part[-1]) else float(m)


def occluder_from_depth(depth: np.ndarray, intr: Intrinsics, target_px: np.ndarray, target_depth: float,
                        camera_height: float, margin: float = 0.25, min_height: float = 0.05,
                        split_jump: float = 0.30) -> OccluderPx | None:
    """Borders of the object most likely to occlude the target, from a linear depth
    image (distance along the optical axis, m).

    Candidate pixels lie in the image rows the target spans, nearer than the target
    (``target_depth``) by ``margin`` and higher than ``min_height`` above the floor
    (back-projected with the camera's known height; the camera axis is horizontal).
    Columns holding candidates form objects, split where the depth jumps by
    ``split_jump``; the object closest in the image to the target points is
    returned, its borders on pixel edges and its depth at each border column.
    """
    if not np.all(np.isfinite(target_px)) or not math.isfinite(target_depth):
        return None
    H, W = depth.shape
    vt = target_px[:, 1].tolist()
    v0 = max(int(math.floor(min(vt))), 0)
    v1 = min(int(math.ceil(max(vt))) + 1, H)
    if v1 <= v0:
        return None
    stride = max(1, (v1 - v0) // 24)        # columns matter; two dozen rows of the band suffice
    band = depth[v0:v1:stride]
    rows = (np.arange(v0, v1, stride, dtype=float) - intr.cy) / intr.fy
    near = band < target_depth - margin
    # the height above the floor (X = (v − cy)/fy points down), only in the columns
    # holding a near pixel: the same numbers as over the whole band, a fraction of the work
    cand = np.zeros_like(near)
    some = np.flatnonzero(near.any(axis=0))
    if some.size:
        height = camera_height - rows[:, None] * band[:, some]
        cand[:, some] = near[:, some] & (height > min_height)
    cols = np.flatnonzero(cand.any(axis=0))
    if cols.size == 0:
        return None
    col_depth = np.where(cand[:, cols], band[:, cols], np.inf).min(axis=0)
    breaks = np.flatnonzero((np.diff(cols) > 1) | (np.abs(np.diff(col_depth)) > split_jump)) + 1
    u_t = target_px[:, 0]
    best, best_d = None, math.inf
    for seg in np.split(np.arange(cols.size), breaks):
        i0, i1 = seg[0], seg[-1]
        u_left, u_right = cols[i0] - 0.5, cols[i1] + 0.5
        inside = np.any((u_t >= u_left) & (u_t <= u_right))
        d = 0.0 if inside else float(min(np.min(np.abs(u_t - u_left)), np.min(np.abs(u_t - u_right))))
        if d < best_d:
            best_d = d
            best = OccluderPx(max(u_left, 0.0), min(u_right, float(W)), float(col_depth[i0]), float(col_depth[i1]))
    return best


# -- ultrasonic ring ------------------------------------------------------------------

@dataclass(frozen=True)
class SonarLayout:
    """Sensor positions (x, y) and axis directions ``yaw`` in the robot frame (M at
    the origin, x forward), horizontal half-beam, and range limits."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    half_beam: float
    range_min: float
    range_max: float
    noise_m: float = 0.01

    @classmethod
    def from_frames(cls, frames: np.ndarray, cfg) -> "SonarLayout":
        """From the URDF's sonar frames (base frame, (S, 4, 4)) and the scenario's
        ``sensors.sonar`` (beam, range limits, noise)."""
        F = np.asarray(frames, float)
        return cls(x=F[:, 0, 3].copy(), y=F[:, 1, 3].copy(), yaw=np.arctan2(F[:, 1, 0], F[:, 0, 0]),
                   half_beam=math.radians(cfg.beam_deg) / 2, range_min=cfg.range_min, range_max=cfg.range_max,
                   noise_m=cfg.noise_m)


_MISS_SLOPE = 10.0        # fit surrogate for a cone the circle misses (see _predicted_ranges)


def _beams(layout: SonarLayout, idx: np.ndarray):
    """What ``_predicted_ranges`` needs of the sensors ``idx``: x, y, the axis's
    cosine and sine, and the directions of the cone's two edges (yaw ± half-beam),
    computed once per fit, not once per evaluation."""
    yaw, hb = layout.yaw[idx], layout.half_beam
    return (layout.x[idx], layout.y[idx], np.cos(yaw), np.sin(yaw),
            np.cos(yaw + hb), np.sin(yaw + hb), np.cos(yaw - hb), np.sin(yaw - hb))


def _predicted_ranges(layout: SonarLayout, idx: np.ndarray, c: np.ndarray, rho, no_echo=None,
                      beams=None) -> np.ndarray:
    """First echo of each sensor's (horizontal) beam on circles (c, rho); c is (2,) or
    (m, 2) with rho (m,), giving (n,) or (m, n). A sensor whose cone misses the circle
    gets ``no_echo``, or for the fit a surrogate continuous with the grazing echo:
    the distance along the cone's edge ray to its closest approach plus
    ``_MISS_SLOPE`` times the miss distance, so an echo the circle does not explain
    pulls it into that cone. (The circle's centre distance less ρ, used before,
    pushed it away: on the paper mission the fit then missed by up to 0.8 rad; with
    slope 1 a circle beside the cone could still explain the echo, a false minimum
    that 40 of 144 noise-free test circles fell into.) ``beams``: ``_beams(layout,
    idx)``, when the caller evaluates the same sensors many times.

    The centre's bearing ψ off the axis is never computed as an angle: the centre is
    inside the cone when cos ψ ≥ cos(half-beam), and the nearer edge is the one on
    the side of sin ψ (the fit's hot path: no arctan2, cos or sin per evaluation)."""
    c = np.asarray(c, float)
    rho = np.asarray(rho, float)[..., None]
    sx, sy, ca, sa, cp, sp, cm, sm = _beams(layout, idx) if beams is None else beams
    wx, wy = c[..., 0:1] - sx, c[..., 1:2] - sy
    dist = np.hypot(wx, wy)
    left = ca * wy - sa * wx >= 0.0                # ψ ≥ 0: the centre is left of the axis
    inside = ca * wx + sa * wy >= math.cos(layout.half_beam) * dist
    ex, ey = np.where(left, cp, cm), np.where(left, sp, sm)
    along = ex * wx + ey * wy
    perp = np.abs(ex * wy - ey * wx)
    edge_hit = along - np.sqrt(np.maximum(rho * rho - perp * perp, 0.0))
    if no_echo is None:
        return np.where(inside, dist - rho, np.where(perp < rho, edge_hit, along + _MISS_SLOPE * (perp - rho)))
    # the cone's edge ray meets the circle ahead of the sensor: an echo
    return np.where(inside, dist - rho, np.where((perp < rho) & (along > 0), edge_hit, no_echo))


def beam_ranges(layout: SonarLayout, circles) -> np.ndarray:
    """Every sensor's first echo (m; inf: none within range) from circles
    ``(x, y, radius)`` in the robot frame, on the beam model the sonar fit uses."""
    idx = np.arange(len(layout.x))
    r = np.full(len(idx), np.inf)
    for cx, cy, rho in circles:
        r = np.minimum(r, _predicted_ranges(layout, idx, np.array([cx, cy], float), float(rho), no_echo=np.inf))
    return np.where((r >= layout.range_min) & (r < layout.range_max), r, np.inf)


_RADIUS_PRIOR = 0.3       # m
_LOG_RADIUS_SIGMA = 0.7   # a weak prior: three echoes barely determine a radius


@dataclass(frozen=True)
class CirclePrior:
    """Gaussian prior on the fit's unknowns x = (cx, cy, log ρ): residual S (x − mean),
    S a square root of the information matrix."""

    mean: np.ndarray
    S: np.ndarray

    @staticmethod
    def radius_only() -> "CirclePrior":
        return CirclePrior(np.array([0.0, 0.0, math.log(_RADIUS_PRIOR)]), np.diag([0.0, 0.0, 1.0 / _LOG_RADIUS_SIGMA]))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


_RADIUS_ONLY = CirclePrior(_frozen(CirclePrior.radius_only().mean), _frozen(CirclePrior.radius_only().S))
_EPS = 1e-6               # finite-difference step of the fit's Jacobian
_PROBE = _frozen(np.vstack([np.zeros(3), _EPS * np.eye(3)]))     # x and its 3 probes
_DIAG = (np.arange(3), np.arange(3))

try:                      # the LAPACK gufunc behind np.linalg.solve (one system, one right-hand side)
    from numpy.linalg._umath_linalg import solve1 as _solve1
except ImportError:       # pragma: no cover - a numpy without it
    _solve1 = None


def _solve3(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(M, b)`` for one small system: the same gufunc (the same
    LAPACK gesv, so the same bits) without the wrapper's per-call checks and error
    state, which cost 3–4 µs of the 4–5. Anything but a finite solution (a singular
    system) is solved again through np.linalg.solve, for its exact outcome
    (LinAlgError)."""
    if _solve1 is not None:
        x = _solve1(M, b, signature="dd->d")
        if np.isfinite(x).all():
            return x
    return np.linalg.solve(M, b)


def _echo_rows(beams: list, half_cos: float, cx: float, cy: float, lr: float, r: list, noise: float):
    """The fit's range residuals (predicted − measured, over the noise) at x = (cx,
    cy, log ρ) and their analytic Jacobian rows, on the model of ``_predicted_ranges``
    (the same three pieces: on the axis, grazing an edge, missing the cone). Plain
    floats: for the 1-6 echoes of one object, 4-8 times cheaper than numpy's
    per-call cost (this is the sonar fit's inner loop)."""
    rho = math.exp(lr) if lr < 700.0 else math.inf
    res, jac = [], []
    for (sx, sy, ca, sa, cp, sp, cm, sm), rk in zip(beams, r):
        wx, wy = cx - sx, cy - sy
        dist = math.hypot(wx, wy)
        if ca * wx + sa * wy >= half_cos * dist:            # the centre inside the cone
            pred = dist - rho
            g = (wx / dist, wy / dist, -rho) if dist > 0.0 else (0.0, 0.0, -rho)
        else:
            ex, ey = (cp, sp) if ca * wy - sa * wx >= 0.0 else (cm, sm)
            along, cross = ex * wx + ey * wy, ex * wy - ey * wx
            perp, sgn = abs(cross), (1.0 if cross >= 0.0 else -1.0)
            dpx, dpy = -sgn * ey, sgn * ex                  # ∂perp/∂(cx, cy)
            if perp < rho:                                  # the edge ray meets the circle
                q = math.sqrt(rho * rho - perp * perp)
                pred = along - q
                k = perp / q if q > 0.0 else math.inf
                g = (ex + k * dpx, ey + k * dpy, -rho * rho / q if q > 0.0 else -math.inf)
            else:
                pred = along + _MISS_SLOPE * (perp - rho)
                g = (ex + _MISS_SLOPE * dpx, ey + _MISS_SLOPE * dpy, -_MISS_SLOPE * rho)
        res.append((pred - rk) / noise)
        jac.append((g[0] / noise, g[1] / noise, g[2] / noise))
    return res, jac


def _normal_equations(res: list, jac: list):
    """(JᵀJ as 3 rows, Jᵀres, resᵀres), accumulated row by row."""
    a00 = a01 = a02 = a11 = a12 = a22 = g0 = g1 = g2 = cost = 0.0
    for (j0, j1, j2), e in zip(jac, res):
        a00 += j0 * j0
        a01 += j0 * j1
        a02 += j0 * j2
        a11 += j1 * j1
        a12 += j1 * j2
        a22 += j2 * j2
        g0 += j0 * e
        g1 += j1 * e
        g2 += j2 * e
        cost += e * e
    return [[a00, a01, a02], [a01, a11, a12], [a02, a12, a22]], [g0, g1, g2], cost


def _solve3_py(M: list, b: list) -> list:
    """The 3×3 system M x = b by Cramer's rule (M is LM-damped, positive definite);
    anything but a finite answer goes to np.linalg.solve for its exact outcome."""
    (a, b_, c), (d, e, f), (g, h, i) = M
    det = a * (e * i - f * h) - b_ * (d * i - f * g) + c * (d * h - e * g)
    if det != 0.0 and math.isfinite(det):
        x0 = (b[0] * (e * i - f * h) - b_ * (b[1] * i - f * b[2]) + c * (b[1] * h - e * b[2])) / det
        x1 = (a * (b[1] * i - f * b[2]) - b[0] * (d * i - f * g) + c * (d * b[2] - b[1] * g)) / det
        x2 = (a * (e * b[2] - b[1] * h) - b_ * (d * b[2] - b[1] * g) + b[0] * (d * h - e * g)) / det
        if math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2):
            return [x0, x1, x2]
    return np.linalg.solve(np.array(M, float), np.array(b, float)).tolist()


def _fit_circle(layout: SonarLayout, idx: np.ndarray, r: np.ndarray, noise: float = 0.01,
                prior: CirclePrior | None = None, prior_start_only: bool = False):
    """Circle (centre, radius) whose beam-model echoes match the ranges ``r`` of the
    sensors ``idx``, with the information matrix of (cx, cy, log ρ) at the solution,
    or None.

    Levenberg–Marquardt on (cx, cy, log ρ) with the ranges weighted by the sonar
    noise and a Gaussian prior: by default a weak one on log ρ alone (a few echoes from
    wide beams leave the radius nearly unobservable: without it near-collinear returns
    give a needle or a wall); with a track's prediction (``ObstacleTracker``), that
    prediction. The beam model is piecewise (on a sensor's axis, grazing a cone's
    edge, missing it), so the cost has local minima: LM starts from each echoing
    sensor's axis at the prior radius, and from the prior's mean, and the lowest
    cost wins; ``prior_start_only``: from the prior's mean alone (a track's first try)."""
    if prior is None:
        prior = _RADIUS_ONLY
        starts = []
    else:
        starts = [[float(v) for v in prior.mean]]
    for k in range(0 if prior_start_only else len(idx)):
        i = int(idx[k])
        reach = float(r[k]) + _RADIUS_PRIOR
        starts.append([float(layout.x[i]) + reach * math.cos(float(layout.yaw[i])),
                       float(layout.y[i]) + reach * math.sin(float(layout.yaw[i])), math.log(_RADIUS_PRIOR)])
    beams = list(zip(*(b.tolist() for b in _beams(layout, idx))))
    half_cos = math.cos(layout.half_beam)
    rl = [float(v) for v in r]
    mean = [float(v) for v in prior.mean]
    S = prior.S.tolist()

    def rows(x):                             # residuals and Jacobian: the echoes, then the prior
        res, jac = _echo_rows(beams, half_cos, x[0], x[1], x[2], rl, noise)
        dx = [x[0] - mean[0], x[1] - mean[1], x[2] - mean[2]]
        res += [s[0] * dx[0] + s[1] * dx[1] + s[2] * dx[2] for s in S]
        return res, jac + [tuple(s) for s in S]

    best = None
    for x in starts:
        lam = 1e-3
        A, g, cost = _normal_equations(*rows(x))
        for _ in range(15):
            M = [[A[a][b] + (lam * (A[a][a] + 1e-12) if a == b else 0.0) for b in range(3)] for a in range(3)]
            step = _solve3_py(M, [-g[0], -g[1], -g[2]])
            trial = [x[0] + step[0], x[1] + step[1], x[2] + step[2]]
            At, gt, new = _normal_equations(*rows(trial))
            if new < cost:
                x, A, g, lam = trial, At, gt, lam * 0.3
                done = cost - new < 1e-6 * cost + 1e-9 or max(map(abs, step)) < 1e-6
                cost = new
                if done:
                    break
            else:
                lam *= 10.0
                if lam > 1e4:
                    break
        if all(map(math.isfinite, x)) and math.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, x, A)
    if best is None:
        return None
    _, x, A = best
    return np.array(x[:2]), float(math.exp(x[2])), np.array(A)


@dataclass(frozen=True)
class SonarEstimate:
    model: ObstacleModel | None
    clusters: int                      # separate objects echoing within range
    centre: np.ndarray | None = None   # fitted circle centre, robot frame (for drawing)
    fit: tuple | None = None           # (x = (cx, cy, log ρ), information) of the returned object's circle
    tracked: bool = False              # the fit used the track's prediction as its prior


def obstacle_from_sonar(ranges: np.ndarray, layout: SonarLayout, max_radius: float = 5.0,
                        join_gap: float = 0.35, fit_within: float = 1.2,
                        prior: CirclePrior | None = None, gate_m: float = 0.1) -> SonarEstimate:
    """Local model of the closest obstacle from the ring's ranges (section III-C).

    Echo points (on each sensor's axis) are grouped into objects by adjacency on the
    ring. Each object gets a circle fit on the sensors' beam model with a weak
    radius prior (σ = +1 when the centre lies beyond the echoes: convex, −1
    otherwise); when the fit fails or its radius exceeds ``max_radius`` the object
    is treated as flat (radius inf). Objects whose nearest echo is farther than
    ``fit_within`` from M (beyond ξ+, where the controller only needs d_av) skip the
    fit and are treated as flat. The object whose closest point Q is nearest to M is
    returned.

    ``prior``: a tracked obstacle's predicted circle (``ObstacleTracker``). The one
    object whose echoes agree with it is fitted with it as the prior; the result
    stands if every echo is within ``gate_m`` of its circle and the circle is where
    the track allowed, else that object is fitted afresh.
    """
    r = np.asarray(ranges, float)
    valid = np.isfinite(r) & (r < layout.range_max)
    if not valid.any():
        return SonarEstimate(None, 0)
    rr = np.where(valid, r, 0.0)
    px = layout.x + rr * np.cos(layout.yaw)
    py = layout.y + rr * np.sin(layout.yaw)
    n = len(r)
    ids = np.flatnonzero(valid)
    # group consecutive echoing sensors around the ring
    groups: list[list[int]] = []
    fx, fy = px.tolist(), py.tolist()     # the same numbers as Python floats (cheaper one at a time)
    for i in ids.tolist():
        if groups and groups[-1][-1] == i - 1 and math.hypot(fx[i] - fx[i - 1], fy[i] - fy[i - 1]) < join_gap:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    if len(groups) > 1 and groups[0][0] == 0 and groups[-1][-1] == n - 1 \
            and math.hypot(px[0] - px[n - 1], py[0] - py[n - 1]) < join_gap:
        groups[0] = groups.pop() + groups[0]
    noise = max(layout.noise_m, 1e-3)
    # the track belongs to one object at most: the one its circle predicts best
    tracked_group = _associate(layout, groups, r, prior, noise) if prior is not None else None
    best: SonarEstimate | None = None
    best_d = math.inf
    pxy = np.column_stack([px, py])       # echo points; a group's rows are its points
    ring = np.hypot(px, py)               # their distances from M
    for g in groups:
        idx = np.array(g)
        pts = pxy[idx]
        model, centre, fit, tracked = None, None, None, False
        dist = ring[idx]
        near = float(np.min(dist))
        if near <= fit_within:
            if g is tracked_group:
                # from the prediction alone first: it is nearly always in the right basin
                for only in (True, False):
                    fit = _fit_circle(layout, idx, r[idx], noise, prior, prior_start_only=only)
                    tracked = fit is not None and _consistent(layout, idx, r[idx], fit, prior, gate_m)
                    if tracked:
                        break
            if not tracked:
                fit = _fit_circle(layout, idx, r[idx], noise)
        if fit is not None and fit[1] <= max_radius:
            c, rho, info = fit
            rc = math.hypot(*c)
            sigma = 1 if rc > float(np.mean(dist)) else -1
            d_av = rc - rho if sigma > 0 else rho - rc
            normal = math.atan2(-c[1], -c[0]) if sigma > 0 else math.atan2(c[1], c[0])
            model, centre = ObstacleModel(d_av, normal, rho, sigma), c
            fit = (np.array([c[0], c[1], math.log(rho)]), info) if sigma > 0 else None   # concave: no track
        else:
            fit = None
        tracked = tracked and fit is not None
        if model is None:
            # flat: the plane through the echoes (one echo: normal along its sensor axis)
            if len(g) >= 2:
                mean = pts.mean(axis=0)
                _, _, vt = np.linalg.svd(pts - mean)
                nrm = vt[-1]
                if nrm @ mean > 0:
                    nrm = -nrm                      # point from the wall towards M
                d_av = float(-(nrm @ mean))
            else:
                nrm = -np.array([math.cos(layout.yaw[g[0]]), math.sin(layout.yaw[g[0]])])
                d_av = float(-(nrm @ pts[0]))
            model = ObstacleModel(d_av, math.atan2(nrm[1], nrm[0]), math.inf, 1)
        if model.d_av < best_d:
            best_d = model.d_av
            best = SonarEstimate(model, len(groups), centre, fit, tracked)
    return best


def _associate(layout: SonarLayout, groups: list[list[int]], r: np.ndarray, prior: CirclePrior, noise: float,
               gate_m: float = 0.2, n_sigma: float = 3.0):
    """The group whose echoes all lie within max(``gate_m``, ``n_sigma``·spread) of the
    ranges the prior's circle predicts (spread: the innovation's, H P Hᵀ + σ²), the one
    that agrees best (mean squared normalised innovation) if several do; None if none does. Obstacles stand at least 2 d+ apart
    (section III-C), so 0.2 m never confuses two of them, and it admits an echo
    grazing a cone's edge, whose range moves with the circle far more than a
    linearised spread says."""
    eps = _EPS
    X = prior.mean[None, :] + _PROBE
    P = np.linalg.inv(prior.S.T @ prior.S)
    best, best_score = None, math.inf
    # every group's sensors in one evaluation (element by element, the same numbers)
    every = np.array([i for g in groups for i in g], dtype=np.intp)
    pred_all = _predicted_ranges(layout, every, X[:, :2], np.exp(X[:, 2]))
    k0 = 0
    for g in groups:
        idx = every[k0:k0 + len(g)]
        pred = pred_all[:, k0:k0 + len(g)]
        k0 += len(g)
        H = (pred[1:] - pred[0]).T / eps
        spread = np.sqrt(np.einsum("ij,jk,ik->i", H, P, H) + noise * noise)
        innov = np.abs(pred[0] - r[idx])
        if np.all(innov <= np.maximum(gate_m, n_sigma * spread)):
            score = float(np.mean((innov / spread) ** 2))
            if score < best_score:
                best, best_score = g, score
    return best


def _consistent(layout: SonarLayout, idx: np.ndarray, r: np.ndarray, fit, prior: CirclePrior, gate_m: float,
                max_mahalanobis: float = 4.0) -> bool:
    """The tracked fit explains every echo (within ``gate_m``) and lies where the track
    said it could (Mahalanobis distance from the prediction; 4 ≈ χ²₃ at 99.9 %). The
    test is on the fit, not on the innovations: an echo grazing a cone's edge moves
    with the circle too non-linearly for a linearised gate."""
    c, rho, _ = fit
    x = np.array([c[0], c[1], math.log(rho)])
    pred = _predicted_ranges(layout, idx, c, rho)
    return bool(np.all(np.abs(pred - r) <= gate_m)) and float(np.linalg.norm(prior.S @ (x - prior.mean))) <= max_mahalanobis


class ObstacleTracker:
    """Carries the closest obstacle's circle from one period to the next (obstacles
    are static), so each fit starts from everything the earlier echoes said.

    A single period's fit rests on 2–4 echoes from 30° beams: its centre, and so the
    normal at Q, can be off by 0.8 rad from one period to the next (measured on the
    paper mission), and the avoidance law turns the base with it. The track's
    circle is moved through the odometry's motion since its last fit (an arc of
    length Δl turning by Δθ), its covariance grown by the odometry's error,
    and used as the prior of the next fit of the object that agrees with it: a MAP
    update, the iterated-EKF step for a static landmark. A disagreeing object, a
    flat one or none within range drops the track, and the next fit starts afresh.
    Without odometry heading (a backend that gives none) nothing is carried.
    """

    #: odometry error per period: a fixed part (wheel slip) and parts proportional to
    #: the distance driven and the angle turned (m, m/m, rad/rad)
    SIGMA_FIXED = 0.005
    SIGMA_PER_M = 0.05
    SIGMA_PER_RAD = 0.05
    SIGMA_LOG_RADIUS = 0.02

    def __init__(self, layout: SonarLayout):
        self.layout = layout
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None       # (cx, cy, log ρ), robot frame at the last fit
        self.info: np.ndarray | None = None
        self.odo: tuple[float, float] | None = None

    def predicted(self, l: float, heading: float) -> CirclePrior | None:
        """The track's circle in the current robot frame, as a prior."""
        if self.x is None or self.odo is None:
            return None
        dl, dth = l - self.odo[0], heading - self.odo[1]
        # an arc of length Δl turning by Δθ: its chord lies along the mean heading
        chord = dl * (math.sin(0.5 * dth) / (0.5 * dth) if abs(dth) > 1e-9 else 1.0)
        d = chord * np.array([math.cos(0.5 * dth), math.sin(0.5 * dth)])
        c, s = math.cos(dth), math.sin(dth)
        Rt = np.array([[c, s], [-s, c]])            # previous robot frame → current one
        mean = np.r_[Rt @ (self.x[:2] - d), self.x[2]]
        A = np.eye(3)
        A[:2, :2] = Rt
        P = A @ np.linalg.inv(self.info + 1e-9 * np.eye(3)) @ A.T
        rc = float(np.hypot(*mean[:2]))
        sp = self.SIGMA_FIXED + self.SIGMA_PER_M * abs(dl) + self.SIGMA_PER_RAD * abs(dth) * rc
        P = P + np.diag([sp * sp, sp * sp, self.SIGMA_LOG_RADIUS ** 2])
        return CirclePrior(mean, np.linalg.cholesky(np.linalg.inv(P)).T)

    def __call__(self, ranges: np.ndarray, l: float, heading: float | None) -> SonarEstimate:
        prior = self.predicted(l, heading) if heading is not None else None
        est = obstacle_from_sonar(ranges, self.layout, prior=prior)
        if heading is not None and est.fit is not None:
            self.x, self.info = est.fit
            self.odo = (float(l), float(heading))
        else:
            self.reset()
        return est


# -- the pipeline -------------------------------------------------------------------

class Perception:
    """Runs on each observation: detectors where the backend gave raw sensor data,
    pass-through where it gave exact (geometric) data. Stage times go to ``stages``."""

    def __init__(self, intr: Intrinsics, target_size: float | None = None, camera_height: float | None = None,
                 sonar_layout: SonarLayout | None = None, stages=None, distortion=None):
        self.intr = intr
        self.detector = TargetDetector(intr, target_size, distortion=distortion) if target_size is not None else None
        self.camera_height = camera_height
        self.sonar_layout = sonar_layout
        self.tracker = ObstacleTracker(sonar_layout) if sonar_layout is not None else None
        self.stages = stages
        self.last_sonar: SonarEstimate | None = None

    @classmethod
    def for_run(cls, sc, driver, stages=None) -> "Perception":
        return cls(sc.intrinsics, sc.target.size, sc.robot.camera_height,
                   getattr(driver, "sonar_layout", None), stages, getattr(driver, "distortion", None))

    def _t(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        if self.stages is not None:
            self.stages.add(name, t1 - t0)
        return t1

    def __call__(self, obs: Observation) -> tuple[Observation, ControlInput]:
        changes = {}
        t0 = time.perf_counter()
        if obs.image is not None and obs.features is None and self.detector is not None:
            feats = self.detector.detect(obs.image)
            changes["features"] = feats
            t0 = self._t("detect_pnp", t0)
            if feats is not None and obs.depth_image is not None and self.camera_height is not None:
                z_t = target_depth_from_image(obs.depth_image, feats.points_px)
                if not math.isfinite(z_t):
                    z_t = float(np.min(feats.depths))
                changes["occluder"] = occluder_from_depth(obs.depth_image, self.intr, feats.points_px, z_t,
                                                          self.camera_height)
            t0 = self._t("occluder", t0)
        if obs.sonar is not None and obs.obstacle is None and self.sonar_layout is not None:
            est = self.tracker(obs.sonar, obs.l, obs.heading)
            self.last_sonar = est
            changes["obstacle"] = est.model
            t0 = self._t("sonar_fit", t0)
        if changes:
            if type(obs) is Observation:        # dataclasses.replace's result, without its field walk
                obs = Observation(**{**obs.__dict__, **changes})
            else:
                obs = replace(obs, **changes)
        return obs, perceive(obs, self.intr)
