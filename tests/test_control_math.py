"""The control laws against independent evidence: finite differences through the
exact kinematic/camera model, algebraic identities, and the paper's tables."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness import world
from harness.control import ControlParams, ParameterError, RobotGeometry, J_red, L_red
from harness.control import laws
from harness.control.geometry import J_red_inv, stack_features
from harness.control.supervisor import Supervisor, blend
from tests.helpers import (GEOM, INTR, POINTS, STATE, camera, fd_jacobian, occluder_of, view)


@pytest.mark.parametrize("phi", np.linspace(-3.0, 3.0, 13))
@pytest.mark.parametrize("Dx,a,b", [(0.1, 0.05, 0.02), (0.3, -0.1, 0.0), (-0.2, 0.0, 0.1)])
def test_det_J_red_is_Dx_and_closed_form_inverse(phi, Dx, a, b):
    g = RobotGeometry(Dx, a, b)
    J = J_red(phi, g)
    assert np.linalg.det(J) == pytest.approx(Dx, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(J_red_inv(phi, g) @ J, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("phi", [-1.2, -0.3, 0.0, 0.7, 2.5])
def test_J_red_matches_camera_velocity_by_finite_differences(phi):
    """T_red = (V_yc, V_zc, Ω_xc) of the hand-eye model (translation (a, b, 0), then
    π/2 about y_P) differentiated numerically, against eq. 2."""
    st = world.RobotState(0.3, -0.2, 0.4, phi)
    C0, R0 = camera(st)

    def screw(s):
        C, R = camera(s)
        # Ω_xc: rotation about x_C (pointing down) is minus the heading of the pan platform
        return np.array([R0[1] @ C, R0[2] @ C, -s.theta_pl])

    np.testing.assert_allclose(fd_jacobian(screw, st), J_red(phi, GEOM), atol=1e-7)


def test_camera_frame_convention():
    st = world.RobotState(0.0, 0.0, 0.0, 0.0)
    _, R = camera(st)
    np.testing.assert_allclose(R[2], [1, 0, 0])   # z_C along the pan direction
    np.testing.assert_allclose(R[1], [0, 1, 0])   # y_C horizontal, to the left
    np.testing.assert_allclose(R[0], [0, 0, -1])  # x_C down


def test_interaction_matrix_matches_feature_motion():
    """ṡ = L_red J_red q̇ (eq. 3-4 with eq. 2), checked against the projected points."""
    v0 = view(STATE)
    fd = fd_jacobian(lambda s: stack_features(view(s).X, view(s).Y))
    np.testing.assert_allclose(fd, L_red(v0.X, v0.Y, v0.z) @ J_red(STATE.phi, GEOM), rtol=1e-6, atol=1e-8)


CYL = world.Cylinder(1.6, 0.42, 0.12, 1.5)
D_PLUS = 75.0 / INTR.fx
D_MIN = 1.0 / INTR.fx


def _og(st, cyl=CYL):
    v = view(st)
    occ = occluder_of(st, cyl) if cyl is not None else None
    return laws.occlusion_geometry(v.Y, v.z, occ, INTR.Y_min, INTR.Y_max), v


def test_scene_has_an_occluder_inside_Xi_plus():
    og, _ = _og(STATE)
    assert og.occluder and not og.overlap
    assert 1.0 / INTR.fx < og.d_occ < D_PLUS
    assert og.d_bord > 0


def test_W_occ_matches_finite_differences_of_e_occ():
    og, _ = _og(STATE)
    fd = fd_jacobian(lambda s: laws.e_occ(_og(s)[0], D_PLUS, D_MIN))
    W = laws.W_occ(og, J_red(STATE.phi, GEOM), D_PLUS, D_MIN)
    np.testing.assert_allclose(W, fd, rtol=1e-5, atol=1e-7)
    assert np.linalg.matrix_rank(W) == 2


def test_g_s_matches_finite_differences_of_h_s():
    C, R = camera(world.RobotState(0, 0.1, 0, 0))
    s_star = stack_features(*world.project(POINTS, C, R)[:2])

    def h_s(st):
        v = view(st)
        e = stack_features(v.X, v.Y) - s_star
        return 0.5 * e @ e

    v0 = view(STATE)
    s = stack_features(v0.X, v0.Y)
    g = laws.g_s(s, s_star, L_red(v0.X, v0.Y, v0.z), J_red(STATE.phi, GEOM))
    np.testing.assert_allclose(g, fd_jacobian(h_s)[0], rtol=1e-6)


@pytest.mark.parametrize("cyl", [CYL, None], ids=["occluder", "image-borders"])
def test_g_occ_matches_finite_differences_of_h_occ(cyl):
    og, _ = _og(STATE, cyl)
    g = laws.g_occ(og, J_red(STATE.phi, GEOM), D_MIN)
    fd = fd_jacobian(lambda s: 1.0 / _og(s, cyl)[0].d_occ)
    np.testing.assert_allclose(g, fd[0], rtol=1e-5)


OBST = world.Cylinder(1.5, 0.9, 0.25, 1.0)
K = 0.6
D0 = 0.55


def _e_av(st, sense):
    d_av, normal, radius, _ = world.nearest_obstacle(st, [OBST])
    a = laws.avoidance_geometry(d_av, normal, radius, sense, D0)
    return laws.e_av(st.l, 0.0, a, K), a


@pytest.mark.parametrize("sense", [1, -1], ids=["clockwise", "counter-clockwise"])
@pytest.mark.parametrize("theta", [0.2, 0.9, -0.4])
def test_W_av_matches_finite_differences_of_e_av(sense, theta):
    st = world.RobotState(1.0, 0.1, theta, 0.3, 2.0)
    e, a = _e_av(st, sense)
    fd = fd_jacobian(lambda s: _e_av(s, sense)[0], st)
    np.testing.assert_allclose(laws.W_av(a, K), fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("sense", [1, -1])
def test_eq14_error_dynamics_hold_in_both_senses(sense):
    """δ̇ = v sin α and α̇ = sense·ω + v χ cos α, from the model."""
    st = world.RobotState(1.0, 0.1, 0.5, 0.0)
    _, a = _e_av(st, sense)
    fd = fd_jacobian(lambda s: np.array([_e_av(s, sense)[1].delta, _e_av(s, sense)[1].alpha]), st)
    np.testing.assert_allclose(fd[0], [math.sin(a.alpha), 0, 0], atol=1e-8)
    np.testing.assert_allclose(fd[1], [a.chi * math.cos(a.alpha), sense, 0], atol=1e-7)


def test_sense_follows_the_pan_platform():
    # obstacle straight ahead (Q→M normal points backwards, angle π); camera looking left
    assert laws.choose_sense(math.pi, 0.6) == 1      # pass on its left: clockwise
    assert laws.choose_sense(math.pi, -0.6) == -1


@pytest.mark.parametrize("W", [
    np.array([[1.0, 0, 0], [0.3, 0.6, 0]]),
    np.array([[0.2, -1.0, 0.5], [1.0, 0.1, -0.3]]),
    np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]),     # rank deficient (e_occ beyond D+)
])
def test_null_space_projector_identities(W):
    Wp = np.linalg.pinv(W)
    P = np.eye(3) - Wp @ W
    np.testing.assert_allclose(W @ P, 0, atol=1e-12)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    # the redundant task's secondary term is invisible to the primary task
    g = np.array([0.3, -1.2, 0.8])
    e1 = np.array([0.5, -0.2])
    np.testing.assert_allclose(W @ laws.redundant_task(W, e1, 0.7, g), W @ Wp @ e1, atol=1e-12)


QVS, QOA, QOB = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])


@pytest.mark.parametrize("mu_oa,mu_ob,expected", [
    (0, 0, QVS), (0.5, 0, 0.5 * QVS + 0.5 * QOA), (1, 0, QOA),
    (0, 0.5, 0.5 * QVS + 0.5 * QOB), (0.5, 0.5, 0.25 * QVS + 0.25 * QOA + 0.5 * QOB), (1, 0.5, 0.5 * QOA + 0.5 * QOB),
    (0, 1, QOB), (0.5, 1, QOB), (1, 1, QOB),
])
def test_table_I(mu_oa, mu_ob, expected):
    q = blend(mu_oa, mu_ob, QVS, QOA, QOB)
    np.testing.assert_allclose(q, expected)
    assert q.sum() == pytest.approx(1.0)   # eq. 18 is a convex combination


def _sup():
    f = INTR.fx
    return Supervisor(40 / f, 60 / f, 75 / f, 0.45, 0.55, 0.70), f


def test_mu_oa_rises_and_falls_back_without_reaching_one():
    s, f = _sup()
    seq = [80, 70, 60, 50, 45, 55, 65, 80]
    mus = [s.mu_oa(d / f, 0.3, True) for d in seq]
    np.testing.assert_allclose(mus, [0, 0, 0, 0.5, 0.75, 0.25, 0, 0])
    assert not s.state.OCCLU


def test_mu_oa_latches_at_one_then_leaves_on_the_condition():
    s, f = _sup()
    assert s.mu_oa(50 / f, 0.3, True) == pytest.approx(0.5)
    assert s.mu_oa(39 / f, 0.3, True) == 1.0 and s.state.OCCLU      # crosses Ξ−
    assert s.mu_oa(55 / f, 0.3, True) == 1.0                          # latched: d < D0, d_bord > 0
    assert s.mu_oa(62 / f, 0.3, True) == 1.0                          # leaving condition: D_leave = 62
    assert s.state.D_leave == pytest.approx(62 / f)
    assert s.mu_oa(68.5 / f, 0.3, True) == pytest.approx(0.5)        # (d − D+)/(D_leave − D+)
    assert s.mu_oa(75 / f, 0.3, True) == 0.0 and not s.state.OCCLU   # vanishes on Ξ+
    assert s.mu_oa(70 / f, 0.3, True) == 0.0                          # back to the first case


def test_mu_oa_leaves_when_the_object_leaves_the_image():
    s, f = _sup()
    s.mu_oa(30 / f, 0.2, True)
    assert s.state.OCCLU
    assert s.mu_oa(50 / f, 0.0, True) == 1.0           # d_bord = 0: leaving, D_leave = 50
    assert s.mu_oa(62.5 / f, 0.0, True) == pytest.approx(0.5)
    s2, _ = _sup()
    s2.mu_oa(30 / f, 0.2, True)
    assert s2.mu_oa(200 / f, 0.0, False) == 0.0 and not s2.state.OCCLU   # gone, far from the sides


def test_mu_ob_hysteresis_enter_cross_latch_leave():
    s, _ = _sup()
    assert s.mu_ob(0.65, False) == 0.0
    assert s.mu_ob(0.50, False) == pytest.approx(0.5)
    assert s.mu_ob(0.60, False) == 0.0 and not s.state.AVOID          # ξ− never crossed: back to 0
    assert s.mu_ob(0.50, False) == pytest.approx(0.5)
    assert s.mu_ob(0.44, False) == 1.0 and s.state.AVOID               # crosses ξ−
    assert s.mu_ob(0.60, False) == 1.0                                  # latched
    assert s.mu_ob(0.52, True) == 1.0 and s.state.LEAVE                 # θ = θ_pl: d_s = 0.52
    assert s.state.d_s == 0.52                  # (below ξ0's bound, 0.53 m: tests/test_clutter.py)
    assert s.mu_ob(0.61, False) == pytest.approx(0.5)                   # (d − d+)/(d_s − d+)
    assert s.mu_ob(0.50, False) == 1.0                                  # comes back: rises again
    assert s.mu_ob(0.70, False) == 0.0 and not (s.state.AVOID or s.state.LEAVE)
    assert s.mu_ob(0.60, False) == 0.0


def test_e_occ_saturates_instead_of_diverging():
    og = laws.OcclusionGeometry(0.0, 0.1, 0, 0.0, 2.0, 0.0, 1.5, -0.6, 1.0, 1.0, True, True)
    e = laws.e_occ(og, D_PLUS, D_MIN)
    W = laws.W_occ(og, J_red(0.0, GEOM), D_PLUS, D_MIN)
    assert np.all(np.isfinite(e)) and np.all(np.isfinite(W))
    assert e[0] == pytest.approx(math.tan(0.5 * math.pi * (1 - 1 / 75)))


@pytest.mark.parametrize("kw,name", [
    ({"D_minus": 60.0, "D_0": 40.0}, "D_minus/D_0/D_plus"),
    ({"d_minus": 0.6}, "d_minus/d_0/d_plus"),
    ({"lambda_vs": 0.0}, "lambda_vs"),
    ({"beta_ob": -1.0}, "beta_ob"),
    ({"interaction": "bogus"}, "interaction"),
])
def test_invalid_parameters_name_the_parameter(kw, name):
    with pytest.raises(ParameterError) as ei:
        ControlParams(**{**_PARAMS, **kw})
    assert ei.value.name == name
    assert name in str(ei.value)


_PARAMS = dict(lambda_vs=0.3, lambda_oa=0.3, lambda_ob=0.5, beta_oa=0.1, beta_ob=0.1, k=0.5, v_r=0.2,
               D_minus=40.0, D_0=60.0, D_plus=75.0, d_minus=0.45, d_0=0.55, d_plus=0.70)


@pytest.mark.parametrize("Ts,kw,name", [
    (0.0, {}, "Ts"),
    (0.15, {"max_estimate_age_s": 0.1}, "max_estimate_age_s"),     # less than one period
    (0.5, {"barrier_gamma": 2.0}, "barrier_gamma"),                # γ·Ts = 1: a step would cross d_safe
])
def test_the_period_dependent_keys_are_checked_against_the_period(Ts, kw, name):
    p = ControlParams(**{**_PARAMS, **kw})
    with pytest.raises(ParameterError) as ei:
        p.check_period(Ts)
    assert ei.value.name == name
    p.check_period(0.05)            # the same keys hold at a shorter period


def test_Dx_zero_is_rejected():
    with pytest.raises(ParameterError, match="Dx"):
        RobotGeometry(0.0, 0.1, 0.0)


@pytest.mark.parametrize("seed", range(5))
def test_closed_form_pseudo_inverse_matches_svd(seed):
    W = np.random.default_rng(seed).normal(size=(2, 3))
    np.testing.assert_allclose(laws.pinv_rows(W), np.linalg.pinv(W), atol=1e-12)
    W[0] = 0.0                                   # rank deficient: falls back to the SVD
    np.testing.assert_allclose(laws.pinv_rows(W), np.linalg.pinv(W), atol=1e-12)


def _e_av_concave(st, sense, centre=(1.5, 0.9), rho=3.0):
    """Inside a round room (concave wall): Q is where the ray centre→M meets the wall."""
    dx, dy = st.x - centre[0], st.y - centre[1]
    d_av = rho - math.hypot(dx, dy)
    normal = laws.wrap(math.atan2(-dy, -dx) - st.theta)
    a = laws.avoidance_geometry(d_av, normal, rho, sense, D0, sigma=-1)
    return laws.e_av(st.l, 0.0, a, K), a


@pytest.mark.parametrize("sense", [1, -1])
def test_eq14_dynamics_hold_for_a_concave_wall(sense):
    """σ = −1: α̇ = sense·ω + v χ cos α with χ = −1/(R − δ), R = ρ − d_0."""
    st = world.RobotState(1.0, 0.1, 0.5, 0.0)
    _, a = _e_av_concave(st, sense)
    assert a.chi < 0
    fd = fd_jacobian(lambda s: np.array([_e_av_concave(s, sense)[1].delta, _e_av_concave(s, sense)[1].alpha]), st)
    np.testing.assert_allclose(fd[0], [math.sin(a.alpha), 0, 0], atol=1e-8)
    np.testing.assert_allclose(fd[1], [a.chi * math.cos(a.alpha), sense, 0], atol=1e-7)


def test_barrier_pnorm_gradient_matches_finite_differences():
    """∂/∂q of (Σ (1/d_i)^p)^(1/p) against central differences, for affine d_i(q)."""
    from harness.control.laws import barrier_pnorm_gradient

    A = np.array([[0.3, -0.2, 0.5], [-0.1, 0.4, 0.2]])
    d0 = np.array([0.25, 0.12])
    q0 = np.array([0.01, -0.02, 0.03])

    def d(q):
        return d0 + A @ q

    def h(q, p):
        return float(np.sum((1.0 / d(q)) ** p) ** (1.0 / p))

    for p in (1.0, 2.0, 8.0):
        g_i = [-A[i] / d(q0)[i] ** 2 for i in range(2)]          # ∂(1/d_i)/∂q
        got = barrier_pnorm_gradient(list(d(q0)), g_i, 1e-6, p)
        eps = 1e-7
        fd = np.array([(h(q0 + eps * e, p) - h(q0 - eps * e, p)) / (2 * eps) for e in np.eye(3)])
        np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-8)
