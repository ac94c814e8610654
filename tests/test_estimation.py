"""The feature estimator (harness.control.estimation) against the exact geometry:
the points' projections from the robot's exact pose (harness.world: the unicycle's
exact arc and the hand-eye camera), never the estimator's own model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.control import RobotGeometry
from harness.control.estimation import SCHEMES, FeatureEstimator, integrate, rates
from harness.world import RobotState, camera_pose, integrate as arc, project, target_points

GEOM = RobotGeometry(Dx=0.1, a=0.03, b=0.0)
HEIGHT = 0.7
TARGET = target_points([4.0, 0.6, 0.7], math.pi, 0.3)
ORDER = {"euler": 1, "rk4": 4, "abm": 4, "bdf": 2}


def exact(st: RobotState, points=TARGET) -> np.ndarray:
    """(X, Y, z) of every point, shape (N, 3), from the exact camera pose."""
    C, R = camera_pose(st, GEOM.Dx, GEOM.a, GEOM.b, HEIGHT)
    X, Y, z = project(points, C, R)
    return np.column_stack([X, Y, z])


START = RobotState(0.3, -0.2, 0.25, -0.1)
# an avoidance-like arc: forward while turning right, the pan turning back left
QDOT = np.array([0.25, -0.6, 0.7])


def test_rates_are_the_time_derivative_of_the_exact_projection():
    h = 1e-5
    ahead = exact(arc(START, *QDOT, h))
    behind = exact(arc(START, *QDOT, -h))
    fd = (ahead - behind) / (2 * h)
    d, dphi = rates(exact(START), START.phi, QDOT, GEOM)
    np.testing.assert_allclose(d, fd, rtol=1e-6, atol=1e-8)
    assert dphi == QDOT[2]


@pytest.mark.parametrize("scheme", SCHEMES)
def test_each_scheme_converges_with_its_order(scheme):
    """Halving the step divides the error after T by about 2^p (the multistep schemes
    start as the estimator does: RK4 for ABM, implicit Euler for BDF)."""
    T = 1.5
    truth = exact(arc(START, *QDOT, T))
    errs = []
    for n in (6, 12, 24, 48):
        P, phi = integrate(scheme, exact(START), START.phi, QDOT, T, n, GEOM)
        assert phi == pytest.approx(START.phi + QDOT[2] * T, abs=1e-12)
        errs.append(float(np.max(np.abs(P - truth))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    p = ORDER[scheme]
    assert np.all(np.abs(orders[1:] - p) < 0.35), (errs, orders)
    assert errs[-1] < (5e-3 if p == 1 else 1e-4)


def _recorded():
    """A recorded trajectory: 40 periods of a varying applied command (as the
    controller sends it, piecewise constant), the exact poses after each."""
    rng = np.random.default_rng(3)
    st, states, cmds = START.copy(), [START.copy()], []
    q = np.array([0.2, 0.0, 0.0])
    for _ in range(40):
        q = np.clip(q + rng.normal(0, [0.02, 0.1, 0.1]), [-0.3, -1, -1], [0.3, 1, 1])
        cmds.append(q.copy())
        st = arc(st, *q, 0.15)
        states.append(st.copy())
    return states, cmds


@pytest.mark.parametrize("scheme", SCHEMES)
def test_hidden_points_follow_the_exact_projection_along_a_recorded_trajectory(scheme):
    """Points 1 and 2 hidden from period 10 on: they are estimated and stay close to
    the exact projection (f = 500: RK4 within 0.05 px after 3 s, the others within a
    few px); points 0 and 3 stay measured, exactly."""
    states, cmds = _recorded()
    est = FeatureEstimator(scheme, GEOM, 0.15)
    hide = np.array([False, True, True, False])
    worst = 0.0
    for k, st in enumerate(states[:31]):
        P = exact(st)
        if k >= 10:
            P[hide] = np.nan
        out = est.update(0.15 * k, P[:, 0], P[:, 1], P[:, 2], st.phi, cmds[k - 1] if k else np.zeros(3))
        truth = exact(st)
        assert np.array_equal(out.estimated, hide & (k >= 10))
        np.testing.assert_array_equal(np.column_stack([out.X, out.Y, out.z])[~out.estimated],
                                      truth[~out.estimated])
        if k >= 10:
            assert out.age[1] == pytest.approx(0.15 * (k - 9)) and out.age[0] == 0.0
            worst = max(worst, 500 * float(np.max(np.abs(np.column_stack([out.X, out.Y])[hide] - truth[hide, :2]))))
    # measured: euler 12.6, rk4 < 1e-3, abm 9.5, bdf 42.0 px (the random commands jump every period)
    assert worst < {"euler": 20.0, "rk4": 0.05, "abm": 15.0, "bdf": 60.0}[scheme]


@pytest.fixture(scope="module")
def paper_trace():
    from harness.run import simulate
    from harness.scenario import SCENARIO_DIR, load_scenario

    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    return sc, simulate(sc, "kinematic", trace=True).trace.rows()


def test_the_estimate_along_the_paper_mission_against_its_true_poses(paper_trace):
    """The whole target hidden from every 5th period of the recorded kinematic paper
    mission: the estimate scored against the projection from the trace's true poses.
    The kinematic world applies each command exactly over the period, so RK4's error
    is its truncation error alone; Euler's grows with the age."""
    from harness.tools.estimation_bench import hidden_errors

    sc, rows = paper_trace
    errs = hidden_errors(sc, rows)
    assert errs["rk4"][5.0].size >= 40
    assert float(np.max(errs["rk4"][5.0])) < 0.01
    eu = errs["euler"]
    assert np.median(eu[0.5]) < np.median(eu[2.0]) < np.median(eu[5.0]) < 3.0
    for scheme in ("abm", "bdf"):
        assert float(np.median(errs[scheme][2.0])) < 1.5, scheme


def test_a_point_seen_again_is_re_anchored_and_its_jump_reported():
    """Hidden for 3 periods under a wrong command (the estimate drifts), then seen
    again: the point is the measurement, its age 0, and ``prior`` is where the
    estimate had got to (what a twin estimator still blind gives)."""
    states, cmds = _recorded()
    hidden = np.full((4, 3), np.nan)
    wrong = [c + np.array([0.0, 0.5, 0.0]) for c in cmds]
    seen, blind = FeatureEstimator("rk4", GEOM, 0.15), FeatureEstimator("rk4", GEOM, 0.15)
    for est in (seen, blind):
        est.update(0.0, *exact(states[0]).T, states[0].phi, np.zeros(3))
        for k in (1, 2, 3):
            est.update(0.15 * k, *hidden.T, states[k].phi, wrong[k - 1])
    P4 = exact(states[4])
    out = seen.update(0.60, *P4.T, states[4].phi, wrong[3])
    drifted = blind.update(0.60, *hidden.T, states[4].phi, wrong[3])
    assert not out.estimated.any() and np.all(out.age == 0.0) and drifted.estimated.all()
    np.testing.assert_array_equal(np.column_stack([out.X, out.Y, out.z]), P4)
    np.testing.assert_array_equal(out.prior, np.column_stack([drifted.X, drifted.Y]))
    assert np.all(500 * np.hypot(*(out.prior - P4[:, :2]).T) > 20.0)    # the drift is what is reported
    again = seen.update(0.75, *exact(states[5]).T, states[5].phi, cmds[4])
    assert np.all(np.isnan(again.prior))              # measured last period too: nothing re-anchored


def test_a_point_never_seen_has_no_estimate():
    est = FeatureEstimator("abm", GEOM, 0.15)
    P = exact(START)
    P[2] = np.nan
    out = est.update(0.0, *P.T, START.phi, np.zeros(3))
    assert np.isnan(out.X[2]) and not out.estimated[2] and out.age[2] == math.inf
    out = est.update(0.15, *P.T, START.phi, np.zeros(3))
    assert np.isnan(out.X[2]) and np.isfinite(out.X[[0, 1, 3]]).all()


def test_an_unknown_scheme_is_refused():
    with pytest.raises(ValueError, match="unknown scheme 'ab2'"):
        FeatureEstimator("ab2", GEOM, 0.15)


def test_bdf_newton_jacobian_is_the_rates_derivative():
    from harness.control.estimation import _jacobian

    P = exact(START)
    J = _jacobian(P, START.phi, QDOT, GEOM)
    h = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        fd = (rates(P + d, START.phi, QDOT, GEOM)[0] - rates(P - d, START.phi, QDOT, GEOM)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("scheme", ["abm", "bdf"])
def test_an_irregular_period_voids_the_multistep_past(scheme):
    """All points hidden, one period twice as long in the middle (a missed tick):
    after it the multistep past restarts (RK4 for ABM, implicit Euler for BDF) rather
    than take the long step for one period. Measured: ABM 6e-6 px (0.035 px with the
    past kept across the gap), BDF 0.68 px (its implicit-Euler restart)."""
    q = np.array([0.2, 0.4, -0.5])
    states = [START.copy()]
    for dt in [0.15] * 4 + [0.30] + [0.15] * 3:
        states.append(arc(states[-1], *q, dt))
    times = np.cumsum([0.0] + [0.15] * 4 + [0.30] + [0.15] * 3)
    est = FeatureEstimator(scheme, GEOM, 0.15)
    for k, (t, st) in enumerate(zip(times, states)):
        P = exact(st) if k < 3 else np.full((4, 3), np.nan)
        out = est.update(t, *P.T, st.phi, q if k else np.zeros(3))
    err = 500 * np.max(np.abs(np.column_stack([out.X, out.Y]) - exact(states[-1])[:, :2]))
    assert err < {"abm": 0.005, "bdf": 1.0}[scheme], err


def test_a_too_short_max_age_is_refused():
    from harness.control import ControlParams, ParameterError

    p = ControlParams(0.3, 0.3, 0.8, 0.02, 0.1, 0.5, 0.2, 40.0, 60.0, 75.0, 0.45, 0.55, 0.70, occlusion="both",
                      max_estimate_age_s=0.1)
    with pytest.raises(ParameterError, match="max_estimate_age_s"):
        p.check_period(0.15)
