"""The clutter extension: the barrier on every obstacle within d+, the
supervisor inside ξ−, and the blocked outcome. The barrier's constraint is checked
on the exact geometry of the robot's motion (the distance to each cylinder after
a step of the unicycle), not on the barrier's own formula."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from harness import world
from harness.control import ControlInput, ObstacleModel
from harness.control.barrier import apply_barrier, v_bounds
from harness.control.supervisor import Supervisor
from harness.run import make_controller, simulate
from harness.scenario import SCENARIO_DIR, CylinderCfg, load_scenario
from harness.trace import TRACE_COLUMNS
from harness.world import Cylinder

D_SAFE, GAMMA, TS = 0.36, 2.0, 0.15


def _model(st_: world.RobotState, c: Cylinder) -> ObstacleModel:
    dx, dy = st_.x - c.x, st_.y - c.y
    normal = (math.atan2(dy, dx) - st_.theta + math.pi) % (2 * math.pi) - math.pi
    return ObstacleModel(math.hypot(dx, dy) - c.radius, normal, c.radius)


def _distance(st_: world.RobotState, c: Cylinder) -> float:
    return math.hypot(st_.x - c.x, st_.y - c.y) - c.radius


cylinder = st.builds(lambda a, d, r: (a, d, r), st.floats(-math.pi, math.pi), st.floats(0.2, 1.2), st.floats(0.05, 0.8))


@settings(max_examples=300, deadline=None)
@given(st.lists(cylinder, min_size=1, max_size=4), st.floats(-0.5, 0.5), st.floats(-1.0, 1.0),
       st.floats(-math.pi, math.pi))
def test_barrier_keeps_every_distance_on_random_states(cyls, v, omega, theta):
    """For any command, the barrier's v makes each cylinder's exact distance, over a
    small step of the unicycle, fall no faster than γ (d − d_s), and it changes v
    alone, and only when a constraint binds."""
    st0 = world.RobotState(0.0, 0.0, theta, 0.0)
    cyl = [Cylinder((d_ + r) * math.cos(a), (d_ + r) * math.sin(a), r, 1.0) for a, d_, r in cyls]
    models = [_model(st0, c) for c in cyl]
    res = apply_barrier(v, models, D_SAFE, GAMMA)
    dt = 1e-5
    st1 = world.integrate(st0, res.v, omega, 0.0, dt)
    for c in cyl:
        d0, d1 = _distance(st0, c), _distance(st1, c)
        rate = (d1 - d0) / dt
        assert rate >= -GAMMA * max(d0 - D_SAFE, 0.0) - 1e-3, (rate, d0)     # inside d_s: no closer
    lo, hi = v_bounds(models, D_SAFE, GAMMA)
    assert lo <= 0.0 <= hi                    # standing still always meets every constraint
    if lo <= v <= hi:
        assert res.v == v and not res.active
    else:
        assert res.active and res.v in (lo, hi)


def test_barrier_is_inactive_far_from_obstacles_and_when_passing_tangentially():
    far = [ObstacleModel(0.69, math.pi, 0.3)]           # dead ahead, near d+: v ≤ γ·0.33 = 0.66
    assert not apply_barrier(0.5, far, D_SAFE, GAMMA).active
    side = [ObstacleModel(0.37, math.pi / 2, 0.3)]      # beside the base: v does not change d
    assert not apply_barrier(0.5, side, D_SAFE, GAMMA).active
    ahead = [ObstacleModel(0.41, math.pi, 0.3)]         # ahead, 5 cm outside d_s: v ≤ γ·0.05
    r = apply_barrier(0.3, ahead, D_SAFE, GAMMA)
    assert r.active and math.isclose(r.v, GAMMA * 0.05)
    assert not apply_barrier(-0.3, ahead, D_SAFE, GAMMA).active     # backing away is never limited
    both = [ObstacleModel(0.40, math.pi, 0.3), ObstacleModel(0.30, 0.0, 0.3)]   # ahead, and behind inside d_s
    r = apply_barrier(0.3, both, D_SAFE, GAMMA)
    assert r.v_lo == 0.0 and math.isclose(r.v_hi, GAMMA * 0.04) and math.isclose(r.v, GAMMA * 0.04)
    inside = [ObstacleModel(0.30, math.pi, 0.3)]        # a start inside d_s: no closer, not pushed out
    assert apply_barrier(0.3, inside, D_SAFE, GAMMA).v == 0.0 and not apply_barrier(-0.2, inside, D_SAFE, GAMMA).active
    crossed = [ObstacleModel(0.40, math.pi, 0.3), ObstacleModel(0.40, 0.0, 0.3)]    # ahead and behind
    assert math.isclose(apply_barrier(0.3, crossed, D_SAFE, GAMMA).v, GAMMA * 0.04)
    assert math.isclose(apply_barrier(-0.3, crossed, D_SAFE, GAMMA).v, -GAMMA * 0.04)


_SC = load_scenario(SCENARIO_DIR / "nominal.yaml")


@st.composite
def _clutter_inputs(draw):
    """The controller's input with the target seen near s* and 1-4 obstacles around M."""
    Xs, Ys, zs = _SC.s_star()
    jitter = draw(st.floats(-0.2, 0.2))
    obstacles = tuple(sorted((ObstacleModel(draw(st.floats(0.31, 0.7)), draw(st.floats(-math.pi, math.pi)),
                                            draw(st.floats(0.05, 0.8)))
                              for _ in range(draw(st.integers(1, 4)))), key=lambda o: o.d_av))
    return ControlInput(draw(st.floats(0, 100)), np.asarray(Xs) + jitter, np.asarray(Ys) - jitter, np.asarray(zs) * 1.5,
                        draw(st.floats(-1.0, 1.0)), draw(st.floats(0, 20)), None, obstacles[0], obstacles)


@settings(max_examples=200, deadline=None)
@given(st.lists(_clutter_inputs(), min_size=1, max_size=8))
def test_every_controller_command_meets_the_barrier(seq):
    """Controller.step as a whole (eq. 18, the re-solved law, the saturation and the
    re-clip after it): every command's v meets every obstacle's constraint, within
    the velocity limits; μ_ob is 1 whenever the closest obstacle is inside ξ−, and
    the output's d_av is the closest one's."""
    ctrl = make_controller(_SC)
    p, lim = _SC.control, _SC.robot.limits
    for inp in seq:
        out = ctrl.step(inp)
        v = float(out.command[0])
        assert abs(v) <= lim.v_max + 1e-12 and abs(out.command[1]) <= lim.omega_max + 1e-12
        for o in inp.obstacles:
            assert v * math.cos(o.normal_angle) >= -p.barrier_gamma * max(o.d_av - p.d_safe, 0.0) - 1e-9, (v, o)
        if not out.lost:
            assert out.d_av == inp.obstacles[0].d_av
            if inp.obstacles[0].d_av < p.d_minus:
                assert out.mu_ob == 1.0


def _check_start_gap(tmp_path, sonar: dict, cases, words: str) -> None:
    """nominal.yaml with one cylinder beside M (the wheel side) at each d_av of
    ``cases`` ((d_av, in scope)); one out of scope is refused naming obstacles[0],
    its distance and ``words``."""
    import pytest
    import yaml

    from harness.config import ConfigError
    doc = yaml.safe_load((SCENARIO_DIR / "nominal.yaml").read_text())
    doc.update(robot=str(SCENARIO_DIR.parent / "robot.yaml"), control=str(SCENARIO_DIR.parent / "controller.yaml"),
               sensors={"sonar": sonar})
    sx, sy = doc["start"]["x"], doc["start"]["y"]
    for d_av, ok in cases:
        doc["obstacles"] = [{"x": sx, "y": sy + d_av + 0.2, "radius": 0.2, "height": 0.5}]
        (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
        if ok:
            load_scenario(tmp_path / "s.yaml")
            continue
        with pytest.raises(ConfigError) as e:
            load_scenario(tmp_path / "s.yaml")
        assert e.value.key == "obstacles[0]" and f"{d_av:.3f} m from M" in e.value.reason and words in e.value.reason


def test_a_start_too_close_to_turn_is_out_of_scope(tmp_path):
    """A start with M closer to a cylinder than the footprint's reach plus 5 cm
    (0.31 m) could not turn on the spot without touching it: rejected with the
    obstacle's key and the numbers, even where the body itself is clear (exact
    obstacles: the ring's blind zone reaches farther, below)."""
    _check_start_gap(tmp_path, {"model": "exact"}, ((0.29, False), (0.33, True)), "turn on the spot")


def test_a_start_with_an_obstacle_the_ring_cannot_hear_is_out_of_scope(tmp_path):
    """With the sonar ring, an obstacle nearer M than the sensors' distance (0.20 m)
    plus the blanking range (0.15 m) and 5 cm gives no echo at the start: rejected,
    naming it; just beyond, it is in scope."""
    _check_start_gap(tmp_path, {"model": "ring"}, ((0.39, False), (0.41, True)), "cannot hear")


def test_discrete_steps_never_cross_the_safety_distance():
    """Driving straight at a cylinder with the barrier applied once per period (the
    command held over T_s, as the loop does): d approaches d_s and never crosses it."""
    st_ = world.RobotState(0.0, 0.0, 0.0, 0.0)
    c = Cylinder(1.5, 0.0, 0.3, 1.0)
    d = []
    for _ in range(200):
        v = apply_barrier(0.5, [_model(st_, c)], D_SAFE, GAMMA).v
        st_ = world.integrate(st_, v, 0.0, 0.0, TS)
        d.append(_distance(st_, c))
    assert min(d) >= D_SAFE and d[-1] < D_SAFE + 0.01


def test_supervisor_holds_mu_ob_at_one_inside_xi_minus():
    """The traced rendered collision: one outlier reading (−0.58 m) raised AVOID with
    the leaving condition already true. μ_ob must be 1 at every d_av < d− after it,
    and the leaving ramp starts no lower than d−."""
    sup = Supervisor(40, 60, 75, 0.45, 0.55, 0.70)
    assert sup.mu_ob(0.64, True) == 0.0
    assert sup.mu_ob(-0.58, True) == 1.0
    assert sup.state.LEAVE and sup.state.d_s == 0.45
    for d in (0.53, 0.31, 0.20, 0.44):
        assert sup.mu_ob(d, True) == (1.0 if d < 0.45 else (d - 0.70) / (0.45 - 0.70)), d
    assert sup.mu_ob(0.60, True) == (0.60 - 0.70) / (0.45 - 0.70)


def test_leaving_latched_on_xi0_still_vanishes_on_xi_plus():
    """LEAVE latched with the base on ξ0 itself (d_av = d0 = 0.55 m, the case of a robot
    that follows a group's envelope when its camera lines up with its heading): the
    paper's ramp would start at d_s = d0, μ_ob = 1 there, and q̇_ob, holding the base on
    ξ0, would keep it there for ever. The foot lies 0.02 m below ξ0 (a fifth of d0 − d−),
    so μ_ob on ξ0 is below 1 and falls to 0 on ξ+; a latch lower down keeps its own foot
    (the paper mission latches at 0.446 m: d_s = d− = 0.45 m, as before)."""
    sup = Supervisor(40, 60, 75, 0.45, 0.55, 0.70)
    sup.mu_ob(0.44, False)                            # AVOID
    assert sup.mu_ob(0.55, True) == 1.0 and sup.state.LEAVE
    assert sup.state.d_s == pytest.approx(0.53)
    assert sup.mu_ob(0.55, True) == pytest.approx((0.55 - 0.70) / (0.53 - 0.70))      # 0.88 < 1
    assert sup.mu_ob(0.62, True) == pytest.approx((0.62 - 0.70) / (0.53 - 0.70))
    assert sup.mu_ob(0.70, True) == 0.0 and not sup.state.LEAVE
    sup.reset()
    sup.mu_ob(0.44, False)
    sup.mu_ob(0.446, True)
    assert sup.state.d_s == 0.45


def test_a_robot_following_a_pair_of_obstacles_leaves_them_for_the_target():
    """Campaign ``clutter`` seed 0 #1383 (kinematic, ``occlusion: both``): two cylinders
    with a 0.67 m gap, narrower than the barrier allows M (2 × 0.36 m). The robot turns
    back from the gap, goes round the lower one, and its leaving condition holds while
    it is on ξ0 (d_av = 0.550 m at t = 36 s). With the ramp's foot at d0 it followed
    the pair's envelope until the full-circle rule ended it as ``blocked`` at 74 s;
    now it leaves and converges, with the body clear."""
    base = load_scenario(SCENARIO_DIR / "nominal.yaml")
    sc = dataclasses.replace(
        base, name="clutter-s0-01383", seed=1581529934, duration=120.0,
        control=dataclasses.replace(base.control, clutter="barrier", occlusion="both"),
        target=dataclasses.replace(base.target, position=(6.97245577739125, 0.6038282166211548, 0.7),
                                   yaw=-2.8953851410963267),
        start=dataclasses.replace(base.start, x=0.0, y=0.5351071911773311, theta=0.4144209283646849,
                                  pan=-0.45047531755201886),
        obstacles=[CylinderCfg(4.515739734199891, -0.4099989124440855, 0.23572544414429544, 1.5),
                   CylinderCfg(4.666805571902862, 0.8428275627479069, 0.3544813838514875, 0.4)])
    s = simulate(sc, "kinematic").summary
    assert s["success"] and s["stopped_by"] == "converged", s
    assert not s["collision"] and s["min_clearance_m"] > 0.05


def test_an_avoidance_slowed_by_the_blend_does_not_wind_its_reference_up():
    """Campaign ``isolated`` seed 0 #418 (kinematic, the ring): one cylinder, passed on
    ξ0; near the goal the visual servoing asks the base back (v < 0) while μ_ob ramps
    down, so the base crawls. The paper's reference l_ref = v_r t kept running ahead
    of l, and q̇_ob's v with it (1.03 m/s, past v_max), which drove the base round the
    cylinder again until the full-circle rule ended the run as ``blocked``. With
    l_ref at most v_r/λ_ob ahead of l, eq. 16's v stays within v_r wherever μ_ob > 0
    (the trace, against v_r), and the run succeeds (within success_px at 120 s)."""
    from harness.campaign import draw_scenario, load_family, resolve_family

    fam, base = load_family(resolve_family("isolated"))
    sc = draw_scenario(fam, base, 0, 418).scenario
    res = simulate(sc, "kinematic", trace=True)
    rows = res.trace.rows()
    col = {c: i for i, c in enumerate(TRACE_COLUMNS)}
    ob_v = [float(r[col["ob_v"]]) for r in rows if float(r[col["mu_ob"]]) > 0.0]
    assert len(ob_v) > 50
    # the case in question: periods where eq. 16 acts on a base going well below v_r
    slowed = [r for r in rows if float(r[col["mu_ob"]]) > 0.0 and float(r[col["v"]]) < 0.5 * sc.control.v_r]
    assert len(slowed) >= 10, len(slowed)
    assert max(ob_v) <= sc.control.v_r + 1e-9, max(ob_v)
    s = res.summary
    assert s["success"] and s["stopped_by"] != "blocked", s
    assert not s["collision"]


def _exact(sc):
    return dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, sonar=dataclasses.replace(
        sc.sensors.sonar, model="exact")))


def _paper_like(name: str, clutter: str):
    sc = load_scenario(SCENARIO_DIR / f"{name}.yaml")
    return dataclasses.replace(sc, control=dataclasses.replace(sc.control, clutter=clutter))


def test_paper_traces_are_the_same_with_the_extension_on_and_off():
    """Where the paper's assumption holds the behaviour stays the paper's: every
    shipped mission's trace.csv is identical with ``clutter: barrier`` and
    ``clutter: paper`` (the barrier never binds), on exact sensors."""
    for name in ("paper", "nominal", "obstacle_only", "occlusion_only"):
        rows = {}
        for mode in ("paper", "barrier"):
            r = simulate(_paper_like(name, mode), "kinematic", trace=True)
            rows[mode] = r.trace.rows()
        assert rows["paper"] == rows["barrier"], name
        assert all(row[BARRIER] == "0" for row in rows["barrier"]), name


BARRIER = TRACE_COLUMNS.index("barrier")


def _ring(cx: float, cy: float, radius: float, n: int, rho: float, height: float) -> list[CylinderCfg]:
    return [CylinderCfg(cx + radius * math.cos(2 * math.pi * k / n), cy + radius * math.sin(2 * math.pi * k / n),
                        rho, height) for k in range(n)]


@pytest.mark.pybullet
@pytest.mark.slow
def test_paper_mission_trace_is_the_same_with_the_extension_on_and_off_in_pybullet():
    """The same on PyBullet, with exact and with rendered sensors (camera, ArUco,
    sonar ring and its tracker): the barrier never binds on the paper mission."""
    for sensors in ("geometric", "rendered"):
        rows = {mode: simulate(_paper_like("paper", mode), "pybullet", {"sensors": sensors}, trace=True).trace.rows()
                for mode in ("paper", "barrier")}
        assert rows["paper"] == rows["barrier"], sensors
        assert len(rows["paper"]) > 300 and all(row[BARRIER] == "0" for row in rows["barrier"]), sensors


@pytest.mark.pybullet
@pytest.mark.slow
def test_a_robot_ringed_in_ends_blocked_without_collision():
    """A ring of low cylinders around the start with gaps of 5 cm (the footprint is
    0.52 m wide): the target, seen over them, cannot be reached. The paper's law
    alone fails; with the barrier the robot never enters ξ−, and the run ends as
    ``blocked`` (it circles the ring's inside) well before the duration."""
    # the barrier under test, on each obstacle's exact model (the sonar ring's own
    # campaigns are the clutter families)
    base = _exact(_paper_like("nominal", "barrier"))
    ring = _ring(base.start.x, base.start.y, 1.0, 14, 0.2, 0.3)
    out = {}
    for mode in ("paper", "barrier"):
        sc = dataclasses.replace(_exact(_paper_like("nominal", mode)), obstacles=ring, duration=90.0)
        out[mode] = simulate(sc, "kinematic").summary
    b = out["barrier"]
    assert b["stopped_by"] == "blocked" and not b["collision"] and b["min_clearance_m"] > 0.05, b
    assert b["sim_time_s"] < 80.0
    assert not out["paper"]["success"]
    # the same on every other backend: PyBullet (exact and rendered sensors) and the
    # HIL loop over a CAN bus (python-can's virtual bus, the motor node in a thread)
    sc = dataclasses.replace(base, obstacles=ring, duration=90.0)
    for driver, opts in (("pybullet", {"sensors": "geometric"}), ("pybullet", {"sensors": "rendered"}),
                         ("hil", {"interface": "virtual", "channel": "ring", "world": "kinematic",
                                  "motor_node": "thread"})):
        s = simulate(sc, driver, opts).summary
        assert s["stopped_by"] == "blocked" and not s["collision"] and s["min_clearance_m"] > 0.05, (driver, opts, s)


def test_a_d_safe_inside_the_footprint_is_a_configuration_error(tmp_path):
    """d_safe must keep the footprint (reach 0.26 m from M, from the URDF) clear: a
    barrier at 0.28 m is refused, naming the file and key; the paper's law alone
    (clutter: paper) does not use it."""
    import pytest
    import yaml

    from harness.config import ConfigError
    ctrl = yaml.safe_load((SCENARIO_DIR.parent / "controller.yaml").read_text())
    cases = (("barrier", {"d_safe": 0.28, "d_safe_echo": 0.28}, "d_safe"),
             ("barrier", {"d_safe_echo": 0.28}, "d_safe_echo"),
             ("paper", {"d_safe": 0.28, "d_safe_echo": 0.28}, None))
    for clutter, bad, key in cases:
        (tmp_path / "controller.yaml").write_text(yaml.safe_dump({**ctrl, **bad, "clutter": clutter}))
        sc = yaml.safe_load((SCENARIO_DIR / "nominal.yaml").read_text())
        sc.update(robot=str(SCENARIO_DIR.parent / "robot.yaml"), control="controller.yaml")
        (tmp_path / "s.yaml").write_text(yaml.safe_dump(sc))
        if key is not None:
            with pytest.raises(ConfigError) as e:
                load_scenario(tmp_path / "s.yaml")
            assert str(tmp_path / "controller.yaml") in str(e.value) and e.value.key == key \
                and "0.26" in str(e.value), str(e.value)
        else:
            load_scenario(tmp_path / "s.yaml")


@pytest.mark.pybullet
def test_a_far_target_is_detected_in_the_rendered_image():
    """Item 5, detection range: the shipped 0.30 m marker 8.5 m away (18 px, 3 px a
    cell) was found in 1 of 5 rendered frames, and a campaign run then failed as
    "lost" without an episode. Searched for upsampled ×2 when not found (or last seen
    small), it is found in every frame, its corners within 1 px of the renderer's
    exact projection of the target points."""
    import numpy as np

    import drivers
    from harness.perception import TargetDetector
    sc = load_scenario(SCENARIO_DIR / "nominal.yaml")
    tx, ty, _ = sc.target.position
    with drivers.create("pybullet", sc, sensors="rendered") as d:
        for dist in (8.3, 8.5, 8.6):
            for lat in (-0.6, -0.3, 0.0, 0.3, 0.6):
                x, y = tx - dist, ty + lat
                th = math.atan2(ty - y, tx - x)
                d._place(world.RobotState(x, y, th, th))
                f = TargetDetector(sc.camera, sc.target.size).detect(d.read().image)
                assert f is not None, (dist, lat)
                assert np.abs(f.points_px - d.ground_truth().pixels).max() < 1.0, (dist, lat)


def test_bad_clutter_settings_name_their_key():
    """The extension's keys in controller.yaml: each bad value is refused with its key."""
    import pytest

    from harness.control import ParameterError
    base = dataclasses.asdict(_SC.control)
    for key, value, why in (("clutter", "walls", "must be one of"), ("barrier_gamma", 7.0, "γ·Ts must be < 1"),
                            ("d_safe", 0.45, "inside ξ−"), ("blocked_after_s", 0.0, "must be a finite number > 0"),
                            ("d_safe_echo", 0.40, "must not exceed d_safe")):
        with pytest.raises(ParameterError) as e:
            type(_SC.control)(**{**base, key: value}).check_period(_SC.Ts)
        assert e.value.name == key and why in str(e.value), (key, str(e.value))
