"""The perception's fast paths against independent evidence: the sonar fit's analytic
Jacobian against central differences of the beam model, its 3×3 algebra in plain
floats against numpy's LAPACK, the flat (wall) model against the SVD line, the
median against numpy's, the gray conversion from RGBA pixels against OpenCV's RGB
one. The shipped missions' traces are pinned in tests/test_golden_traces.py. No
timing is asserted here (``harness bench`` prints the figures)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from harness import sensors as S
from harness.perception import ObstacleTracker
from harness.perception import occluder as O
from harness.perception import sonar_fit as F
from harness.perception import sonar_objects as SO
from harness.pixels import rgba_parent, to_gray


def test_fit_jacobian_is_the_beam_models(sonar_layout):
    """The fit's residuals equal the beam model's ranges (``_predicted_ranges``, the
    numpy implementation), and its analytic Jacobian their central differences, on
    every piece (inside the cone, grazing an edge, missing it); points within 1e-4
    of a piece's boundary, where the model has a kink, are left out."""
    rng = np.random.default_rng(12)
    pieces = set()
    h = 1e-6
    for _ in range(400):
        n = int(rng.integers(1, 6))
        idx = np.sort(rng.choice(16, n, replace=False))
        x = np.array([*rng.uniform(-2.5, 2.5, 2), rng.uniform(-2.5, 0.5)])
        r = rng.uniform(0.1, 2.0, n)
        beams = list(zip(*(b.tolist() for b in S._beams(sonar_layout, idx))))
        res, jac = F._echo_rows(beams, math.cos(sonar_layout.half_beam), *x, r.tolist(), 0.01)

        def model(x):
            return (S._predicted_ranges(sonar_layout, idx, x[None, :2], np.exp(x[None, 2]))[0] - r) / 0.01

        assert np.allclose(res, model(x), rtol=0, atol=1e-9)
        fd = np.column_stack([(model(x + h * e) - model(x - h * e)) / (2 * h) for e in np.eye(3)])
        # the kinks: the cone's boundary (cos ψ = cos half-beam), the grazing circle (perp = ρ)
        w = x[:2] - np.column_stack([sonar_layout.x[idx], sonar_layout.y[idx]])
        dist = np.hypot(w[:, 0], w[:, 1])
        cos_psi = (np.cos(sonar_layout.yaw[idx]) * w[:, 0] + np.sin(sonar_layout.yaw[idx]) * w[:, 1]) / dist
        smooth = np.abs(cos_psi - math.cos(sonar_layout.half_beam)) > 1e-4
        edge = sonar_layout.yaw[idx] + np.where(np.sin(sonar_layout.yaw[idx]) * -w[:, 0] + np.cos(sonar_layout.yaw[idx]) * w[:, 1] >= 0,
                                          sonar_layout.half_beam, -sonar_layout.half_beam)
        perp = np.abs(np.cos(edge) * w[:, 1] - np.sin(edge) * w[:, 0])
        rho = math.exp(x[2])
        smooth &= np.abs(perp - rho) > 1e-3 * max(rho, 1.0)
        for k in np.flatnonzero(smooth):
            piece = "inside" if cos_psi[k] >= math.cos(sonar_layout.half_beam) else "edge" if perp[k] < rho else "miss"
            pieces.add(piece)
            assert np.allclose(jac[k], fd[k], rtol=1e-5, atol=1e-4), (piece, jac[k], fd[k])
    assert pieces == {"inside", "edge", "miss"}


def test_fit_3x3_solve_is_numpys():
    rng = np.random.default_rng(13)
    for _ in range(300):
        J = rng.normal(size=(6, 3))
        M = J.T @ J + 1e-3 * np.eye(3)
        b = rng.normal(size=3)
        assert np.allclose(F._solve3_py(M.tolist(), b.tolist()), np.linalg.solve(M, b), rtol=1e-9, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        F._solve3_py([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [1.0, 1.0, 1.0]], [1.0, 2.0, 3.0])


def test_gray_from_the_rgba_pixels_equals_the_rgb_conversion():
    rng = np.random.default_rng(4)
    rgba = rng.integers(0, 256, (120, 160, 4), dtype=np.uint8)
    rgb = rgba[:, :, :3]
    for _ in range(200):
        v0, u0 = rng.integers(0, 119), rng.integers(0, 159)
        v1, u1 = rng.integers(v0 + 1, 121), rng.integers(u0 + 1, 161)
        w = rgb[v0:v1, u0:u1]
        assert rgba_parent(w) is not None
        assert np.array_equal(to_gray(cv2, w), cv2.cvtColor(np.ascontiguousarray(w), cv2.COLOR_RGB2GRAY))
    # not an RGBA buffer's RGB part: plain conversion
    for img in (np.ascontiguousarray(rgb), rgb[:, ::-1], rgb[::-1], rgba[:, :, 1:4][:, :, ::-1]):
        assert rgba_parent(img) is None
        assert np.array_equal(to_gray(cv2, img), cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY))
    g = rgba[:, :, 0]
    assert to_gray(cv2, g) is g


# The target detector's equivalence tests compared it with the one-marker detector it
# replaced; the target is now four markers (tests/test_target_four.py checks every
# marker against its exact centre, with and without the one-window pass).


def test_the_renderers_own_rgb_view_gives_its_rgba_buffer():
    """The renderer's image is ``rgba[:, :, :3]`` of its own buffer: the view found
    without walking the bases is the buffer's pixels, read only."""
    rng = np.random.default_rng(5)
    rgba = rng.integers(0, 256, (48, 64, 4), dtype=np.uint8)
    view = rgba_parent(rgba[:, :, :3])
    assert view is not None and view.shape == rgba.shape and np.array_equal(view, rgba)
    assert not view.flags.writeable and np.shares_memory(view, rgba)
    assert np.array_equal(to_gray(cv2, rgba[:, :, :3]), cv2.cvtColor(np.ascontiguousarray(rgba[:, :, :3]),
                                                                    cv2.COLOR_RGB2GRAY))


def test_median_is_numpys():
    rng = np.random.default_rng(7)
    for n in range(1, 300):
        for dt in (np.float32, np.float64):
            a = (rng.random((n, 3)) * 10).astype(dt)
            if n % 9 == 0:
                a[rng.integers(n), 1] = np.nan
            x, y = float(np.median(a[:, 1:])), O._median(a[:, 1:])
            assert x == y or (math.isnan(x) and math.isnan(y))


def test_a_depth_buffers_median_is_that_of_its_linearised_slice():
    """LinearDepth.median selects the middle values in the raw depth buffer and
    linearises only them: the median of the linearised slice, bit for bit (odd and
    even sizes, ties, a far plane of 1.0, nearly constant patches)."""
    from drivers.pybullet.camera import LinearDepth

    rng = np.random.default_rng(11)
    for k in range(3000):
        h, w = (int(x) for x in rng.integers(1, 60, 2))
        base = rng.choice([0.0, 0.9, 0.99, 0.999])
        buf = (base + rng.random((h, w)) * (1 - base) * rng.choice([1.0, 0.01, 1e-4])).astype(np.float32)
        buf = np.minimum(buf, np.float32(1.0))
        if k % 7 == 0:
            buf = np.round(buf, 3).astype(np.float32)
        if k % 11 == 0:
            buf[rng.integers(h), :] = np.float32(1.0)
        d = LinearDepth(buf)
        v0, u0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        box = (slice(v0, h), slice(u0, w))
        assert d.median(box) == O._median(d[box])


def _random_info(rng, cond: float) -> np.ndarray:
    """A symmetric positive definite 3 × 3 information matrix of condition ``cond``,
    scaled like the fit's (echo rows over a 1 cm noise)."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    ev = 1e4 * np.geomspace(1.0, 1.0 / cond, 3)
    return Q @ np.diag(ev) @ Q.T


def test_moved_in_plain_floats_is_numpys():
    """``_moved`` (cofactors and a 3 × 3 Cholesky in floats) against ``_moved_np``
    (LAPACK), on random tracks and motions, conditions up to 1e12: the mean to 1e-12 m,
    the covariance and the information's square root to 1e-13 × the condition of
    their scale (cofactors are off by up to about 40 × cond × 2.2e-16 at cond 1e6,
    where the float path still runs; beyond, it hands over to LAPACK)."""
    rng = np.random.default_rng(5)
    tr = ObstacleTracker(None)
    for k in range(500):
        cond = 10.0 ** rng.uniform(0, 12)
        info = _random_info(rng, cond)
        x = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), math.log(rng.uniform(0.05, 1.5))])
        odo = (rng.uniform(-5, 5), rng.uniform(-3, 3))
        l, heading = odo[0] + rng.uniform(-0.3, 0.3), odo[1] + rng.uniform(-0.5, 0.5) * (k % 3 > 0)
        try:
            ref = tr._moved_np(x, info, odo, l, heading)
        except np.linalg.LinAlgError:            # beyond 1e10 LAPACK itself may fail: so must we
            with pytest.raises(np.linalg.LinAlgError):
                tr._moved(x, info, odo, l, heading)
            continue
        new = tr._moved(x, info, odo, l, heading)
        assert np.allclose(new.mean, ref.mean, rtol=0, atol=1e-12)
        for a, b in ((new.P, ref.P), (new.S, ref.S)):
            assert np.abs(a - b).max() <= 1e-13 * cond * np.abs(b).max(), (k, cond, a, b)


def test_moved_falls_back_to_numpy_where_not_positive_definite():
    """An indefinite information matrix: the float path declines (None), and the
    outcome is numpy's, its LinAlgError included."""
    info = np.diag([1e4, -1e2, 1e2])
    assert F._inv3_spd(info.tolist()) is None
    assert F._cholesky3([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) is None
    tr = ObstacleTracker(None)
    args = (np.array([1.0, 0.5, -1.0]), info, (0.0, 0.0), 0.1, 0.05)
    with pytest.raises(np.linalg.LinAlgError):
        tr._moved_np(*args)
    with pytest.raises(np.linalg.LinAlgError):
        tr._moved(*args)


def test_inverse_and_cholesky_are_numpys():
    """Where the cofactor inverse runs (condition below about 1e6), it is numpy's to
    1e-13 × cond of its scale; beyond 1e7 it declines, for LAPACK."""
    rng = np.random.default_rng(6)
    for _ in range(100):
        assert F._inv3_spd(_random_info(rng, 10.0 ** rng.uniform(7, 12)).tolist()) is None
    for _ in range(300):
        cond = 10.0 ** rng.uniform(0, 6)
        M = _random_info(rng, cond)
        inv, L = F._inv3_spd(M.tolist()), F._cholesky3(M.tolist())
        if inv is None:
            continue                   # near 1e6 the float path may already decline
        assert np.abs(np.array(inv) - np.linalg.inv(M)).max() <= 1e-13 * cond * np.abs(np.linalg.inv(M)).max()
        assert np.abs(np.array(L) - np.linalg.cholesky(M)).max() <= 1e-12 * np.abs(M).max() ** 0.5


def svd_line(pts: np.ndarray) -> tuple[float, float, float]:
    """The least-squares line through points by the SVD of the centred points."""
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean)
    nrm = vt[-1]
    if nrm @ mean > 0:
        nrm = -nrm
    return float(nrm[0]), float(nrm[1]), float(-(nrm @ mean))


def test_flat_fit_is_the_svd_line():
    """2–8 echo points along a noisy line (a wall) at any angle and distance: the same
    normal (1e-9 rad) and distance (1e-12 m) as the SVD."""
    rng = np.random.default_rng(7)
    for k in range(1000):
        n, a, d = int(rng.integers(2, 9)), rng.uniform(-math.pi, math.pi), rng.uniform(0.2, 4.0)
        t = rng.uniform(-1.0, 1.0, n)
        nrm = np.array([math.cos(a), math.sin(a)])
        pts = -d * nrm + np.outer(t, [-nrm[1], nrm[0]]) + rng.normal(0, 0.01 * (k % 2), (n, 2))
        nx, ny, dist = SO._flat_fit(pts.tolist())
        rx, ry, rdist = svd_line(pts)
        turn = math.remainder(math.atan2(ny, nx) - math.atan2(ry, rx), 2 * math.pi)
        assert abs(turn) <= 1e-9 and abs(dist - rdist) <= 1e-12, (k, pts)
