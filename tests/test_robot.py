"""The robot backend against its fakes: a recorded video as the camera, the motor node
and a sonar node on the in-process bus (tests/test_socketcan.py repeats the run on
vcan0). Calibration files, lens distortion, the sonar frames, the target lost."""

from __future__ import annotations

import csv
import math
import uuid
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers.robot.camera import load_calibration, write_calibration
from drivers.robot.fakes import FakeNodes, calibration_path, record_camera_video
from harness.perception import TargetDetector
from harness.sensors import camera_matrix

K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])


@pytest.fixture(scope="module")
def video(nominal, tmp_path_factory):
    return record_camera_video(nominal, tmp_path_factory.mktemp("cam") / "camera.avi", frames=150)


# -- calibration files ------------------------------------------------------------------

def test_calibration_round_trip(tmp_path):
    p = tmp_path / "cal.yaml"
    dist = [-0.2, 0.05, 0.001, -0.002, 0.0]
    write_calibration(p, K, dist, 640, 480)
    cal = load_calibration(p)
    assert (cal.fx, cal.fy, cal.cx, cal.cy, cal.width, cal.height) == (500, 500, 320, 240, 640, 480)
    np.testing.assert_allclose(cal.dist, dist)
    assert load_calibration("configs/camera.yaml").width == 640     # the shipped file


@pytest.mark.parametrize("text, key, reason", [
    (None, "", "not found"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n", "camera_matrix", "missing"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n  rows: 2\n"
     "  cols: 2\n  dt: d\n  data: [1, 0, 0, 1]\n", "camera_matrix", "3x3"),
    ("%YAML:1.0\n---\nimage_width: 640.5\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n  rows: 3\n"
     "  cols: 3\n  dt: d\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n", "image_width", "whole number"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n  rows: 3\n"
     "  cols: 3\n  dt: d\n  data: [500, 0, 900, 0, 500, 240, 0, 0, 1]\n", "camera_matrix", "outside"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n  rows: 3\n"
     "  cols: 3\n  dt: d\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_coefficients: !!opencv-matrix\n"
     "  rows: 1\n  cols: 3\n  dt: d\n  data: [0.1, 0, 0]\n", "distortion_coefficients", "4, 5, 8"),
    ("camera_matrix: [1, 2\n", "", "not a readable"),
])
def test_bad_calibration_names_file_key_and_reason(tmp_path, text, key, reason):
    p = tmp_path / "cal.yaml"
    if text is not None:
        p.write_text(text)
    with pytest.raises(drivers.DriverConfigurationError) as e:
        load_calibration(p)
    msg = str(e.value)
    assert str(p) in msg and key in msg and reason in msg


# -- lens distortion -----------------------------------------------------------------------

@pytest.mark.pybullet
def test_distorted_image_gives_the_pinhole_points(nominal):
    """A rendered image warped through a real lens model (k1 = −0.25): with the
    calibration's coefficients the detector returns the exact (pinhole) projection;
    without them it is 17 px off."""
    import cv2

    dist = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    off_centre = replace(nominal, start=replace(nominal.start, pan=nominal.start.pan + 0.45))
    with drivers.create("pybullet", off_centre, sensors="rendered") as d:
        img = d.read().image
        truth = d.ground_truth().pixels
    H, W = img.shape[:2]
    # for each pixel of the distorted image, where it comes from in the pinhole image
    grid = np.stack(np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32)), -1).reshape(-1, 1, 2)
    src = cv2.undistortPoints(grid, K, dist, P=K).reshape(H, W, 2)
    warped = cv2.remap(img, src[..., 0], src[..., 1], cv2.INTER_CUBIC)
    intr = nominal.camera
    with_model = TargetDetector(intr, nominal.target.size, distortion=dist).detect(warped)
    without = TargetDetector(intr, nominal.target.size).detect(warped)
    assert with_model is not None and without is not None
    # a 30 px marker at 6 m: each corner is found to about 0.5 px even without a lens
    assert np.max(np.abs(with_model.points_px - truth)) < 1.2
    assert np.max(np.abs(without.points_px - truth)) > 10.0
    assert np.min(truth[:, 0]) > 480                 # far from the centre, where the lens bends most
    np.testing.assert_allclose(camera_matrix(intr), K)


# -- runs on the fakes ----------------------------------------------------------------------

def _short(sc, seconds=3.0):
    return replace(sc, duration=seconds)


def _options(channel, video):
    return {"interface": "virtual", "channel": channel, "camera": str(video),
            "calibration": str(calibration_path(video))}


@pytest.mark.pybullet
@pytest.mark.slow
def test_robot_run_over_the_bus_with_its_fakes(nominal, video, tmp_path):
    """The loop on the robot backend: commands leave as frames that check-frames finds
    valid and equal to the trace; the sonar frames give the fake obstacle's d_av."""
    from harness.canlog import check_frames
    from harness.run import run_scenario

    ch = f"rob-{uuid.uuid4().hex[:6]}"
    circle = (0.8, 0.45, 0.3)           # d_av 0.62 m: inside d+ (0.70), so the trace reports it
    with FakeNodes(ch, "virtual", nominal.robot.urdf, [circle]) as fakes:
        s = run_scenario(_short(nominal), "robot", tmp_path, plots=False, driver_options=_options(ch, video))
    assert s["driver"] == "robot" and s["driver_info"]["calibration"].endswith(".calib.yaml")
    assert s["steps"] >= 15 and s["lost_steps"] == 0 and s["numerical_faults"] == 0
    assert s["can"]["sonar_frames"] > 50 and s["can"]["feedback_bad"] == 0 and s["can"]["camera_frames"] > 30
    assert s["can"]["log_complete"] is True
    # no ground truth on the robot: what was not measured is null, not a reassuring 0/false
    assert s["ground_truth"] is False
    assert s["collision"] is None and s["occluded_steps"] is None and s["out_of_view_steps"] is None
    assert s["min_clearance_m"] is None and s["final_feature_error_true_px"] is None
    rows = list(csv.DictReader(open(tmp_path / "trace.csv")))
    # the fake's obstacle stays fixed in the world as the robot drives (wheel odometry
    # from the motor node's frames): each period's d_av matches the exact one of a sonar
    # frame sent in the 250 ms before it was read (frames every 100 ms, then the bus)
    truth = np.array(fakes.sonar_node.truth)
    assert truth[:, 1].max() - truth[:, 1].min() > 0.03          # the robot moved relative to it
    t0 = s["driver_info"]["t0_monotonic"]
    for r in rows:
        t = t0 + float(r["t"])
        near = truth[(truth[:, 0] <= t + 0.005) & (truth[:, 0] >= t - 0.25), 1]
        assert near.size and np.min(np.abs(near - float(r["d_av_m"]))) < 0.01, (r["t"], r["d_av_m"], near)
    assert max(abs(float(r["v"])) for r in rows) > 0.05          # the controller drove
    rep = check_frames(tmp_path / "can.log", tmp_path / "trace.csv")
    assert rep["ok"], rep["violations"]
    assert rep["trace"]["compared"] >= 10 and rep["trace"]["max_abs_diff_rad_s"] <= 0.0005 + 1e-7


@pytest.mark.pybullet
@pytest.mark.slow
def test_target_lost_commands_zero_and_is_counted(nominal, tmp_path):
    """A video where the marker disappears for a second: those periods command zero,
    the summary counts them, and the frames on the bus carry the zeros."""
    import cv2

    from harness.canlog import check_frames
    from harness.run import run_scenario

    src = record_camera_video(nominal, tmp_path / "full.avi", frames=1)
    frame = cv2.VideoCapture(str(src)).read()[1]
    blank = np.full_like(frame, 128)
    path = tmp_path / "lost.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (frame.shape[1], frame.shape[0]))
    for k in range(120):                      # 1 s target, 1 s nothing, 2 s target
        vw.write(blank if 30 <= k < 60 else frame)
    vw.release()
    calibration_path(src).rename(calibration_path(path))
    ch = f"rob-{uuid.uuid4().hex[:6]}"
    with FakeNodes(ch, "virtual", nominal.robot.urdf, []):
        # the paper's stop on a lost target (`occlusion: avoid`); the shipped `both`
        # drives on the estimates instead (tests/test_occlusion_modes.py)
        sc = _short(nominal, 3.6)
        sc = replace(sc, control=replace(sc.control, occlusion="avoid"))
        s = run_scenario(sc, "robot", tmp_path / "run", plots=False, driver_options=_options(ch, path))
    rows = list(csv.DictReader(open(tmp_path / "run" / "trace.csv")))
    lost = [r for r in rows if int(r["visible"]) < 4]
    assert 4 <= len(lost) <= 9 and s["lost_steps"] == len(lost)
    assert all(float(r[k]) == 0.0 for r in lost for k in ("v", "omega", "varpi"))
    after = [r for r in rows if float(r["t"]) > float(lost[-1]["t"])]
    assert after and int(after[-1]["visible"]) == 4 and abs(float(after[-1]["v"])) > 0   # found again, moving
    rep = check_frames(tmp_path / "run" / "can.log", tmp_path / "run" / "trace.csv")
    assert rep["ok"], rep["violations"]


@pytest.mark.pybullet
@pytest.mark.slow
def test_no_sonar_board_is_a_clear_error(nominal, video, tmp_path, capsys):
    from harness.cli import main

    ch = f"rob-{uuid.uuid4().hex[:6]}"
    with FakeNodes(ch, "virtual", nominal.robot.urdf, sonar=False):
        rc = main(["run", "nominal", "--driver", "robot", "--interface", "virtual", "--channel", ch,
                   "--camera", str(video), "--calibration", str(calibration_path(video)), "--out", str(tmp_path / "o"),
                   "--quiet"])
    err = capsys.readouterr().err
    assert rc == 3 and "no SonarRanges frames" in err and ch in err and "Traceback" not in err
    import threading
    # a failed activation still closes the driver: no camera thread left grabbing
    assert not [t for t in threading.enumerate() if t.name == "camera" and t.is_alive()]


@pytest.mark.pybullet
def test_camera_size_other_than_the_calibration_is_a_clear_error(nominal, video, tmp_path, capsys):
    from harness.cli import main

    cal = tmp_path / "cal.yaml"
    write_calibration(cal, K * [[0.5], [0.5], [1]], np.zeros(5), 320, 240)
    ch = f"rob-{uuid.uuid4().hex[:6]}"
    with FakeNodes(ch, "virtual", nominal.robot.urdf, []):
        rc = main(["run", "nominal", "--driver", "robot", "--interface", "virtual", "--channel", ch,
                   "--camera", str(video), "--calibration", str(cal), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 3 and "640x480" in err and "320x240" in err and "Traceback" not in err


def test_bad_camera_and_calibration_exit_2_before_the_run(tmp_path, capsys):
    from harness.cli import main

    out = tmp_path / "o"
    assert main(["run", "nominal", "--driver", "robot", "--calibration", str(tmp_path / "nope.yaml"),
                 "--out", str(out)]) == 2
    assert "nope.yaml" in capsys.readouterr().err and not out.exists()
    assert main(["run", "nominal", "--driver", "robot", "--camera", str(tmp_path / "none.avi"),
                 "--interface", "virtual", "--channel", "x", "--out", str(out)]) == 2
    assert "none.avi" in capsys.readouterr().err and not out.exists()
    assert main(["run", "nominal", "--driver", "kinematic", "--camera", "0"]) == 2
    assert "need --driver robot" in capsys.readouterr().err


@pytest.mark.pybullet
def test_summary_records_the_calibrated_camera(nominal, video, tmp_path):
    """The calibration, not the scenario, sets the run's intrinsics and so s*."""
    from harness.run import run_scenario

    cal = tmp_path / "cal.yaml"
    write_calibration(cal, [[505.0, 0, 321.0], [0, 498.0, 239.0], [0, 0, 1]], np.zeros(5), 640, 480)
    ch = f"rob-{uuid.uuid4().hex[:6]}"
    with FakeNodes(ch, "virtual", nominal.robot.urdf, []):
        s = run_scenario(_short(nominal, 0.6), "robot", tmp_path / "o", plots=False,
                         driver_options={**_options(ch, video), "calibration": str(cal)})
    assert s["camera"] == {"fx": 505.0, "fy": 498.0, "cx": 321.0, "cy": 239.0, "width": 640, "height": 480}
    r = list(csv.DictReader(open(tmp_path / "o" / "trace.csv")))[-1]
    # X = (v − cy)/fy, Y = (cx − u)/fx with the calibration's values
    assert float(r["X0"]) == pytest.approx((float(r["v0"]) - 239.0) / 498.0, abs=1e-7)
    assert float(r["Y0"]) == pytest.approx((321.0 - float(r["u0"])) / 505.0, abs=1e-7)


@pytest.mark.parametrize("circle", [(0.8, 0.45, 0.3), (1.0, 0.4, 0.3), (0.0, -0.7, 0.2), (-0.9, 0.1, 0.35)])
def test_sonar_node_ranges_give_back_the_obstacle(nominal, circle):
    """The fake sonar board's ranges (1 mm quantization, as in the frames): only the
    sensors whose cone meets the cylinder echo, and the fit recovers its d_av, normal
    and radius."""
    from drivers.can.sonar_node import SonarNode
    from harness.perception import obstacle_from_sonar
    from harness.sensors import SonarLayout
    from harness.urdf import load_robot_description

    layout = SonarLayout.from_frames(load_robot_description(nominal.robot.urdf).sonar_frames, nominal.sensors.sonar)
    node = SonarNode(None, layout, [circle])
    r = np.where(node.ranges >= 4.095, np.inf, np.round(node.ranges, 3))
    x, y, rho = circle
    facing = np.cos(layout.yaw - np.arctan2(y - layout.y, x - layout.x))
    assert np.all(np.isinf(r[facing < 0]))                 # sensors looking away: no echo
    assert 1 <= np.count_nonzero(np.isfinite(r)) <= 4
    m = obstacle_from_sonar(r, layout).model
    assert m.d_av == pytest.approx(math.hypot(x, y) - rho, abs=0.005)
    assert abs(math.remainder(m.normal_angle - math.atan2(-y, -x), math.tau)) < 0.01
    assert m.radius == pytest.approx(rho, abs=0.02) and m.sigma == 1
