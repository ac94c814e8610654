"""Hidden points, each against independent evidence: one definition of a
hidden point on every backend (the rendered detector's detections on real frames
are the reference), the exact segment test against the scalar one, the board-
geometry estimate of a point never seen against its exact projection
(``harness.world.project``), and starts with points never seen: servoing on the
estimate, rejected by the scope check, or ended at once (``target_unseen``)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

import drivers
from harness import board, world
from harness.config import ConfigError
from harness.control import ControlInput
from harness.control.estimation import board_model, place_from_board
from harness.perception import Perception
from harness.run import make_controller, simulate
from harness.scenario import SCENARIO_DIR, CylinderCfg, StartCfg, check_scope, load_scenario
from harness.trace import TRACE_COLUMNS

COL = {c: i for i, c in enumerate(TRACE_COLUMNS)}


@pytest.fixture(scope="module")
def nominal():
    return load_scenario(SCENARIO_DIR / "nominal.yaml")


def _camera(sc, st):
    r = sc.robot
    return world.camera_pose(st, r.Dx, r.a, r.b, r.camera_height)


# -- one definition -------------------------------------------------------------------------

def _hidden(features) -> np.ndarray:
    return np.ones(4, bool) if features is None else np.isnan(features.points_px).any(axis=1)


def _replay(sc, states, backend: str) -> np.ndarray:
    """(periods, 4): each point's hidden flag with the robot put at each state in turn."""
    out = []
    if backend == "kinematic":
        with drivers.create("kinematic", sc) as d:
            for st in states:
                d.st = st
                out.append(_hidden(d.read().features))
        return np.array(out)
    with drivers.create("pybullet", sc, sensors=backend) as d:
        perceive = Perception.for_run(sc, d) if backend == "rendered" else None
        for st in states:
            d._place(st)
            obs = d.read()
            if perceive is not None:
                obs, _ = perceive(obs)            # ArUco on the rendered frame
            out.append(_hidden(obs.features))
    return np.array(out)


def _posts_states():
    """Periods 150-195 of the shipped posts mission (occlusion both) on kinematic: the
    board goes behind a post marker by marker, wholly, and out again."""
    sc = load_scenario(SCENARIO_DIR / "posts.yaml")
    rows = simulate(sc, "kinematic", trace=True).trace.rows()[150:196]
    return sc, [world.RobotState(float(r[COL["x"]]), float(r[COL["y"]]), float(r[COL["theta"]]),
                                 float(r[COL["theta_pl"]]) - float(r[COL["theta"]])) for r in rows]


def _pan_states(nominal):
    """A pan sweep from 2.5 m: the board leaves the image's side column by column."""
    sc = dataclasses.replace(nominal, obstacles=[])
    return sc, [world.RobotState(3.5, 0.0, 0.0, phi) for phi in np.linspace(0.0, 0.75, 40)]


@pytest.mark.pybullet
@pytest.mark.parametrize("layout", ["posts", "pan"])
def test_every_backend_hides_the_same_points_period_by_period(nominal, layout):
    sc, states = _posts_states() if layout == "posts" else _pan_states(nominal)
    flags = {b: _replay(sc, states, b) for b in ("kinematic", "geometric", "rendered")}
    # the layout does reach the cases in question: some points hidden, some seen
    partial = flags["rendered"].any(axis=1) & ~flags["rendered"].all(axis=1)
    assert partial.sum() >= 3 and (~flags["rendered"]).all(axis=1).sum() >= 3
    # and periods where a point's own ray is clear but its marker is cut (the single-ray
    # definition disagreed with the detector there)
    single = []
    for st in states:
        C, R = _camera(sc, st)
        v = world.observe_target(sc.points, C, R, sc.cylinders, sc.camera)
        single.append(v.occluded | ~v.in_image)
    assert (np.array(single) != flags["rendered"]).any()
    # the probe grid resolves a cut to one column of probes (a cell, 1/PROBES of a
    # marker): where no more than that column is cut, the detector may still decode the
    # marker, and the test asks nothing; such periods stay a few
    marginal = np.array([_cut_one_column(sc, st) for st in states])
    assert marginal.sum() <= len(states) // 8, marginal.sum()
    for b in ("kinematic", "geometric"):
        np.testing.assert_array_equal(flags[b][~marginal], flags["rendered"][~marginal])


def _cut_one_column(sc, st) -> bool:
    """Some marker of the board cut by at most one column of its probe grid."""
    C, R = _camera(sc, st)
    marks = board.markers(sc.target.position, sc.target.yaw, sc.target.size)
    cut = world.segments_hidden(C, marks.flat, world.cylinder_table(sc.cylinders)).reshape(4, -1).mean(axis=1)
    return bool(((cut > 0) & (cut <= 1.0 / board.PROBES + 1e-9)).any())


def test_segments_hidden_is_the_scalar_segment_test():
    """Every segment against every cylinder in one pass gives what
    ``segment_hits_cylinder`` gives one by one (tall, low, near and far cylinders,
    segments rising and falling, some ending inside a circle)."""
    rng = np.random.default_rng(29)
    cyl = [world.Cylinder(float(x), float(y), float(r), float(h))
           for x, y, r, h in zip(rng.uniform(1, 5, 6), rng.uniform(-1, 1, 6), rng.uniform(0.05, 0.5, 6),
                                 rng.uniform(0.2, 1.5, 6))]
    C = np.array([0.0, 0.0, 0.6])
    pts = np.column_stack([rng.uniform(0.5, 6, 2000), rng.uniform(-1.5, 1.5, 2000), rng.uniform(0.0, 1.2, 2000)])
    got = world.segments_hidden(C, pts, world.cylinder_table(cyl))
    want = np.array([any(world.segment_hits_cylinder(C, p, c) for c in cyl) for p in pts])
    np.testing.assert_array_equal(got, want)
    assert 100 < want.sum() < 1900
    assert not world.segments_hidden(C, pts, world.cylinder_table([])).any()


# -- the board-geometry estimate -----------------------------------------------------------

def _exact(sc, st):
    C, R = _camera(sc, st)
    return np.column_stack(world.project(sc.points, C, R))


def _desired_board(sc):
    return board_model(*sc.s_star())


# hidden sets the seen points can place the board from: a row, a diagonal, three
PLACEABLE = [{0}, {3}, {0, 1}, {2, 3}, {0, 2}, {1, 3}]


@pytest.mark.parametrize("hidden", PLACEABLE, ids=str)
def test_the_board_estimate_is_the_exact_projection(nominal, hidden):
    """From random camera poses in front of the board, the points not seen placed from
    the seen ones and the desired view's geometry equal their exact projections."""
    rng = np.random.default_rng(7)
    model = _desired_board(nominal)
    seen = np.array([i not in hidden for i in range(4)])
    worst = 0.0
    for _ in range(50):
        st = world.RobotState(rng.uniform(0, 4.5), rng.uniform(-1.5, 1.5), rng.uniform(-0.6, 0.6),
                              rng.uniform(-0.4, 0.4))
        P = _exact(nominal, st)
        meas = np.where(seen[:, None], P, np.nan)
        Q = place_from_board(meas, seen, model)
        worst = max(worst, float(np.max(np.abs(Q - P))))
    assert worst < 1e-9          # X, Y (normalised) and z (m): rounding only


@pytest.mark.parametrize("hidden", [{0, 3}, {1, 2}, {0, 1, 2}, {0, 1, 2, 3}], ids=str)
def test_the_board_cannot_be_placed_from_one_vertical_line(nominal, hidden):
    """A column of the board alone (or one point, or none) leaves its turn about x_C free."""
    seen = np.array([i not in hidden for i in range(4)])
    P = _exact(nominal, nominal.start_state())
    assert place_from_board(np.where(seen[:, None], P, np.nan), seen, _desired_board(nominal)) is None


def test_the_controller_servos_on_the_estimate_of_a_point_never_seen(nominal):
    """Point 3 hidden from the first period: the controller's features are the seen
    three and point 3's exact projection; its age is 0 (placed this period)."""
    ctl = make_controller(nominal)
    st = nominal.start_state()
    P = _exact(nominal, st)
    X, Y, z = (np.where(np.arange(4) == 3, np.nan, P[:, k]) for k in range(3))
    out = ctl.step(ControlInput(0.0, X, Y, z, st.phi, 0.0, heading=0.0))
    assert not out.lost and not out.target_unseen and np.any(out.command != 0)
    np.testing.assert_array_equal(out.estimated, [False, False, False, True])
    np.testing.assert_allclose(out.X_used, P[:, 0], atol=1e-12)
    np.testing.assert_allclose(out.Y_used, P[:, 1], atol=1e-12)
    assert out.age_s[3] == 0.0 and out.visible == 3


# -- starts with a point never seen ------------------------------------------------------------

def _low_cylinder_at_marker(sc, i: int, t: float = 0.5, radius: float = 0.04):
    """A low cylinder on the sight line from the start camera to the bottom row of
    marker i, a fraction t of the way: it cuts the marker's lower edge, and the ray to
    point i passes above it."""
    C, _ = _camera(sc, sc.start_state())
    m = board.markers(sc.target.position, sc.target.yaw, sc.target.size)
    probe = m.probes[i, board.PROBES * (board.PROBES - 1) + board.PROBES // 2]      # bottom row, middle
    at = C + t * (probe - C)
    over = C[2] + t * (sc.points[i, 2] - C[2])          # the ray to the point, there
    return CylinderCfg(float(at[0]), float(at[1]), radius, float(0.5 * (at[2] + over)))


def _start_hidden(nominal, markers=(3,), occlusion="both"):
    # the estimate under test, on the obstacle's exact model: a 4 cm post straight
    # ahead falls between the ring's cones within 0.5 m of M
    sc = dataclasses.replace(nominal, start=StartCfg(0.0, 0.0, 0.0, 0.0),
                             sensors=dataclasses.replace(nominal.sensors, sonar=dataclasses.replace(
                                 nominal.sensors.sonar, model="exact")))
    sc = dataclasses.replace(sc, obstacles=[_low_cylinder_at_marker(sc, i) for i in markers],
                             control=dataclasses.replace(sc.control, occlusion=occlusion))
    C, R = _camera(sc, sc.start_state())
    view = world.observe_target(sc.points, C, R, sc.cylinders, sc.camera,
                                board.markers(sc.target.position, sc.target.yaw, sc.target.size))
    np.testing.assert_array_equal(view.occluded, [i in markers for i in range(4)])
    assert view.in_image.all()
    # the points themselves are in sight: only their markers are cut
    assert not world.observe_target(sc.points, C, R, sc.cylinders, sc.camera).occluded.any()
    return sc


def test_a_start_with_a_marker_partly_hidden_is_out_of_scope(nominal):
    sc = _start_hidden(nominal)
    with pytest.raises(ConfigError, match=r"occluded at the start \(the markers of points 3 partly hidden"):
        check_scope(sc)


@pytest.mark.parametrize("driver,opts", [("kinematic", {}),
                                         pytest.param("pybullet", {"sensors": "geometric"}, marks=pytest.mark.pybullet)])
def test_a_start_with_a_marker_partly_hidden_servos_on_the_estimate(nominal, driver, opts):
    """A start with a marker partly hidden, run without the scope check: point 3 is
    never measured until its marker clears the cylinder; it is estimated from the
    board meanwhile, and the run converges (a robot that waited for it would send zero
    commands for the whole duration)."""
    sc = _start_hidden(nominal)
    r = simulate(sc, driver, opts, trace=True)
    s = r.summary
    assert s["success"] and s["stopped_by"] == "converged" and not s["collision"], s
    rows = r.trace.rows()
    assert rows[0][COL["est3"]] == "1" and all(rows[0][COL[f"est{i}"]] == "0" for i in range(3))
    assert float(rows[0][COL["v"]]) != 0 or float(rows[0][COL["omega"]]) != 0 or float(rows[0][COL["varpi"]]) != 0
    # the estimate against the true pixels while point 3 was estimated
    est = [k for k, row in enumerate(rows) if row[COL["est3"]] == "1"]
    assert est and est[-1] < len(rows) - 1
    err = max(math.hypot(float(rows[k][COL["u_ctl3"]]) - float(rows[k][COL["u_true3"]]),
                         float(rows[k][COL["v_ctl3"]]) - float(rows[k][COL["v_true3"]])) for k in est)
    # placed from the seen points each period: exact on both (measured 0 px on kinematic,
    # 4e-7 px on PyBullet, whose camera pose comes from the physics)
    assert err < 1e-3, err


@pytest.mark.parametrize("case", ["one column", "one point", "avoid"])
def test_a_start_the_board_cannot_be_placed_from_ends_at_once(nominal, case):
    """Fewer than 2 points seen, or one column of the board alone, or (occlusion avoid,
    the paper's controller) any point hidden at the start: the run ends at its first
    period as target_unseen, with a zero command, instead of standing still until its
    duration."""
    if case == "avoid":
        sc = _start_hidden(nominal, occlusion="avoid")
    else:
        # the pan turned until the board's right column (points 1, 2) leaves the image
        base = dataclasses.replace(nominal, start=StartCfg(3.5, 0.0, 0.0, 0.0), obstacles=[])
        for phi in np.linspace(0.0, 0.8, 161):
            sc = dataclasses.replace(base, start=StartCfg(3.5, 0.0, 0.0, float(phi)))
            C, R = _camera(sc, sc.start_state())
            f = _replay(sc, [sc.start_state()], "kinematic")[0]
            if f.tolist() == [False, True, True, False]:
                break
        else:
            pytest.fail("no pan angle shows the left column alone")
        if case == "one point":
            sc = dataclasses.replace(sc, obstacles=[_low_cylinder_at_marker(sc, 3, t=0.4, radius=0.03)])
            assert _replay(sc, [sc.start_state()], "kinematic")[0].tolist() == [False, True, True, True]
    r = simulate(sc, "kinematic", trace=True)
    assert r.summary["stopped_by"] == "target_unseen" and not r.summary["success"]
    rows = r.trace.rows()
    assert len(rows) == 1 and all(float(rows[0][COL[k]]) == 0.0 for k in ("v", "omega", "varpi"))


def test_a_point_hidden_later_with_avoid_is_not_target_unseen(nominal):
    """The paper's stop on a point lost after it was seen stays as it was (it ends as the
    duration, or lost): target_unseen is for points never seen."""
    ctl = make_controller(dataclasses.replace(nominal, control=dataclasses.replace(nominal.control,
                                                                                   occlusion="avoid")))
    st = nominal.start_state()
    P = _exact(nominal, st)
    ctl.step(ControlInput(0.0, P[:, 0], P[:, 1], P[:, 2], st.phi, 0.0))
    X = P[:, 0].copy()
    X[2] = np.nan
    out = ctl.step(ControlInput(0.15, X, P[:, 1], P[:, 2], st.phi, 0.0))
    assert out.lost and not out.target_unseen and not np.any(out.command)
    fresh = make_controller(dataclasses.replace(nominal, control=dataclasses.replace(nominal.control,
                                                                                     occlusion="avoid")))
    assert fresh.step(ControlInput(0.0, X, P[:, 1], P[:, 2], st.phi, 0.0)).target_unseen


def test_combinations_placeable_are_exactly_those_off_one_column():
    """Which seen sets place the board: two or more points not all in one column."""
    model = board_model([-0.1, -0.1, 0.1, 0.1], [0.1, -0.1, -0.1, 0.1], [2.0, 2.0, 2.0, 2.0])
    P = np.column_stack([model[:, 0] / model[:, 2], model[:, 1] / model[:, 2], model[:, 2]])
    for k in range(5):
        for seen_idx in itertools.combinations(range(4), k):
            seen = np.isin(np.arange(4), seen_idx)
            ok = place_from_board(np.where(seen[:, None], P, np.nan), seen, model) is not None
            assert ok == (k >= 2 and set(seen_idx) not in ({0, 3}, {1, 2})), seen_idx
