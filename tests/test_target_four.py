"""The rendered target as four separately detectable points: one ArUco marker
centred on each target point (``harness.board``), found marker by marker in
PyBullet's rendered image. Evidence: the exact pinhole projection of
``world.target_points`` and its camera-frame depths, computed here from the
simulator's camera pose; cylinders placed on the lines of sight; the texture itself."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from harness import board, world
from harness.perception import Perception, TargetDetector, occluder_from_depth, target_depth_from_image
from harness.scenario import CylinderCfg, StartCfg

PX_TOL = 1.0          # px: sub-pixel corners, so the diagonals' intersection is well within


def _at(sc, pose, obstacles=()):
    return replace(sc, start=StartCfg(*pose), obstacles=list(obstacles))


def _render(sc):
    """The rendered image, the exact pixels and depths of the 4 target points, and
    the driver's ground truth, all at the scenario's start."""
    with drivers.create("pybullet", sc, sensors="rendered") as d:
        obs, gt = d.read(), d.ground_truth()
        _, C, R, _, _ = d._state()
    X, Y, z = world.project(world.target_points(sc.target.position, sc.target.yaw, sc.target.size), C, R)
    u, v = sc.camera.to_pixels(X, Y)
    return obs, np.column_stack([u, v]), z, gt


def _depth_tol(z):
    return 0.02 + 0.006 * z          # m: PnP on a few-pixel-wide board; 5.6 cm at 6 m


# ---- (c) the layout is the texture's --------------------------------------------------------

def test_the_layout_learnt_from_the_texture_puts_marker_i_on_point_i():
    lay = board.layout()
    assert lay.ids == (0, 1, 2, 3)
    # TL, TR, BR, BL at ±size/2 (units of the point spacing), to a hundredth of a texture pixel
    np.testing.assert_allclose(lay.centres, [[-0.5, 0.5], [0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]], atol=1e-4)
    np.testing.assert_allclose(board.diagonal_centres(lay.corners), lay.centres, atol=1e-12)
    assert lay.marker_side == pytest.approx(0.8, abs=2e-3)          # 0.24 m on a 0.30 m target
    # quiet zones: the neighbours' gap and the margin around are at least one bit (a sixth of a marker)
    cell = lay.marker_side / 6
    assert 1.0 - lay.marker_side >= cell
    assert 0.5 * lay.board_side - (0.5 + 0.5 * lay.marker_side) >= cell
    for center, yaw, size in (((6.0, 0.0, 0.70), math.pi, 0.30), ((1.0, -2.0, 0.9), 0.7, 0.25)):
        np.testing.assert_allclose(lay.to_world(lay.centres, center, yaw, size),
                                   world.target_points(center, yaw, size), atol=1e-4 * size)


def test_the_committed_texture_is_the_generators():
    import cv2

    shipped = cv2.imread(str(board.TEXTURE), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(shipped, board.render_texture())


@pytest.mark.pybullet
def test_the_board_body_is_as_large_as_its_texture(paper):
    """The collision box (what the sonar and the ground-truth rays hit) spans the
    visual board: the layout's side × target.size."""
    with drivers.create("pybullet", paper, sensors="rendered") as d:
        lo, hi = d.p.getAABB(d.board, physicsClientId=d.cid)
    side = board.layout().board_side * paper.target.size
    ext = np.subtract(hi, lo)
    assert ext[1] == pytest.approx(side, abs=0.005) and ext[2] == pytest.approx(side, abs=0.005)
    assert side == pytest.approx(0.64, abs=0.001)


# ---- (a) all four found ------------------------------------------------------------------

@pytest.mark.pybullet
@pytest.mark.parametrize("pose", [(0.0, 1.0, 0.0, -0.16), (3.0, 0.4, 0.0, -0.05), (4.5, -0.3, 0.3, -0.25),
                                  (5.0, 0.05, 0.0, 0.0)])
def test_each_point_is_its_markers_centre(paper, pose):
    """6 m to 1 m from the target: the 4 detected points are the exact projection of
    ``target_points`` (marker centres, not corners: a corner is 0.12 m away, 10-60
    px), the depths the exact camera-frame depths."""
    obs, exact, z, gt = _render(_at(paper, pose))
    f = TargetDetector(paper.camera, paper.target.size).detect(obs.image)
    assert f is not None and np.all(np.isfinite(f.points_px)) and np.all(np.isfinite(f.depths))
    assert np.abs(f.points_px - exact).max() < PX_TOL, np.abs(f.points_px - exact).max()
    assert np.abs(f.depths - z).max() < _depth_tol(z.max()), (f.depths, z)
    np.testing.assert_allclose(gt.pixels, exact, atol=1e-6)        # the ground truth is the same projection
    assert gt.occluded == 0 and gt.out_of_view == 0


# ---- (b) partly hidden -----------------------------------------------------------------------

# the camera 3 m before the target, looking at it; cylinders half way, on the lines of
# sight to the left column (points 0 and 3, y = +0.15) or the right one (1 and 2)
AHEAD = (3.0, 0.0, 0.0, 0.0)
LEFT_TALL = CylinderCfg(4.5, 0.075, 0.03, 1.5)
LEFT_SHORT = CylinderCfg(4.5, 0.075, 0.03, 0.6)     # below the top markers' lines of sight
RIGHT_SHORT = CylinderCfg(4.5, -0.075, 0.03, 0.6)


@pytest.mark.pybullet
@pytest.mark.parametrize("pose, obstacles, hidden, why", [
    (AHEAD, [LEFT_TALL], {0, 3}, "occluded"),
    (AHEAD, [LEFT_SHORT], {3}, "occluded"),
    (AHEAD, [LEFT_TALL, RIGHT_SHORT], {0, 2, 3}, "occluded"),      # one marker left: IPPE_SQUARE
    ((4.5, 0.0, 0.0, 0.40), [], {1, 2}, "out_of_view"),            # points 1, 2 in the image, their markers not
    ((4.5, 0.0, 0.0, -0.45), [], {0, 3}, "out_of_view"),
])
def test_hidden_markers_lose_only_their_points(paper, pose, obstacles, hidden, why):
    sc = _at(paper, pose, obstacles)
    obs, exact, z, gt = _render(sc)
    f = TargetDetector(sc.camera, sc.target.size).detect(obs.image)
    assert f is not None
    lost = {i for i in range(4) if not np.isfinite(f.points_px[i]).any()}
    assert lost == hidden
    assert np.all(np.isnan(f.depths[list(hidden)]))
    seen = [i for i in range(4) if i not in hidden]
    assert np.abs(f.points_px[seen] - exact[seen]).max() < PX_TOL
    assert np.abs(f.depths[seen] - z[seen]).max() < _depth_tol(z.max()), (f.depths, z)
    # the ground truth says why, point by point
    assert (gt.occluded, gt.out_of_view) == ((len(hidden), 0) if why == "occluded" else (0, len(hidden)))


@pytest.mark.pybullet
def test_the_pipeline_runs_on_the_points_found(paper):
    """A cylinder hides the left markers: perception gives NaN (X, Y, z) for them, the
    exact values for the others, and the occluder's borders from the depth image
    (about the cylinder's exact silhouette, seen through the points found)."""
    sc = _at(paper, AHEAD, [LEFT_TALL])
    with drivers.create("pybullet", sc, sensors="rendered") as d:
        seen, inp = Perception.for_run(sc, d)(d.read())
        _, C, R, _, _ = d._state()
    X, Y, z = world.project(sc.points, C, R)
    assert np.all(np.isnan(inp.X[[0, 3]])) and np.all(np.isnan(inp.z[[0, 3]]))
    np.testing.assert_allclose(inp.X[[1, 2]], X[[1, 2]], atol=PX_TOL / sc.camera.fy)
    np.testing.assert_allclose(inp.Y[[1, 2]], Y[[1, 2]], atol=PX_TOL / sc.camera.fx)
    occ = seen.occluder
    assert occ is not None
    # the cylinder's exact silhouette: its tangent lines from the camera
    cyl = LEFT_TALL
    to = np.array([cyl.x, cyl.y]) - C[:2]
    dist = float(np.hypot(*to))
    half = math.asin(cyl.radius / dist)
    bearing = math.atan2(to[1], to[0])
    edges = []
    for b in (bearing + half, bearing - half):
        p = C + np.array([math.cos(b), math.sin(b), 0.0])
        Xe, Ye, _ = world.project(p[None], C, R)
        edges.append(sc.camera.to_pixels(Xe, Ye)[0][0])
    assert occ.u_left == pytest.approx(min(edges), abs=1.5) and occ.u_right == pytest.approx(max(edges), abs=1.5)
    assert occ.z_left == pytest.approx(dist * math.cos(half) * math.cos(bearing - math.atan2(R[2, 1], R[2, 0])),
                                       rel=0.05)


@pytest.mark.pybullet
def test_a_marker_that_reappears_is_found_again(paper):
    """One detector over frames: all four, the left column hidden, all four again
    (the window holds only the markers last seen; the whole image finds the rest)."""
    sc = _at(paper, AHEAD, [])
    with drivers.create("pybullet", _at(paper, AHEAD, [LEFT_TALL]), sensors="rendered") as d:
        hidden_img = d.read().image.copy()
    obs, exact, _, _ = _render(sc)
    det = TargetDetector(sc.camera, sc.target.size)
    for img, lost in ((obs.image, set()), (hidden_img, {0, 3}), (obs.image, set()), (obs.image, set())):
        f = det.detect(img)
        assert {i for i in range(4) if np.isnan(f.points_px[i, 0])} == lost
        keep = [i for i in range(4) if i not in lost]
        assert np.abs(f.points_px[keep] - exact[keep]).max() < PX_TOL


def test_depth_helpers_use_the_points_found(paper):
    """NaN rows are skipped: the same answers as on the found rows alone; nothing
    found, nothing measured."""
    intr = paper.camera
    depth = np.full((intr.height, intr.width), 6.0, np.float32)
    depth[:, 300:320] = 2.0                        # a pole before the board
    depth[:, 340:360] = 5.0                        # the board's middle, a step nearer
    px = np.array([[280.0, 200.0], [380.0, 200.0], [380.0, 300.0], [280.0, 300.0]])
    part = px.copy()
    part[[0, 3]] = np.nan
    assert target_depth_from_image(depth, part) == target_depth_from_image(depth, px[[1, 2]]) == 6.0
    assert math.isnan(target_depth_from_image(depth, np.full((4, 2), np.nan)))
    h = paper.robot.camera_height
    assert occluder_from_depth(depth, intr, part, 6.0, h) == occluder_from_depth(depth, intr, px[[1, 2]], 6.0, h)
    assert occluder_from_depth(depth, intr, part, 6.0, h) is not None
    assert occluder_from_depth(depth, intr, np.full((4, 2), np.nan), 6.0, h) is None


# ---- the search on synthetic frames (exact centres known) --------------------------------------

def _board_scene(rng, side_px, u, v):
    """An RGBA frame (as the renderer returns it) holding the board texture, side_px
    wide, centred at (u, v) and turned a little, and the exact marker centres (pixel
    centres at integers), mapped from the layout through the same affine map."""
    import cv2

    lay = board.layout()
    # shrunk by area first (as a camera's pixels integrate it), then turned
    tex = board.render_texture()
    W = int(round(side_px))
    tex = cv2.resize(tex, (W, W), interpolation=cv2.INTER_AREA)
    img = np.full((480, 640, 4), 255, np.uint8)
    img[:, :, :3] = rng.integers(60, 200, 3, dtype=np.uint8)
    s, a = 1.0, rng.uniform(-0.2, 0.2)
    # texture pixel (x, y) centres at integers; the texture's centre at (W/2 − 0.5) goes to (u, v)
    A = np.array([[s * math.cos(a), -s * math.sin(a)], [s * math.sin(a), s * math.cos(a)]])
    t = np.array([u, v]) - A @ np.array([W / 2 - 0.5, W / 2 - 0.5])
    H = np.column_stack([A, t])
    warped = cv2.warpAffine(tex, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=0)
    mask = cv2.warpAffine(np.full_like(tex, 255), H, (640, 480), flags=cv2.INTER_NEAREST, borderValue=0) > 0
    for ch in range(3):
        img[:, :, ch][mask] = warped[mask]
    unit = W / lay.board_side                      # px per point spacing
    tex_xy = np.column_stack([W / 2 - 0.5 + unit * lay.centres[:, 0], W / 2 - 0.5 - unit * lay.centres[:, 1]])
    return img, tex_xy @ A.T + t


def _moving_board(rng):
    """The board moving and growing across the image (markers 22-110 px), jumping
    once out of the detector's window."""
    for k in range(60):
        side = 60 + 240 * (k % 30) / 30
        u, v = 320 + 120 * math.sin(0.2 * k), 240 + 60 * math.cos(0.13 * k)
        if k == 40:
            u = 150.0
        yield k, *_board_scene(rng, side, u, v)


@pytest.mark.parametrize("blind_first", [False, True])
def test_every_marker_is_found_at_its_exact_centre_in_synthetic_frames(paper, blind_first):
    """One detector over a sequence (the window, its half-resolution path, the whole
    image after the jump, a sudden shrink): every marker of every frame, at its exact
    centre. With the one-window pass blinded, the three-window fallback does the
    same. Measured (seeds 6, 7): mean 0.12-0.13 px, the worst frame (markers of
    ~25 px) 0.6-1.05 px, the bound of the single marker's corners before."""
    class Blind:
        def detectMarkers(self, image):
            return (), None, ()

    for seed in (6, 7):
        det = TargetDetector(paper.camera, paper.target.size)
        if blind_first:
            det.detectors = (Blind(), det.detectors[1])
        errs = []
        for k, rgba, exact in _moving_board(np.random.default_rng(seed)):
            f = det.detect(rgba[:, :, :3])
            assert f is not None and np.all(np.isfinite(f.points_px)), (seed, k)
            errs.append(np.abs(f.points_px - exact).max())
        assert max(errs) < 1.2 and np.mean(errs) < 0.2, (seed, max(errs), np.mean(errs))
