"""drivers.impaired_camera against independent evidence: eq. 3-4's interaction
matrix for the image motion, the exact pinhole projection for the lens, a pose
solved where the believed features equal s* for the calibration error, the noise
model's own moments, and the detector itself on synthetic boards."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers import Command
from drivers.impaired import ImpairedDriver
from drivers.impaired_camera import CameraModel, blur_kernel, corner_sigma_px
from harness import board, world
from harness.control.geometry import J_red, L_red
from harness.control.laws import wrap
from harness.impairments import CalibrationErrorImp, CameraImp, Impairments
from harness.perception import TargetDetector
from harness.run import make_controller, run_scenario, simulate
from harness.scenario import SCENARIO_DIR, StartCfg, load_scenario

cv2 = pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def nominal():
    return load_scenario(SCENARIO_DIR / "nominal.yaml")


def _with(sc, **camera):
    return replace(sc, impairments=Impairments(camera=CameraImp(**camera)))


# -- motion blur ------------------------------------------------------------------------

def test_blur_kernel_extent_is_the_image_motion_eq4_predicts(nominal):
    """The model's image motion over the exposure (two exact projections) against
    eq. 3-4: ṡ = L_red(X, Y, z) J_red(φ) q̇ with the true depths, times the exposure
    (to first order: 10 ms of a 2.5 rad/s turn); the kernel spans it and centres on half of it."""
    exposure = 0.01
    sc = replace(_with(nominal, exposure_s=exposure), start=StartCfg(3.0, 0.5, 0.1, -0.2))
    q = (0.4, 0.8, 1.7)
    with ImpairedDriver(drivers.get_driver_class("kinematic"), sc) as d:
        d.write(Command(*q))
        d.advance(sc.Ts)
        d.read()
        m = d.camera_model.image_motion(d)
        gt = d.ground_truth()
    st = world.RobotState(gt.x, gt.y, gt.theta, gt.theta_pl - gt.theta)
    r = sc.robot
    C, R = world.camera_pose(st, r.Dx, r.a, r.b, r.camera_height)
    X, Y, z = world.project(sc.points, C, R)
    sdot = (L_red(X, Y, z) @ J_red(st.phi, sc.geometry) @ np.array(q)).reshape(4, 2)       # (Ẋ, Ẏ)
    predicted = exposure * np.column_stack([-sc.camera.fx * sdot[:, 1], sc.camera.fy * sdot[:, 0]])  # (u̇, v̇)
    assert np.linalg.norm(predicted, axis=1).min() > 15.0        # a streak worth measuring
    np.testing.assert_allclose(m, predicted, atol=0.02 * np.abs(predicted).max())

    mean = m.mean(axis=0)
    k, (au, av) = blur_kernel(mean)
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    vv, uu = np.mgrid[:k.shape[0], :k.shape[1]]
    centroid = np.array([(k * (uu - au)).sum(), (k * (vv - av)).sum()])
    np.testing.assert_allclose(centroid, mean / 2, atol=1e-5)
    # its extent along the motion: a uniform segment's variance L²/12 (plus at most
    # 1/4 px² of bilinear splatting), none across it beyond the splat
    e = mean / np.linalg.norm(mean)
    along = (uu - au - centroid[0]) * e[0] + (vv - av - centroid[1]) * e[1]
    across = -(uu - au - centroid[0]) * e[1] + (vv - av - centroid[1]) * e[0]
    assert (k * along ** 2).sum() == pytest.approx(np.linalg.norm(mean) ** 2 / 12, abs=0.25)
    assert (k * across ** 2).sum() < 0.25


def test_blurred_dot_streaks_back_to_where_it_was(nominal):
    """filter2D with the kernel: a dot seen at p at the end of the exposure smears
    from p back to p − m (where it was at its start), its centroid at p − m/2."""
    m = np.array([9.3, -2.6])
    img = np.zeros((60, 60), np.float32)
    img[30, 40] = 1000.0
    k, anchor = blur_kernel(m)
    out = cv2.filter2D(img, -1, k, anchor=anchor, borderType=cv2.BORDER_CONSTANT)
    vv, uu = np.mgrid[:60, :60]
    w = out / out.sum()
    np.testing.assert_allclose([(w * uu).sum(), (w * vv).sum()], [40 - m[0] / 2, 30 - m[1] / 2], atol=1e-4)
    cols = np.flatnonzero(out.max(axis=0) > 1e-3)
    assert 40 - m[0] - 1.0 <= cols.min() and cols.max() <= 40 + 1.0


# -- the detector on synthetic boards ------------------------------------------------------

LIGHT, DARK = 132.0, 0.0          # the renderer's lit board grey and marker black (drivers.impaired_camera)


def synthetic_board(marker_px: float, centre=(320.3, 240.7)) -> np.ndarray:
    """harness.board's texture as a fronto-parallel board of markers ``marker_px`` wide,
    on the board's grey, 640×480 8-bit gray."""
    tex = board.render_texture().astype(np.float32) * ((LIGHT - DARK) / 255.0) + DARK
    side = marker_px * 512 / 192
    small = cv2.resize(tex, (int(round(side)), int(round(side))), interpolation=cv2.INTER_AREA)
    img = np.full((480, 640), LIGHT, np.float32)
    M = np.float32([[1, 0, centre[0] - small.shape[1] / 2], [0, 1, centre[1] - small.shape[0] / 2]])
    cv2.warpAffine(small, M, (640, 480), dst=img, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _detect(sc, gray):
    f = TargetDetector(sc.camera, sc.target.size).detect(cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB))
    return np.full((4, 2), np.nan) if f is None else f.points_px


@pytest.mark.parametrize("marker_px,read_dn", [(48, 4.0), (48, 8.0), (100, 8.0)])
def test_pixel_noise_matches_the_detector(paper, marker_px, read_dn):
    """The geometric sensors' pixel noise against the detector's own spread on the same
    image noise: 60 noisy copies of one synthetic board (robust std, 1.4826 × MAD)."""
    model = CameraModel(CameraImp(read_noise_dn=read_dn, shot_noise_gain=0.3), paper)
    rng = np.random.default_rng(7)
    clean = synthetic_board(marker_px)
    pts = []
    for _ in range(60):
        model.bank = None                       # a fresh field each copy
        pts.append(_detect(paper, model._expose(clean, rng)))
    pts = np.array(pts)
    assert np.isfinite(pts).all()
    measured = 1.4826 * np.median(np.abs(pts - np.median(pts, axis=0)))
    predicted = float(corner_sigma_px(read_dn, 0.3, 1.0, marker_px, 1.0))
    assert measured == pytest.approx(predicted, rel=0.3)


def test_blurred_marker_centres_sit_at_mid_exposure(paper):
    """The geometric sensors put a blurred marker's centre at its mid-exposure position
    (half the motion back); the detector on the blurred synthetic board agrees."""
    clean = synthetic_board(60)
    m = np.array([7.0, 1.5])
    k, anchor = blur_kernel(m)
    blurred = cv2.filter2D(clean, -1, k, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
    shift = _detect(paper, blurred) - _detect(paper, clean)
    np.testing.assert_allclose(shift, np.tile(-m / 2, (4, 1)), atol=0.25)


# -- the lens ---------------------------------------------------------------------------------

LENS = (-0.35, 0.15, 0.001, -0.001, -0.03)     # a strong webcam barrel (the robot_like families' range)


def test_distorted_render_undistorted_by_the_detector_gives_the_pinhole_points(paper):
    """A real rendered frame through the lens: the detector, undistorting with the
    lens's coefficients, finds the exact pinhole projection of the points to 0.35 px
    (test_pybullet's tolerance for the undistorted render); without undistorting, the
    lens moves them by pixels."""
    pytest.importorskip("pybullet")
    sc = replace(_with(paper, distortion=LENS), start=StartCfg(4.5, -0.3, 0.3, -0.25), obstacles=[])
    with ImpairedDriver(drivers.get_driver_class("pybullet"), sc, sensors="rendered") as d:
        obs, gt = d.read(), d.ground_truth()
        believed = d.distortion
    np.testing.assert_array_equal(believed, LENS)
    found = TargetDetector(sc.camera, sc.target.size, distortion=believed).detect(obs.image)
    raw = TargetDetector(sc.camera, sc.target.size).detect(obs.image)
    np.testing.assert_allclose(found.points_px, gt.pixels, atol=0.35)
    assert np.abs(raw.points_px - gt.pixels).max() > 3.0


def _projected(sc, gt, lens, err=CalibrationErrorImp()) -> np.ndarray:
    """cv2.projectPoints of the target through the true camera and ``lens``, then
    undistorted as the detector does with the belief: OpenCV's own lens, not the model's."""
    st = world.RobotState(gt.x, gt.y, gt.theta, gt.theta_pl - gt.theta)
    r = sc.robot
    C, R = world.camera_pose(st, r.Dx, r.a, r.b, r.camera_height)
    c = sc.camera
    K_true = np.array([[c.fx / (1 + err.fx), 0, c.cx - err.cx_px], [0, c.fy / (1 + err.fy), c.cy - err.cy_px],
                       [0, 0, 1.0]])
    to_cv = np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])      # x right, y down, z ahead
    Rcv = to_cv @ R
    rvec, _ = cv2.Rodrigues(Rcv)
    px, _ = cv2.projectPoints(sc.points, rvec, -Rcv @ C, K_true, np.array(lens))
    K = np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1.0]])
    believed = np.array(lens) + [err.k1, 0, 0, 0, 0]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    return cv2.undistortImagePoints(px, K, believed, criteria=crit).reshape(-1, 2)


@pytest.mark.parametrize("err", [CalibrationErrorImp(), CalibrationErrorImp(k1=0.05),
                                 CalibrationErrorImp(fx=0.02, fy=-0.01, cx_px=4.0, cy_px=-3.0, k1=-0.03)])
def test_geometric_lens_and_belief_match_opencv(nominal, err):
    """Geometric sensors through the lens and the calibration's belief, against OpenCV's
    projectPoints and undistortion: the pinhole points back where the belief is right,
    the k1 error's offset (pixels, off centre) where it is not."""
    sc = replace(nominal, start=StartCfg(3.0, 0.6, -0.1, 0.2),
                 impairments=Impairments(camera=CameraImp(distortion=LENS, calibration_error=err)))
    with ImpairedDriver(drivers.get_driver_class("kinematic"), sc) as d:
        obs, gt = d.read(), d.ground_truth()
    np.testing.assert_allclose(obs.features.points_px, _projected(sc, gt, LENS, err), atol=1e-6)
    if err.k1:
        assert np.abs(obs.features.points_px - gt.pixels).max() > 0.1
    elif err.zero:
        np.testing.assert_allclose(obs.features.points_px, gt.pixels, atol=1e-6)


# -- the calibration error ---------------------------------------------------------------------

def _camera(sc, row) -> np.ndarray:
    st = world.RobotState(row[0], row[1], row[2], row[3] - row[2])
    r = sc.robot
    C, _ = world.camera_pose(st, r.Dx, r.a, r.b, r.camera_height)
    return np.array([C[0], C[1], row[3]])


def _believed(sc, cam, err) -> np.ndarray:
    """The features the controller computes at camera pose ``cam`` = (x, y, θ_pl) when
    the lens has the true intrinsics (error = belief − truth)."""
    C = np.array([cam[0], cam[1], sc.robot.camera_height])
    X, Y, _ = world.project(sc.points, C, world.camera_rotation(cam[2]))
    c = sc.camera
    u = (c.cx - err.cx_px) - c.fx / (1 + err.fx) * Y
    v = (c.cy - err.cy_px) + c.fy / (1 + err.fy) * X
    return np.column_stack([(v - c.cy) / c.fy, (c.cx - u) / c.fx]).ravel()


def _pose_at_s_star(sc, cam0, err) -> np.ndarray:
    """Gauss-Newton on the camera pose until the believed features equal s*: the fixed
    point of eq. 5 (q̇ = 0 where s = s*)."""
    ctl = make_controller(sc)
    s_star = np.column_stack([ctl.X_star, ctl.Y_star]).ravel()
    cam = np.array(cam0, float)
    for _ in range(20):
        J = np.column_stack([(_believed(sc, cam + h, err) - _believed(sc, cam - h, err)) / 2e-6
                             for h in np.eye(3) * 1e-6])
        cam = cam - np.linalg.lstsq(J, _believed(sc, cam, err) - s_star, rcond=None)[0]
    assert np.abs(_believed(sc, cam, err) - s_star).max() * sc.camera.fx < 1e-6
    return cam


@pytest.mark.parametrize("err,closed_form", [
    # Δcx px: the target's bearing turns by atan(Δcx/fx); with the board square on to
    # the camera a sideways step gives that shift exactly: z·Δcx/fx = 2 cm at 1 m
    (CalibrationErrorImp(cx_px=10.0), (0.0, 1.0 * 10.0 / 500.0, 0.0)),
    # a 5 % focal-length error scales every believed feature by 1/1.05: the servo
    # stops at z*/1.05
    (CalibrationErrorImp(fx=0.05, fy=0.05), (1.0 - 1.0 / 1.05, 0.0, 0.0)),
])
def test_calibration_error_moves_the_final_pose_as_eq5_predicts(nominal, err, closed_form):
    sc = replace(nominal, converged_px=0.02, duration=200.0)
    ideal = simulate(sc)
    run = simulate(replace(sc, impairments=Impairments(camera=CameraImp(calibration_error=err))))
    assert ideal.stopped_by == run.stopped_by == "converged"
    c0, c1 = _camera(sc, ideal.trajectory[-1]), _camera(sc, run.trajectory[-1])
    predicted = _pose_at_s_star(sc, c0, err)
    moved = np.linalg.norm(predicted[:2] - c0[:2])
    assert moved > 0.015
    np.testing.assert_allclose(c1[:2], predicted[:2], atol=0.05 * moved)
    assert abs(c1[2] - predicted[2]) < 1e-3
    np.testing.assert_allclose(c1 - c0, closed_form, atol=0.1 * moved)       # the target is at x = 6, ahead



@pytest.mark.parametrize("err", [CalibrationErrorImp(cx_px=10.0, cy_px=-2.0),
                                 CalibrationErrorImp(fx=0.05, fy=0.03, k1=0.05)])
def test_taught_features_bring_the_camera_to_the_desired_pose_whatever_the_calibration(nominal, err):
    """``desired_features: taught``: s* as the impaired camera measures it at the desired
    pose; the servo's fixed point is then the desired camera pose itself (exact
    geometry: Scenario.desired_camera), where the model's s* stops it eq. 5's shift away."""
    sc = replace(nominal, converged_px=0.02, duration=200.0,
                 impairments=Impairments(camera=CameraImp(calibration_error=err, distortion=(-0.1, 0, 0, 0, 0))))
    taught = simulate(replace(sc, control=replace(sc.control, desired_features="taught")))
    model = simulate(sc)
    # the model's s* is out of reach (a vertical shift, an aspect ratio: the camera moves in a
    # plane); the taught one is reached to 0.02 px
    assert taught.stopped_by == "converged" and model.stopped_by == "duration"
    C_star, _ = sc.desired_camera()
    yaw_star = sc.target.yaw + math.pi
    cam_t, cam_m = _camera(sc, taught.trajectory[-1]), _camera(sc, model.trajectory[-1])
    assert np.linalg.norm(cam_m[:2] - C_star[:2]) > 0.01           # the model's s* is off the pose
    assert np.linalg.norm(cam_t[:2] - C_star[:2]) < 1e-3           # the taught one is on it, to 1 mm
    assert abs(wrap(cam_t[2] - yaw_star)) < 1e-3                  # and faces the board as s* says


# -- the noise and the drift -------------------------------------------------------------------

@pytest.mark.parametrize("level", [0, 20, 100, 200])
def test_noise_moments_are_read_plus_shot(nominal, level):
    """On a flat image the added noise has mean 0 and variance read² + gain × signal
    (+ 1/12 of the 8-bit rounding), over 20 frames; fresh frames differ; black clips."""
    read, gain = 3.0, 0.6
    model = CameraModel(CameraImp(read_noise_dn=read, shot_noise_gain=gain), nominal)
    rng = np.random.default_rng(3)
    flat = np.full((480, 640), level, np.uint8)
    frames = np.array([model._expose(flat, rng) for _ in range(20)], float) - level
    assert not np.array_equal(frames[0], frames[1])
    if level == 0:       # the 8-bit floor clips the negative half: the mean is σ/√(2π)
        assert frames.min() == 0.0
        assert frames.mean() == pytest.approx(read / math.sqrt(2 * math.pi), rel=0.05)
        return
    var = read ** 2 + gain * level + 1.0 / 12
    se = math.sqrt(var / frames.size)
    assert abs(frames.mean()) < 5 * se + 0.01
    assert frames.var() == pytest.approx(var, rel=0.03)


def test_gain_drift_is_a_random_walk_of_the_stated_rate(nominal):
    model = CameraModel(CameraImp(gain_drift=0.02), nominal)
    rng = np.random.default_rng(5)
    logs = []
    for k in range(4001):
        model._drift(k * 0.15, rng)
        logs.append(math.log(model.brightness))
    steps = np.diff(logs)
    assert steps.std() == pytest.approx(0.02 * math.sqrt(0.15), rel=0.05)
    assert abs(steps.mean()) < 4 * steps.std() / math.sqrt(steps.size)


def test_same_seed_same_image(paper):
    """Deterministic from the wrapper's generator: two runs of a frame are equal bytes."""
    sc = _with(paper, read_noise_dn=2.0, shot_noise_gain=0.4, exposure_s=0.01, gain_drift=0.05, distortion=LENS)
    img = synthetic_board(40)
    outs = []
    for _ in range(2):
        m = CameraModel(sc.impairments.camera, sc)
        rng = np.random.default_rng(11)
        outs.append([m._expose(img, rng).tobytes() for _ in range(3)])
    assert outs[0] == outs[1]


# -- defaults ---------------------------------------------------------------------------------

def test_camera_block_at_its_defaults_leaves_the_trace_byte_identical(paper, tmp_path):
    """The paper mission on the kinematic backend: trace.csv without the block and with
    an impairments block whose camera is written out at every default."""
    plain = run_scenario(paper, "kinematic", tmp_path / "plain", plots=False, video=False)
    cam = CameraImp(read_noise_dn=0.0, shot_noise_gain=0.0, exposure_s=0.0, gain_drift=0.0,
                    distortion=(0.0, 0.0, 0.0, 0.0, 0.0), calibration_error=CalibrationErrorImp())
    block = run_scenario(replace(paper, impairments=Impairments(camera=cam)), "kinematic", tmp_path / "block",
                         plots=False, video=False)
    assert plain["steps"] == block["steps"]
    assert (tmp_path / "plain" / "trace.csv").read_bytes() == (tmp_path / "block" / "trace.csv").read_bytes()


# -- the frame pipeline's buffers and fixed-point lens -------------------------------------------

def _reference_image(model, image, driver, rng):
    """The camera model's frame written plainly, one new array per step: the lens by
    remap of distortion_maps with BORDER_REPLICATE on the unpadded image."""
    from drivers.impaired_camera import MIN_BLUR_PX, NOISE_PAD, distortion_maps
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if model.cfg.exposure_s > 0 and np.any(driver.applied != 0):
        m = model.image_motion(driver)
        if np.isfinite(m).all(axis=1).any():
            mean = np.nanmean(m, axis=0)
            if math.hypot(*mean) > MIN_BLUR_PX:
                k, anchor = blur_kernel(mean)
                g = cv2.filter2D(g, -1, k, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
    if model.lensed:
        c = model.true_camera
        maps = distortion_maps(cv2, model.K_true, model.lens, c.width, c.height)
        g = cv2.remap(g, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if model.brightness != 1.0:
        g = cv2.LUT(g, np.clip(np.rint(model.brightness * np.arange(256.0)), 0, 255).astype(np.uint8))
    H, W = g.shape
    if model.bank is None:
        model.bank = rng.standard_normal((H + NOISE_PAD, W + NOISE_PAD), dtype=np.float32)
    oy, ox, sign = (int(x) for x in rng.integers(0, (NOISE_PAD + 1, NOISE_PAD + 1, 2)))
    noise = model.std_lut[g] * model.bank[oy:oy + H, ox:ox + W] * (1.0 if sign else -1.0)
    return cv2.cvtColor(cv2.add(g, noise.astype(np.float32), dtype=cv2.CV_8U), cv2.COLOR_GRAY2RGB)


@pytest.mark.parametrize("lens", [LENS, (0.2, 0.05, 0.0, 0.002, 0.0), (0.0,) * 5])
def test_image_pipeline_equals_the_plain_steps_to_the_byte(nominal, lens):
    """_image (work buffers, the lens's padded fixed-point maps, an RGBA frame) against
    the same steps written plainly, over moving and still periods with drift: equal
    bytes, and every frame returned is its own (a later one does not overwrite it)."""
    cam = CameraImp(read_noise_dn=2.0, shot_noise_gain=0.4, exposure_s=0.01, gain_drift=0.05, distortion=lens)
    sc = replace(nominal, impairments=Impairments(camera=cam), start=StartCfg(3.0, 0.5, 0.1, -0.2))
    rgb = cv2.cvtColor(synthetic_board(70, centre=(300.2, 250.9)), cv2.COLOR_GRAY2RGB)
    rgb[:, :, 0] = np.roll(rgb[:, :, 0], 5, axis=1)          # colour, so the luminance weights matter
    with ImpairedDriver(drivers.get_driver_class("kinematic"), sc) as d:
        model, ref = CameraModel(cam, sc), CameraModel(cam, sc)
        r1, r2 = np.random.default_rng(4), np.random.default_rng(4)
        frames = []
        for k, q in enumerate([(0.0, 0.0, 0.0), (0.4, 0.8, 1.7), (0.2, -0.5, -2.0), (0.0, 0.0, 0.0)]):
            d.write(Command(*q))
            d.advance(sc.Ts)
            d.read()
            model._drift(k * 0.1, r1)
            ref._drift(k * 0.1, r2)
            out, want = model._image(rgb, d, r1), _reference_image(ref, rgb, d, r2)
            assert out.shape == want.shape and out.dtype == want.dtype
            np.testing.assert_array_equal(out, want)
            frames.append((out, want.copy()))
    for out, want in frames:
        np.testing.assert_array_equal(out, want)
    assert not np.array_equal(frames[0][0], frames[1][0])


def test_padded_maps_equal_border_replicate(paper):
    """The clamped maps on a source padded by a column and a row give remap's
    BORDER_REPLICATE bytes on the unpadded image, for a barrel and a pincushion lens."""
    from drivers.impaired_camera import distortion_maps, padded_maps
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (480, 640), dtype=np.uint8)
    pad = np.zeros((481, 641), np.uint8)
    pad[:480, :640] = img
    pad[480, :] = rng.integers(0, 256, 641)       # whatever the pad holds: its weight is 0
    pad[:, 640] = rng.integers(0, 256, 481)
    K = np.array([[495.0, 0, 318.0], [0, 495.0, 242.0], [0, 0, 1.0]])
    for lens in (LENS, (0.25, 0.05, 0.0, 0.0, 0.0)):
        maps = distortion_maps(cv2, K, np.array(lens), 640, 480)
        want = cv2.remap(img, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        got = cv2.remap(pad, *padded_maps(cv2, *maps, 640, 480), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        np.testing.assert_array_equal(got, want)


def test_taught_features_on_a_wall_clock_backend_are_refused_before_anything_runs(nominal):
    from harness.config import ConfigError
    from harness.run import build
    sc = replace(nominal, control=replace(nominal.control, desired_features="taught"))
    with pytest.raises(ConfigError, match="control.desired_features.*taught"):
        build(sc, "hil")
