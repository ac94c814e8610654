"""Occluders from the sonar (controller.yaml ``occluders: sonar``): the tracked circles'
silhouettes against exact geometry, against the rendered depth image's borders, the
tracks kept for occluders, the robot backend on its fakes, the rendered mission."""

from __future__ import annotations

import csv
import math
import uuid
from dataclasses import replace

import numpy as np
import pytest

from harness import world
from harness.config import ConfigError
from harness.messages import TargetFeatures
from harness.perception.sonar_occluder import SonarOccluder, camera_in_robot, occluder_from_circles, occluder_px
from harness.perception.tracker import ObstacleTracker, _Track
from harness.scenario import SCENARIO_DIR, load_scenario, with_control


def _features(sc, st: world.RobotState) -> TargetFeatures:
    """The target's exact pixels and depths from the robot state ``st``."""
    C, R = world.camera_pose(st, sc.robot.Dx, sc.robot.a, sc.robot.b, sc.robot.camera_height)
    X, Y, z = world.project(sc.points, C, R)
    u, v = sc.camera.to_pixels(X, Y)
    return TargetFeatures(np.column_stack([u, v]), z)


def _to_robot(st: world.RobotState, x: float, y: float) -> tuple[float, float]:
    c, s = math.cos(st.theta), math.sin(st.theta)
    return c * (x - st.x) + s * (y - st.y), -s * (x - st.x) + c * (y - st.y)


def test_occluders_key_is_strict(paper, paper_ring):
    assert paper.control.occluders == "depth"                   # simulation's default
    assert with_control(paper_ring, {"occluders": "sonar"}, "here").control.occluders == "sonar"
    with pytest.raises(ConfigError) as ei:
        with_control(paper_ring, {"occluders": "lidar"}, "here")
    assert ei.value.key == "occluders" and "depth" in ei.value.reason and "sonar" in ei.value.reason
    # without a ring there is nothing to project: refused, not an occluder never found
    with pytest.raises(ConfigError) as e:
        with_control(paper, {"occluders": "sonar"}, "here")
    assert e.value.key == "occluders" and "sensors.sonar.model is exact" in e.value.reason


@pytest.mark.parametrize("seed", range(6))
def test_carried_track_projects_to_the_exact_silhouette(paper, sonar_layout, seed):
    """A track fitted exactly at one pose, carried by the odometry of an exact arc to
    the next: its borders and depths are world.silhouette's of the cylinder seen from
    the world camera pose there, within 1e-9."""
    rng = np.random.default_rng(seed)
    g, intr = paper.robot, paper.camera
    st0 = world.RobotState(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.4))
    st = world.integrate(st0, 0.4, rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.5)
    # a cylinder on the camera's line of sight to the target, 1.5-2.5 m ahead
    C, R = world.camera_pose(st, g.Dx, g.a, g.b, g.camera_height)
    ahead = C[:2] + rng.uniform(1.5, 2.5) * R[2, :2] + rng.uniform(-0.2, 0.2) * R[1, :2]
    cyl = world.Cylinder(float(ahead[0]), float(ahead[1]), rng.uniform(0.1, 0.4), 1.5)
    so = SonarOccluder(sonar_layout, intr, g.Dx, g.a, g.b, g.camera_height)
    cx, cy = _to_robot(st0, cyl.x, cyl.y)
    so.tracker.tracks = [_Track(0, np.array([cx, cy, math.log(cyl.radius)]), np.eye(3), (st0.l, st0.theta), 1.0)]
    circles = so.tracker.circles(st.l, st.theta)
    Cr, Rr = camera_in_robot(g.Dx, g.a, g.b, g.camera_height, st.phi)
    got = occluder_from_circles(circles, Cr, Rr, intr, _features(paper, st))
    want = occluder_px(world.silhouette(C, R, cyl, 0, intr.Y_min, intr.Y_max), intr)
    assert got is not None
    assert np.allclose([got.u_left, got.u_right, got.z_left, got.z_right],
                       [want.u_left, want.u_right, want.z_left, want.z_right], rtol=0, atol=1e-9)


def test_a_circle_the_camera_sees_the_target_through_is_seen_over(paper):
    """From a pose facing the target, against the exact projection: a 0.25 m circle
    2 m ahead on the line of sight to the target (its silhouette covers the target's
    points, which the camera nonetheless sees) is seen over; the same circle 0.6 m
    to the side (its silhouette beside the points) and one beyond the target are not."""
    from harness.perception.sonar_occluder import seen_over

    g, intr = paper.robot, paper.camera
    st = world.RobotState(3.0, 0.0, 0.0, 0.0)
    f = _features(paper, st)
    Cr, Rr = camera_in_robot(g.Dx, g.a, g.b, g.camera_height, 0.0)
    C, R = world.camera_pose(st, g.Dx, g.a, g.b, g.camera_height)
    ahead = C[:2] + 2.0 * R[2, :2]
    on_line = _to_robot(st, float(ahead[0]), float(ahead[1])) + (0.25,)
    beside = _to_robot(st, float(ahead[0]), float(ahead[1]) + 0.6) + (0.25,)
    beyond = _to_robot(st, 7.5, 0.0) + (0.25,)
    assert seen_over(on_line, Cr, Rr, intr, f)
    assert not seen_over(beside, Cr, Rr, intr, f) and not seen_over(beyond, Cr, Rr, intr, f)


@pytest.mark.slow
def test_a_low_cylinder_before_the_target_is_no_occluder_once_seen_over():
    """isolated seed 0 #27: a 0.4 m-high cylinder (below the line of sight: the
    camera is at 0.6 m, the target at 0.7 m) 3 m ahead, its silhouette over the target
    from the start. The sonar gives no height: taken for an occluder, it held the
    base beside it with the target out of view for 110 s (not converged). Seen over,
    the run converges, as with occluders from depth."""
    from harness.campaign.family import draw_scenario, load_family, resolve_family
    from harness.run import simulate

    fam, base = load_family(resolve_family("isolated"))
    sc = draw_scenario(fam, base, 0, 27).scenario
    assert sc is not None and sc.obstacles[0].height < sc.robot.camera_height
    s = simulate(with_control(sc, {"occluders": "sonar"}, "test"), "kinematic", {}).summary
    assert s["success"] and not s["collision"], s["stopped_by"]


def test_the_target_own_echo_and_a_farther_circle_are_no_occluder(paper):
    """A circle at the target's board (the ring echoes its post) and one beyond the
    target are not occluders; one in front of it is."""
    g, intr = paper.robot, paper.camera
    st = world.RobotState(4.0, 0.0, 0.0, 0.0)
    f = _features(paper, st)
    Cr, Rr = camera_in_robot(g.Dx, g.a, g.b, g.camera_height, 0.0)
    at_board = _to_robot(st, 6.05, 0.0) + (0.05,)
    beyond = _to_robot(st, 7.0, 0.0) + (0.2,)
    before = _to_robot(st, 5.0, 0.1) + (0.1,)
    assert occluder_from_circles([at_board, beyond], Cr, Rr, intr, f) is None
    assert occluder_from_circles([at_board, beyond, before], Cr, Rr, intr, f) is not None


def test_dropped_tracks_are_retained_for_occluders_only(sonar_layout):
    """A cylinder the base backs away from leaves the fit range: the avoidance
    tracker's and the occluder tracker's live tracks drop it, the occluder tracker's
    ``circles`` still has it where it is; with retention its models are the same as
    without (the avoidance's inputs unchanged)."""
    from drivers.can.sonar_node import SonarNode

    node = SonarNode(None, sonar_layout, [(1.0, 0.3, 0.25)])
    plain = ObstacleTracker(sonar_layout, within=1.2, fit_within=1.2)
    kept = ObstacleTracker(sonar_layout, within=1.2, fit_within=1.2, retain_sigma=0.1)
    for k in range(40):
        l = -0.03 * k                             # backing straight away, 3 cm a period
        node.pose[:] = (l, 0.0, 0.0)
        ranges = node._ranges(node.local_circles())
        a, b = plain(ranges, l, 0.0), kept(ranges, l, 0.0)
        assert a.models == b.models
    assert plain.tracks == [] and kept.tracks == []
    (cx, cy, rho), = kept.circles(l, 0.0)
    assert math.hypot(cx - (1.0 - l), cy - 0.3) < 0.05 and abs(rho - 0.25) < 0.05


# -- the rendered backend: the sonar's borders against the depth image's ---------------

def _unclipped(depth, other, W):
    """|Δu| of each depth border strictly inside the image (a clipped border agrees by
    construction)."""
    return [abs(a - b) for a, b in ((depth.u_left, other.u_left), (depth.u_right, other.u_right)) if 0.0 < a < W]


def _recorded_borders(sc, seconds):
    """Each period of a rendered run (occluders: depth) where the depth image and the
    sonar occluder (its own tracker on the observation's ranges, odometry and pan)
    both have one: the borders' errors of the sonar's, and of the exact circles (the
    ground truth pose) projected the same way; and the periods with the depth
    image's alone (the occluder beyond the ring's range, or in no beam's rays)."""
    from harness.run import build, execute

    run = build(replace(sc, duration=seconds), "pybullet", {"sensors": "rendered"})
    g, W = sc.robot, sc.camera.width
    err_sonar, err_exact, state = [], [], {"depth_only": 0}

    def tick(obs, seen, inp, out, gt):
        if "so" not in state:
            state["so"] = SonarOccluder(run.driver.sonar_layout, sc.camera, g.Dx, g.a, g.b, g.camera_height)
        occ = state["so"](obs.sonar, obs.l, obs.heading, obs.phi, seen.features)
        if seen.occluder is None or occ is None:
            state["depth_only"] += seen.occluder is not None
            return
        st = world.RobotState(gt.x, gt.y, gt.theta, 0.0)
        exact = [_to_robot(st, c.x, c.y) + (c.radius,) for c in sc.cylinders]
        Cr, Rr = camera_in_robot(g.Dx, g.a, g.b, g.camera_height, obs.phi)
        err_exact.extend(_unclipped(seen.occluder, occluder_from_circles(exact, Cr, Rr, sc.camera, seen.features), W))
        err_sonar.extend(_unclipped(seen.occluder, occ, W))

    run.observers.append(tick)
    execute(run)
    return np.array(err_sonar), np.array(err_exact), state["depth_only"]


def _figures(name, e):
    return f"{name}: n {e.size}, median {np.median(e):.1f} px, p90 {np.percentile(e, 90):.1f} px, max {e.max():.1f} px"


@pytest.mark.pybullet
@pytest.mark.slow
def test_sonar_borders_against_the_rendered_depth_image():
    """PyBullet's rendered depth image and its sonar ring, on the two missions with
    an occluder in view. The projection on the exact circles agrees with the depth
    image's borders within half a pixel (a wrong sign of b moves them 7-20 px at these
    depths, φ ignored tens); the tracked circles, from 1-4 echoes of 25° beams, to
    tens of pixels (measured: median 55, p90 104 px over 188 periods; φ ignored: a
    median over 100 px; a wrong sign of b is within their error). Without the
    seen-over rule (``seen_over``), which takes a circle the camera sees the target
    through for a low obstacle, the figures were median 49, p90 74 px: a tracked
    circle misplaced over the target is then no occluder, and the sonar picks
    another."""
    sonar, exact = [], []
    for name, seconds in (("occlusion_only", 40.0), ("paper", 60.0)):
        sc = load_scenario(SCENARIO_DIR / f"{name}.yaml")
        sc = replace(sc, sensors=replace(sc.sensors, sonar=replace(sc.sensors.sonar, model="ring")))
        s, e, alone = _recorded_borders(sc, seconds)
        sonar.append(s)
        exact.append(e)
        print(f"\n{name}: {alone} periods with the depth image's occluder alone\n" + _figures(f"{name} sonar", s)
              + "\n" + _figures(f"{name} exact circles", e))
    sonar, exact = np.concatenate(sonar), np.concatenate(exact)
    print(_figures("both sonar", sonar) + "\n" + _figures("both exact circles", exact))
    assert exact.size >= 150 and sonar.size == exact.size
    # the depth image's borders lie on pixel edges: within half a pixel of the exact ones
    assert np.median(exact) <= 0.5 and np.percentile(exact, 90) <= 0.75 and exact.max() <= 1.0
    assert np.median(sonar) <= 60.0 and np.percentile(sonar, 90) <= 110.0


# -- the robot backend on its fakes ----------------------------------------------------

@pytest.fixture(scope="module")
def occluded(nominal):
    """The nominal mission with a cylinder 2.2 m ahead, 0.5 m left of the base: in the
    camera's view beside the target and within the ring's range."""
    st = nominal.start_state()
    c, s = math.cos(st.theta), math.sin(st.theta)
    local = (2.2, 0.5, 0.15)
    x, y = st.x + c * local[0] - s * local[1], st.y + s * local[0] + c * local[1]
    from harness.scenario import CylinderCfg
    return replace(nominal, name="occluded", obstacles=[CylinderCfg(x, y, local[2], 1.5)]), local


@pytest.mark.pybullet
@pytest.mark.slow
@pytest.mark.parametrize("occluders", ["sonar", "depth"])
def test_robot_runs_occlusion_avoidance_from_the_sonar(occluded, tmp_path_factory, tmp_path, occluders):
    """A recorded approach (the rendered start view as the camera, the cylinder in it
    and in the fake sonar board's world): with occluders: sonar μ_oa rises; with depth
    (the camera has none) it stays 0."""
    from drivers.robot.fakes import FakeNodes, calibration_path, record_camera_video
    from harness.run import run_scenario

    sc, local = occluded
    video = record_camera_video(sc, tmp_path_factory.mktemp("cam") / "camera.avi", frames=150)
    sc = with_control(replace(sc, duration=3.0), {"occluders": occluders}, "test")
    ch = f"occ-{uuid.uuid4().hex[:6]}"
    opts = {"interface": "virtual", "channel": ch, "camera": str(video), "calibration": str(calibration_path(video))}
    with FakeNodes(ch, "virtual", sc.robot.urdf, [local]):
        s = run_scenario(sc, "robot", tmp_path, plots=False, driver_options=opts)
    rows = list(csv.DictReader(open(tmp_path / "trace.csv")))
    assert s["steps"] >= 15 and s["lost_steps"] == 0
    mu = [float(r["mu_oa"]) for r in rows]
    if occluders == "sonar":
        assert max(mu) > 0.0 and "sonar" in s["driver_info"]["sensors"]
    else:
        assert max(mu) == 0.0


@pytest.mark.pybullet
@pytest.mark.slow
def test_paper_mission_rendered_with_occluders_from_depth(paper_ring):
    from harness.run import simulate

    r = simulate(with_control(paper_ring, {"occluders": "depth"}, "test"), "pybullet", {"sensors": "rendered"})
    assert r.summary["success"] and not r.summary["collision"], r.summary["stopped_by"]


@pytest.mark.pybullet
@pytest.mark.slow
def test_paper_mission_rendered_with_occluders_from_sonar():
    """With ``sonar`` the borders are tens of pixels off (the depth-image test above),
    and the base lingers beside the first cylinder with the target at its border, for
    a time that changes from one sonar-noise seed to the next: on seeds 0-5, 240 s
    each, five converged (after 48-188 s) and seed 0 had not (measured 2026-12-24;
    before the barrier bound the echoes too, seeds 0-3: three converged, seed 2
    ended blocked). So the claim is a rate on four seeds, never one run: at least
    two converge, and none collides."""
    from harness.run import simulate

    ok = 0
    for seed in range(4):
        sc = replace(with_control(paper_ring_of(seed), {"occluders": "sonar"}, "test"), duration=240.0)
        s = simulate(sc, "pybullet", {"sensors": "rendered"}).summary
        assert not s["collision"], (seed, s["min_clearance_m"])
        ok += bool(s["success"])
    assert ok >= 2, ok


def paper_ring_of(seed: int):
    paper = load_scenario(SCENARIO_DIR / "paper.yaml")
    return replace(paper, seed=seed, sensors=replace(paper.sensors, sonar=replace(paper.sensors.sonar, model="ring")))


@pytest.mark.pybullet
@pytest.mark.slow
def test_robot_backend_drives_closed_loop_through_the_rendered_world(paper_ring, tmp_path):
    """The robot backend on its fakes with RenderedCamera: each frame is rendered at
    the pose the fake motor node's wheels and pan reached, so the base drives through
    the scenario's world. Wherever the exact view from that pose has every marker
    whole in the image and unhidden, the detector reports the 4 points, where the
    exact projection puts them (within 1.5 px); and the base has moved. (How far it
    gets in 6 s of wall time depends on the host's load, so the frames are judged
    against their own poses, not counted.)"""
    from drivers.robot.fakes import FakeNodes, RenderedCamera, start_frame_circles, write_scenario_calibration
    from harness import board
    from harness.run import run_scenario

    sc = with_control(replace(paper_ring, duration=6.0), {"occluders": "sonar"}, "test")
    cal = write_scenario_calibration(sc, tmp_path / "cal.yaml")
    ch = f"cl-{uuid.uuid4().hex[:6]}"
    with FakeNodes(ch, "virtual", sc.robot.urdf, start_frame_circles(sc)) as nodes:
        nodes.motor.pos[2] = sc.start.pan           # the pan encoder is absolute
        cam = RenderedCamera(sc, nodes.motor)
        s = run_scenario(sc, "robot", tmp_path / "run", plots=False,
                         driver_options={"interface": "virtual", "channel": ch, "camera": cam,
                                         "calibration": str(cal)})
    rows = list(csv.DictReader(open(tmp_path / "run" / "trace.csv")))
    poses = cam.poses[1:]                           # the first frame is the activation's
    assert len(poses) == len(rows) == s["steps"] and s["lost_steps"] == 0
    t = sc.target
    marks = board.markers(t.position, t.yaw, t.size)
    worst, seen = 0.0, []
    for r, (x, y, th, pan) in zip(rows, poses):
        C, R = world.camera_pose(world.RobotState(x, y, th, pan), sc.robot.Dx, sc.robot.a, sc.robot.b,
                                 sc.robot.camera_height)
        view = world.observe_target(sc.points, C, R, sc.cylinders, sc.camera, marks, sc.boxes_world)
        if not (view.in_image.all() and not view.occluded.any()):
            continue                                # partly hidden: the detector may see fewer
        assert int(r["visible"]) == 4, (r["t"], r["visible"])
        seen.append((r, (x, y, th, pan)))
        got = np.array([[float(r[f"u{i}"]), float(r[f"v{i}"])] for i in range(4)])
        worst = max(worst, float(np.abs(got - np.column_stack([view.u, view.v])).max()))
    assert len(seen) >= 10, len(seen)
    assert worst <= 1.5, worst
    # and the view followed the base: it moved, and the target moved in the image
    assert math.hypot(poses[-1][0] - poses[0][0], poses[-1][1] - poses[0][1]) > 0.05
    u0 = [float(r["u0"]) for r, _ in seen]
    assert max(u0) - min(u0) > 20.0, (min(u0), max(u0))


@pytest.mark.pybullet
@pytest.mark.slow
def test_paper_mission_on_the_robot_fakes_with_occluders_from_the_sonar(paper_ring, tmp_path):
    """The robot backend on its fakes, each frame rendered where the fake motor node's
    wheels and pan put the camera (RenderedCamera), occluders from the sonar as the
    robot runs them: the paper mission converges with occlusion avoidance on (the
    second cylinder, tracked by the sonar, projected into the image as the occluder)
    and without a collision in the scenario's world (the base's footprint against its cylinders, at every frame's
    pose). Real time: 90 s of mission at most."""
    from drivers.robot.fakes import FakeNodes, RenderedCamera, start_frame_circles, write_scenario_calibration
    from harness.run import run_scenario
    from harness.urdf import robot_footprint

    sc = with_control(replace(paper_ring, duration=90.0), {"occluders": "sonar"}, "test")
    cal = write_scenario_calibration(sc, tmp_path / "cal.yaml")
    ch = f"pm-{uuid.uuid4().hex[:6]}"
    with FakeNodes(ch, "virtual", sc.robot.urdf, start_frame_circles(sc)) as nodes:
        nodes.motor.pos[2] = sc.start.pan
        cam = RenderedCamera(sc, nodes.motor)
        s = run_scenario(sc, "robot", tmp_path / "run", plots=False,
                         driver_options={"interface": "virtual", "channel": ch, "camera": cam,
                                         "calibration": str(cal)})
    rows = list(csv.DictReader(open(tmp_path / "run" / "trace.csv")))
    assert s["success"] and s["stopped_by"] == "converged", (s["stopped_by"], s.get("settled_feature_error_px"))
    # the sonar's occluder in the image (a d_occ) for part of the approach; whether μ_oa
    # then rises depends on the path, which real time varies (measured: 0 to 1)
    seen = [r for r in rows if r["d_occ_px"] not in ("", "nan") and math.isfinite(float(r["d_occ_px"]))]
    assert len(seen) >= 10, (len(seen), max(float(r["mu_oa"]) for r in rows))
    fp = robot_footprint(sc.robot)
    clear = min(world.footprint_clearance(world.RobotState(x, y, th, pan), sc.cylinders, fp)
                for x, y, th, pan in cam.poses)
    assert clear > 0.0, clear
