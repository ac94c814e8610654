"""The occluding object's borders Y_obs−, Y_obs+ and depths (section III-B) from a
linear depth image, as an RGB-D camera gives them, and the board's own depth."""

from __future__ import annotations

import math

import numpy as np

from harness.messages import OccluderPx
from harness.world import OCCLUDER_MARGIN
from harness.sensors import Intrinsics


def target_depth_from_image(depth: np.ndarray, target_px: np.ndarray) -> float:
    """Median depth over the central half of the target's image box: the board itself,
    as the RGB-D camera measures it (robust where far, small markers make PnP's
    depth uncertain by decimetres). Only the points found count (NaN rows are
    skipped); NaN when none is."""
    H, W = depth.shape
    found = [(u, v) for u, v in target_px.tolist() if math.isfinite(u) and math.isfinite(v)]
    if not found:
        return math.nan
    # the box in plain floats (four points: numpy's calls cost more than the sums);
    # the mean adds row by row, as numpy's mean over axis 0 does
    us, vs = [u for u, _ in found], [v for _, v in found]
    cu, cv = _row_sum(us) / len(us), _row_sum(vs) / len(vs)
    hu, hv = 0.25 * (max(us) - min(us)), 0.25 * (max(vs) - min(vs))
    u0, u1 = int(max(cu - hu, 0)), int(min(cu + hu, W - 1)) + 1
    v0, v1 = int(max(cv - hv, 0)), int(min(cv + hv, H - 1)) + 1
    if u1 <= u0 or v1 <= v0:
        return math.nan
    box = (slice(v0, v1), slice(u0, u1))
    # a depth image that computes its own median (a linearised depth buffer) is asked
    # for it: the same number, without linearising the whole box first
    fast = getattr(depth, "median", None)
    return fast(box) if fast is not None else _median(depth[box])


def _row_sum(xs: list) -> float:
    """Left to right, as numpy adds the rows of a reduction over axis 0."""
    total = xs[0]
    for x in xs[1:]:
        total += x
    return total


def depths_at(depth: np.ndarray, px: np.ndarray) -> np.ndarray:
    """The depth image at each point's pixel (NaN for points not found or outside
    the image). A point found has its marker in sight, so this is the board itself,
    as the depth camera measures it (PnP's depths of far, small markers are off by
    decimetres)."""
    H, W = depth.shape
    out = np.full(len(px), np.nan)
    at, rows, cols = [], [], []
    for i, (u, v) in enumerate(px.tolist()):
        if math.isfinite(u) and math.isfinite(v):
            c, r = int(round(u)), int(round(v))
            if 0 <= c < W and 0 <= r < H:
                at.append(i)
                rows.append(r)
                cols.append(c)
    if at:      # one gather: a lazy depth image linearises the pixels together, not one call each
        out[at] = depth[rows, cols]
    return out


def _median(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a non-empty float array by np.median's own steps (a
    partition that also puts the largest value, or a NaN, last, then the mean of
    the middle one or two), without its wrapper's overhead, which outweighs the
    partition on the few values of a box."""
    sz = a.size
    kth = [sz // 2 - 1, sz // 2, -1] if sz % 2 == 0 else [(sz - 1) // 2, -1]
    part = np.partition(a, kth, axis=None)
    i = sz // 2
    m = np.mean(part[i - 1:i + 1] if sz % 2 == 0 else part[i:i + 1])
    return float(part[-1]) if np.isnan(part[-1]) else float(m)


BOARD_BEYOND_POINTS = 1.0     # the board's edges lie within this fraction of its points' spread beyond them


def _candidate_depth(u_t: np.ndarray, z_t: np.ndarray | None, target_depth: float, W: int):
    """Per image column, the depth an occluder must be nearer than (before the margin):
    the target's, and over the board's columns also the board's own there. The board
    is a vertical plane, so 1/z is affine in u; it is fitted to the points found (two
    columns of them at least), over the points' columns widened on each side by
    ``BOARD_BEYOND_POINTS`` of their spread (the markers' outer halves and the grey
    border reach 0.5-0.65 of it, the near side of a board seen at an angle the most)."""
    if z_t is None:
        return target_depth
    # the (at most four) points in plain floats: numpy's calls cost more than the sums
    # (numpy's 1-D mean adds left to right below 8 elements, as _row_sum does)
    pts = [(u, 1.0 / z) for u, z in zip(u_t.tolist(), z_t.tolist()) if math.isfinite(z) and z > 0]
    u = [p[0] for p in pts]
    spread = max(u) - min(u) if u else 0.0
    if spread < 2.0:
        return target_depth
    inv = [p[1] for p in pts]
    u_mean, inv_mean = _row_sum(u) / len(u), _row_sum(inv) / len(inv)
    # the least-squares line, without np.polyfit's overhead; the dot products stay
    # numpy's (fused multiply-adds, which plain floats cannot reproduce bit for bit)
    du = np.array([x - u_mean for x in u])
    b = float(du @ np.array([y - inv_mean for y in inv]) / (du @ du))
    a = inv_mean - b * u_mean
    lo = max(int(math.floor(min(u) - BOARD_BEYOND_POINTS * spread)), 0)
    hi = min(int(math.ceil(max(u) + BOARD_BEYOND_POINTS * spread)) + 1, W)
    thr = np.full(W, target_depth)
    if hi > lo:
        inv_b = a + b * np.arange(lo, hi, dtype=float)
        board = np.where(inv_b > 0, 1.0 / np.maximum(inv_b, 1e-9), np.inf)
        thr[lo:hi] = np.minimum(target_depth, board)
    return thr


def occluder_from_depth(depth: np.ndarray, intr: Intrinsics, target_px: np.ndarray, target_depth: float,
                        camera_height: float, margin: float = OCCLUDER_MARGIN, min_height: float = 0.05,
                        split_jump: float = 0.30, point_depths: np.ndarray | None = None) -> OccluderPx | None:
    """Borders of the object most likely to occlude the target, from a linear depth
    image (distance along the optical axis, m).

    Candidate pixels lie in the image rows the target spans, nearer than the target
    (``target_depth``) by ``margin`` and higher than ``min_height`` above the floor
    (back-projected with the camera's known height; the camera axis is horizontal).
    Over the board's own columns they must also be nearer by ``margin`` than the
    board there (``point_depths``, the depth image at the points, give its plane): a
    board seen at an angle has an edge nearer than its median depth, and it is no
    occluder.
    Columns holding candidates form objects, split where the depth jumps by
    ``split_jump``; the object closest in the image to the target points is
    returned, its borders on pixel edges and its depth at each border column.
    Only the target points found count (NaN rows are skipped); None when none is.
    """
    if not math.isfinite(target_depth):
        return None
    if point_depths is not None:
        point_depths = np.where(np.isfinite(target_px).all(axis=1), point_depths, np.nan)
    if not np.isfinite(target_px).all():
        keep = np.isfinite(target_px).all(axis=1)
        target_px = target_px[keep]
        point_depths = None if point_depths is None else point_depths[keep]
        if len(target_px) == 0:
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
    near = band < _candidate_depth(target_px[:, 0], point_depths, target_depth, W) - margin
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
