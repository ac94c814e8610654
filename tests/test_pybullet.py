"""The PyBullet backend against independent evidence: the URDF, exact projection,
eq. 1 kinematics, exact cylinder geometry, and the kinematic reference backend."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers import Command, DriverConfigurationError
from harness import world
from harness.control.laws import wrap
from harness.perception import Perception, TargetDetector, obstacle_from_sonar
from harness.scenario import SCENARIO_DIR, CylinderCfg, StartCfg, load_scenario
from harness.urdf import load_robot_description

REPO = SCENARIO_DIR.parent.parent
pytestmark = pytest.mark.pybullet


def _at(sc, x, y, theta, pan, obstacles=None):
    sc = replace(sc, start=StartCfg(x, y, theta, pan))
    return sc if obstacles is None else replace(sc, obstacles=obstacles)


def _ring(sc, **sonar):
    """``sc`` heard through the ultrasonic ring (the paper scenario's obstacles are exact)."""
    return replace(sc, sensors=replace(sc.sensors, sonar=replace(sc.sensors.sonar, model="ring", **sonar)))


def test_urdf_is_the_geometry(paper):
    d = load_robot_description(REPO / "urdf" / "scout.urdf")
    assert (d.Dx, d.a, d.b) == pytest.approx((paper.robot.Dx, paper.robot.a, paper.robot.b))
    assert d.sonar_frames.shape[0] == 16
    # sonar frames: on the body's rim, looking outwards, evenly spaced
    pos = d.sonar_frames[:, :2, 3]
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), d.body_radius, atol=1e-6)
    axes = d.sonar_frames[:, :2, 0]
    np.testing.assert_allclose(np.sum(axes * pos, axis=1) / d.body_radius, 1.0, atol=1e-5)
    # the optical frame follows the paper: z_C along the pan direction, x_C down
    np.testing.assert_allclose(d.pan_to_camera[:3, 2], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(d.pan_to_camera[:3, 0], [0, 0, -1], atol=1e-9)


def test_camera_pose_agrees_with_the_paper_model(paper):
    """The optical frame PyBullet places from the URDF chain equals eq. 2's camera."""
    sc = _at(paper, 0.3, 0.8, 0.4, -0.7, [])
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        st, C, R, _, _ = d._state()
        r = sc.robot
        C0, R0 = world.camera_pose(st, r.Dx, r.a, r.b, r.camera_height)
        np.testing.assert_allclose(C, C0, atol=2e-4)
        np.testing.assert_allclose(R, R0, atol=1e-4)


@pytest.mark.parametrize("pose", [(0.0, 1.0, 0.0, -0.16), (3.0, 0.4, 0.0, -0.05), (4.5, -0.3, 0.3, -0.25)])
def test_rendered_detection_matches_the_exact_projection(paper, pose):
    """ArUco corners in the rendered image vs. the pinhole projection of the board's
    corners (the projection matrix is built from the intrinsics), and PnP depths."""
    sc = _at(paper, *pose, [])
    with drivers.create("pybullet", sc) as d:
        obs, gt = d.read(), d.ground_truth()
        st, C, R, _, _ = d._state()
    f = TargetDetector(sc.camera, sc.target.size).detect(obs.image)
    assert f is not None
    z_true = world.project(sc.points, C, R)[2]
    size_px = np.ptp(gt.pixels[:, 0])
    tol = 0.7 if size_px < 40 else 0.35          # sub-pixel corners; a 25 px marker is coarser
    np.testing.assert_allclose(f.points_px, gt.pixels, atol=tol)
    np.testing.assert_allclose(f.depths, z_true, rtol=0.03)


def test_depth_image_is_metric(paper):
    """A cylinder straight ahead: the centre pixel's depth is the distance along the
    optical axis to its surface."""
    cyl = CylinderCfg(3.0, 0.0, 0.3, 1.5)
    sc = _at(paper, 0.0, 0.0, 0.0, 0.0, [cyl])
    with drivers.create("pybullet", sc) as d:
        obs = d.read()
        _, C, _, _, _ = d._state()
    dy = C[1] - cyl.y
    expected = cyl.x - math.sqrt(cyl.radius ** 2 - dy ** 2) - C[0]
    assert obs.depth_image[240, 320] == pytest.approx(expected, abs=0.01)


def test_occluder_from_depth_matches_the_exact_silhouette(paper):
    with drivers.create("pybullet", paper, sensors="geometric") as dg:
        exact = dg.read().occluder
    with drivers.create("pybullet", paper) as dr:
        obs, _ = Perception.for_run(paper, dr)(dr.read())
    occ = obs.occluder
    assert exact is not None and occ is not None
    assert occ.u_left == pytest.approx(exact.u_left, abs=1.5)
    assert occ.u_right == pytest.approx(exact.u_right, abs=1.5)
    assert occ.z_left == pytest.approx(exact.z_left, rel=0.05)
    assert occ.z_right == pytest.approx(exact.z_right, rel=0.05)


def _rendered_extents(d, row: int = 100) -> list[tuple[float, float]]:
    """The column runs (pixel edges) of one depth-image row nearer than 10 m."""
    near = np.asarray(d.read().depth_image)[row] < 10.0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(int), [0]])))
    return [(a - 0.5, b - 0.5) for a, b in zip(edges[::2], edges[1::2])]


def test_rendered_cylinders_have_the_exact_silhouette(paper):
    """Two cylinders of other radii near the camera, in two worlds on one client (as
    a campaign worker runs them): each rendered extent, one image row above the
    board, against the exact tangent lines from the camera, to a pixel. PyBullet's
    own cylinder visual fell short of them by up to 12 px at 0.45 m, and a mesh file
    reused under one name was drawn at its first size."""
    from drivers.pybullet import PyBulletClient
    client = PyBulletClient()
    try:
        for cyls in ([CylinderCfg(1.0, 0.45, 0.33, 1.5), CylinderCfg(1.6, -0.55, 0.16, 1.5)],
                     [CylinderCfg(1.0, 0.45, 0.21, 1.5), CylinderCfg(1.6, -0.55, 0.38, 1.5)]):
            sc = _at(paper, 0.0, 0.0, 0.0, 0.0, cyls)
            with drivers.create("pybullet", sc, client=client) as d:
                runs = _rendered_extents(d)
                _, C, R, _, _ = d._state()
            exact = []
            for i, c in enumerate(sc.cylinders):
                sil = world.silhouette(C, R, c, i, sc.camera.Y_min, sc.camera.Y_max)
                exact.append((sc.camera.cx - sc.camera.fx * sil.Y_plus,
                              sc.camera.cx - sc.camera.fx * sil.Y_minus))
            assert len(runs) == 2, runs
            for (a, b), (ea, eb) in zip(runs, sorted(exact)):
                assert a == pytest.approx(ea, abs=1.0) and b == pytest.approx(eb, abs=1.0), (runs, exact)
        # cylinders of one size, as a family draws them: the board is still textured
        # (the EGL renderer drew it plain grey once a mesh file served two shapes), in
        # the client's later worlds too, and with either renderer
        sc = _at(paper, 0.0, 0.0, 0.0, 0.0, [CylinderCfg(2.0, y, 0.2, 1.5) for y in (1.2, -1.2, 2.0)])
        for renderer in ("auto", "auto", "tiny", "auto"):
            with drivers.create("pybullet", sc, client=client, renderer=renderer) as d:
                obs, _ = Perception.for_run(sc, d)(d.read())
            assert obs.features is not None and np.isfinite(obs.features.points_px).all(), renderer
    finally:
        client.close()


def test_a_recycled_client_runs_the_same_world(paper):
    """The shared client reconnects every ``recycle_after`` runs (the EGL plugin keeps
    every run's board texture otherwise): the run on the fresh connection renders,
    detects and moves exactly as the runs before it, trace row for trace row."""
    from drivers.pybullet import PyBulletClient
    from harness.run import simulate
    from harness.trace import TRACE_COLUMNS

    visible = TRACE_COLUMNS.index("visible")
    sc = replace(paper, duration=0.9)
    client = PyBulletClient(recycle_after=2)
    try:
        conns, rows = [], []
        for _ in range(3):
            r = simulate(sc, "pybullet", {"sensors": "rendered", "client": client}, trace=True)
            conns.append(client.connections)
            rows.append(r.trace.rows())
        assert conns == [1, 1, 2]               # the third run on a fresh connection
        assert len(rows[0]) == 7 and rows[0] == rows[1] == rows[2]
        assert all(int(row[visible]) == 4 for row in rows[2])
    finally:
        client.close()
    with pytest.raises(ValueError, match="recycle_after"):
        PyBulletClient(recycle_after=0)


def test_geometric_sensors_lose_a_point_with_part_of_its_marker(paper):
    """A thin post in front of marker 0's outer corner, clear of point 0 itself (and of
    the other points): the rendered detector cannot decode the markers it cuts, and
    the geometric sensors lose exactly those points, and so does the kinematic
    backend: one definition of a hidden point on every backend."""
    sc = _at(paper, 0.0, 0.0, 0.0, 0.0, [])
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        _, C, _, _, _ = d._state()
        corner = d._marker_probes[0, 0]                 # the marker's own top-left probe
    along = C + 1.5 * (corner - C) / np.linalg.norm(corner - C)
    sc = _at(paper, 0.0, 0.0, 0.0, 0.0, [CylinderCfg(float(along[0]), float(along[1]), 0.03, 1.5)])
    cyl = sc.cylinders[0]
    assert world.segment_hits_cylinder(C, corner, cyl)
    assert not any(world.segment_hits_cylinder(C, q, cyl) for q in sc.points)      # every point in sight
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        geo = d.read().features.points_px
        cut = d._markers()[0]                           # the ground truth's rays over each marker
    with drivers.create("pybullet", sc) as d:
        obs, _ = Perception.for_run(sc, d)(d.read())
    with drivers.create("kinematic", sc) as d:
        kin = d.read().features.points_px
    assert cut[0] and not cut.all()
    np.testing.assert_array_equal(np.isnan(geo).all(axis=1), cut)
    np.testing.assert_array_equal(np.isnan(obs.features.points_px).all(axis=1), cut)    # as the detector
    np.testing.assert_array_equal(np.isnan(kin).all(axis=1), cut)


def _assert_occluder_borders_exact(sc):
    """The depth image's occluder borders against the exact tangents (geometric
    sensors), to 1.5 px."""
    with drivers.create("pybullet", sc, sensors="geometric") as dg:
        exact = dg.read().occluder
    with drivers.create("pybullet", sc) as dr:
        obs, _ = Perception.for_run(sc, dr)(dr.read())
    assert exact is not None and obs.occluder is not None
    assert obs.occluder.u_left == pytest.approx(exact.u_left, abs=1.5)
    assert obs.occluder.u_right == pytest.approx(exact.u_right, abs=1.5)


def _oblique(paper, obstacles):
    """The board seen at an angle, 2.8-3.1 m away: the pose of campaign clutter #383
    where the board's near edge, more than 0.25 m nearer than its median depth, was
    taken for an occluder 20 px from the points and OCCLU latched on the target
    itself; the board turned 0.2 rad further, so that the edge clears the margin by
    2.7 cm rather than by rounding."""
    sc = replace(paper, target=replace(paper.target, position=(5.04, 0.05, 0.7), yaw=2.5))
    return _at(sc, 2.277, -1.164, -0.651, 1.103, obstacles)


def test_a_board_seen_at_an_angle_is_not_its_own_occluder(paper):
    from harness.perception import occluder_from_depth, target_depth_from_image
    sc = _oblique(paper, [])
    with drivers.create("pybullet", sc) as d:
        raw = d.read()
        obs, _ = Perception.for_run(sc, d)(raw)
    feats = obs.features
    assert np.isfinite(feats.points_px).all() and np.ptp(feats.depths) > 0.2     # oblique indeed
    assert obs.occluder is None                  # nothing stands in the world but the board
    # the rule without the board's own depth (the median alone) takes its edge for one
    z_t = target_depth_from_image(raw.depth_image, feats.points_px)
    assert occluder_from_depth(raw.depth_image, sc.camera, feats.points_px, z_t, sc.robot.camera_height) \
        is not None


def test_an_occluder_before_a_board_seen_at_an_angle_is_still_found(paper):
    """A cylinder beside the line of sight, 1.6 m from the camera: the depth image's
    borders against the exact tangents (geometric sensors), as for the frontal board."""
    cyl = CylinderCfg(3.05, -0.15, 0.15, 1.5)
    sc = _oblique(paper, [cyl])
    _assert_occluder_borders_exact(sc)


def test_an_occluder_just_before_the_near_edge_of_a_board_seen_at_an_angle_is_found(paper):
    """A thin post 0.45 m nearer than the board's near edge and just past it, beside
    the board in the image, partly within the columns where the board's plane sets
    the threshold (0.3 m nearer than the median there): found, with the exact
    tangents' borders."""
    sc = _oblique(paper, [])
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        _, C, _, _, _ = d._state()
        side = d.board_side
    t = sc.target
    n = np.array([math.cos(t.yaw), math.sin(t.yaw), 0.0])
    edges = [np.asarray(t.position) + k * 0.5 * side * np.array([-n[1], n[0], 0.0]) for k in (-1, 1)]
    near = min(edges, key=lambda e: np.linalg.norm(e - C))
    ray = (near - C) / np.linalg.norm(near - C)
    beyond = (near - np.asarray(t.position)) / np.linalg.norm(near - np.asarray(t.position))
    spot = near - 0.45 * ray + 0.10 * beyond          # nearer than the edge, past it
    sc = _oblique(paper, [CylinderCfg(float(spot[0]), float(spot[1]), 0.04, 1.5)])
    _assert_occluder_borders_exact(sc)


@pytest.mark.parametrize("bearing,d_av", [(0.0, 0.45), (1.2, 0.6), (-2.4, 0.5), (3.0, 0.7)])
def test_sonar_estimates_the_local_obstacle_model(paper, bearing, d_av):
    """Ring returns → (d_av, normal, radius) against the exact cylinder geometry."""
    rad = 0.3
    rho = d_av + rad
    cyl = CylinderCfg(rho * math.cos(bearing), rho * math.sin(bearing), rad, 1.5)
    sc = _ring(_at(paper, 0.0, 0.0, 0.0, 0.0, [cyl]))
    with drivers.create("pybullet", sc) as d:
        ranges = d.read().sonar
        layout = d.sonar_layout
    est = obstacle_from_sonar(ranges, layout).model
    exact = world.nearest_obstacle(sc.start_state(), sc.cylinders)
    assert est.d_av == pytest.approx(exact[0], abs=0.04)
    assert abs(wrap(est.normal_angle - exact[1])) < 0.12
    assert est.sigma == 1
    assert est.radius == pytest.approx(rad, abs=0.12)


def test_sonar_sees_nothing_in_an_empty_world(paper):
    with drivers.create("pybullet", _ring(_at(paper, 0.0, 0.0, math.pi, 0.0, []))) as d:   # target behind
        assert np.all(np.isinf(d.read().sonar))


def test_motion_follows_eq1(paper):
    """Commanded (v, ω, ϖ) through wheel radius/separation and the motor drives
    reproduce eq. 1's exact solution."""
    sc = _at(paper, 0.0, 0.0, 0.0, 0.0, [])
    cmds = [Command(0.3, 0.4, 0.5)] * 10 + [Command(0.2, -0.6, -0.3)] * 10
    st = sc.start_state()
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        for c in cmds:
            d.write(c)
            d.advance(sc.Ts)
            st = world.integrate(st, c.v, c.omega, c.varpi, sc.Ts)
        gt, obs = d.ground_truth(), d.read()
    assert (gt.x, gt.y) == pytest.approx((st.x, st.y), abs=0.02)
    assert gt.theta == pytest.approx(st.theta, abs=0.02)
    assert gt.theta_pl == pytest.approx(st.theta_pl, abs=0.02)
    assert obs.l == pytest.approx(st.l, abs=0.01)             # wheel encoders
    assert obs.phi == pytest.approx(st.phi, abs=0.01)         # pan encoder


def test_physics_rate_must_divide_the_period(paper):
    with pytest.raises(DriverConfigurationError, match=r"whole number of physics steps.*250 Hz"):
        drivers.create("pybullet", paper, physics_hz=250).configure()
    d = drivers.create("pybullet", paper, physics_hz=200, sensors="geometric")   # 30 steps: fine
    d.configure()
    d.close()


def test_unknown_option_is_rejected(paper):
    with pytest.raises(DriverConfigurationError, match="unknown option"):
        drivers.create("pybullet", paper, colour="red")


def test_ground_truth_occlusion_and_collision(paper):
    """A cylinder on the line of sight hides every target point (rays), and the
    detector then finds nothing; driving into a cylinder is a collision."""
    wall = CylinderCfg(3.0, 0.5, 0.3, 1.5)
    sc = _at(paper, 0.0, 1.0, -math.atan2(1.0, 6.0), 0.0, [wall])
    with drivers.create("pybullet", sc) as d:
        gt = d.ground_truth()
        assert gt.occluded == 4 and gt.out_of_view == 0
        assert TargetDetector(sc.camera, sc.target.size).detect(d.read().image) is None
    sc = _at(paper, 0.0, 0.0, 0.0, 0.0, [CylinderCfg(0.8, 0.0, 0.25, 1.5)])
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        hit = False
        for _ in range(20):
            d.write(Command(0.4, 0.0, 0.0))
            d.advance(sc.Ts)
            hit |= d.ground_truth().collision
        assert hit


def _episodes(s):
    return [(e["controller"], e.get("obstacle")) for e in s["episodes"]]


@pytest.mark.parametrize("name", ["paper", "occlusion_only"])
def test_geometric_sensors_agree_with_the_kinematic_backend(tmp_path, name):
    """Same scenario, exact sensors: the PyBullet plant ends where the kinematic one
    does (2 cm, 0.02 rad) and switches the same way (episodes within 0.6 s)."""
    from harness.run import run_scenario

    sc = load_scenario(SCENARIO_DIR / f"{name}.yaml")
    k = run_scenario(sc, "kinematic", tmp_path / "k", plots=False)
    p = run_scenario(sc, "pybullet", tmp_path / "p", plots=False, driver_options={"sensors": "geometric"})
    assert p["success"] and k["success"]
    import csv

    def last(d):
        with open(tmp_path / d / "trace.csv") as fh:
            row = list(csv.DictReader(fh))[-1]
        return np.array([float(row[c]) for c in ("x", "y", "theta_pl")])

    np.testing.assert_allclose(last("p"), last("k"), atol=0.02)
    assert _episodes(p) == _episodes(k)
    for a, b in zip(p["episodes"], k["episodes"]):
        assert a["t_start"] == pytest.approx(b["t_start"], abs=0.6)
        assert a["t_end"] == pytest.approx(b["t_end"], abs=0.6)
        assert a["mu_peak"] == pytest.approx(b["mu_peak"], abs=0.1)


@pytest.mark.slow
def test_same_seed_same_rendered_run(tmp_path, paper_ring):
    from harness.run import run_scenario

    sc = replace(paper_ring, duration=1.5)
    for d, seed in (("a", 0), ("b", 0), ("c", 1)):
        run_scenario(replace(sc, seed=seed), "pybullet", tmp_path / d, plots=False, video=False)
    a, b, c = ((tmp_path / d / "trace.csv").read_text() for d in "abc")
    assert a == b
    assert a != c          # the sonar noise comes from the seed


@pytest.mark.slow
def test_paper_mission_rendered_through_the_cli(tmp_path):
    """The main job: the paper mission in PyBullet with the rendered camera and the
    real detector, on each obstacle's exact model (paper.yaml), end to end, with its video."""
    import cv2

    from harness.cli import main

    out = tmp_path / "paper"
    assert main(["run", "paper", "--driver", "pybullet", "--out", str(out), "--quiet"]) == 0
    s = __import__("json").loads((out / "summary.json").read_text())
    assert s["success"] and not s["collision"]
    assert s["occluded_steps"] == 0 and s["out_of_view_steps"] == 0 and s["lost_steps"] == 0
    assert s["final_feature_error_px"] <= 1.5 and s["final_feature_error_true_px"] <= 1.5
    assert s["driver_info"]["sensors"] == "rendered"
    assert s["driver_info"]["renderer"] in ("egl", "tinyrenderer")
    ob = [e for e in s["episodes"] if e["controller"] == "ob"]
    # occlusion avoidance all but idle while the first obstacle is avoided: 0 on one host,
    # 0.002 on another (the rendered run differs between CPUs: 322 periods on an AVX-512
    # machine, 323 on one without)
    assert ob[0]["obstacle"] == 0 and ob[0]["mu_peak"] == 1.0 and ob[0]["mu_oa_peak"] <= 0.01
    assert any(e["obstacle"] == 1 and e["mu_peak"] >= 0.95 for e in ob[1:])
    assert {"pb_render", "pb_physics", "detect_pnp", "occluder", "control"} <= set(s["timing_ms_per_tick"])
    assert "sonar_fit" not in s["timing_ms_per_tick"]           # no ring: the obstacles' exact models
    cap = cv2.VideoCapture(str(out / "camera.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == s["steps"]
    ok, frame = cap.read()
    assert ok and frame.shape == (480, 640, 3)
    assert not list(out.glob(".*tmp*"))          # no temporary left behind


def test_physics_rate_error_through_the_cli(tmp_path, capsys):
    from harness.cli import main

    out = tmp_path / "o"
    assert main(["run", "nominal", "--driver", "pybullet", "--physics-hz", "250", "--out", str(out)]) == 2
    assert "whole number of physics steps" in capsys.readouterr().err
    assert not out.exists()


def test_sonar_at_a_pose_is_the_ring_of_a_robot_started_there(paper):
    """``sonar_at`` (the bench's sweep over recorded poses) puts the robot where a fresh
    driver would start it: the same ranges, noise off."""
    quiet = _ring(paper, noise_m=0.0, noise_per_m=0.0)
    st = world.RobotState(0.6, 0.9, -0.3, 0.0, 0.0)
    with drivers.create("pybullet", _at(quiet, st.x, st.y, st.theta, 0.0)) as d:
        fresh = d.read().sonar
    with drivers.create("pybullet", quiet) as d:
        moved = d.sonar_at(st)
        assert d.read().sonar == pytest.approx(moved)       # the state stays where it was put
    assert np.count_nonzero(np.isfinite(fresh)) >= 2        # the first cylinder echoes
    np.testing.assert_array_equal(moved, fresh)


@pytest.mark.slow
def test_the_bench_replays_a_rendered_mission_on_its_own_frames(paper):
    """``harness bench``'s replayed-frames figures: the mission run again on the frames
    it rendered renders nothing and follows the same trajectory; served one period
    late, the same frames give another (so the bench's comparison can fail); with a
    render between periods whose image is thrown away, it renders and still follows
    the recorded trajectory."""
    from harness.tools.bench import record_frames, replay_frames, replayed_frames

    sc = replace(paper, duration=1.5)
    ref, frames = record_frames(sc)
    assert len(frames) >= len(ref.trace.rows()) > 5        # a period a frame (and one at start-up)
    again = replay_frames(sc, frames)
    assert again.trace.rows() == ref.trace.rows()
    assert again.summary["timing_ms_per_tick"]["pb_render"] < 0.05 * ref.summary["timing_ms_per_tick"]["pb_render"]
    late = replay_frames(sc, frames[:1] + frames[:-1])
    assert late.trace.rows() != ref.trace.rows()
    # with a render between periods (its image thrown away): the same trajectory, rendered
    after = replay_frames(sc, frames, render=True)
    assert after.trace.rows() == ref.trace.rows()
    assert after.summary["timing_ms_per_tick"]["pb_render"] > 0.5 * ref.summary["timing_ms_per_tick"]["pb_render"]
    r = replayed_frames(sc, 1)
    # the render between periods is a real one (tens of times the served frames' stage),
    # whatever the load (the rendered run's tick, from another run, may be twice as long)
    assert r["pybullet_rendered_replay_with_render_render_ms"] > 20 * r["pybullet_rendered_replay_render_ms"]
    assert r["pybullet_rendered_replay_render_ms"] < 0.05 * r["pybullet_rendered_replay_rendered_run_tick_ms"]
    assert 0 < r["pybullet_rendered_replay_harness_ms"] < r["pybullet_rendered_replay_rendered_run_tick_ms"]
