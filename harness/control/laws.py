"""The three controllers of section III: visual servoing (eq. 5-7), occlusion
avoidance (eq. 8-13) and obstacle avoidance (eq. 14-17). All quantities in the
paper's normalized image coordinates; thresholds arrive already divided by f_x."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.control.geometry import J_red_inv, L_red, dY_dq
from harness.world import wrap  # noqa: F401  (laws.wrap: the control core wraps angles as the world does)


def pinv_rows(W: np.ndarray) -> np.ndarray:
    """W⁺ = Wᵀ(WWᵀ)⁻¹ for a full-row-rank W (closed form for 2 rows), SVD otherwise."""
    if W.shape[0] == 2:
        A = W @ W.T
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if det > 1e-9 * (A[0, 0] * A[1, 1] + 1e-300):
            inv = np.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]]) / det
            return W.T @ inv
    return np.linalg.pinv(W)


def redundant_task(W: np.ndarray, e1: np.ndarray, beta: float, g: np.ndarray) -> np.ndarray:
    """e = W⁺ e1 + β (I − W⁺W) g, the redundant task function of section III-B."""
    W_pinv = pinv_rows(W)
    return W_pinv @ e1 + beta * (g - W_pinv @ (W @ g))


# --- A. visual servoing -------------------------------------------------------

def combination_matrix(mode: str, X, Y, z, X_star, Y_star, z_star, damping: float = 0.0) -> np.ndarray:
    """C = L_red⁺ (eq. 5), with L_red at the desired, current or mean features; with a
    ``damping`` μ > 0 the damped least-squares inverse (L_redᵀ L_red + μ² I)⁻¹ L_redᵀ.

    For a small frontal target L_red's columns of lateral translation and rotation
    nearly coincide (its smallest singular value 0.038 against 2.86 at the shipped
    desired pose): L_red⁺ multiplies the pixel noise along that direction by 1/0.038,
    and with a dead time and motor lags in the loop the robot hunts about s*. The
    damped inverse's gain there is σ/(σ² + μ²): the direction converges more slowly,
    the others (σ ≫ μ) nearly as undamped."""
    if mode == "desired":
        L = L_red(X_star, Y_star, z_star)
    elif mode == "current":
        L = L_red(X, Y, z)
    elif mode == "mean":
        L = 0.5 * (L_red(X, Y, z) + L_red(X_star, Y_star, z_star))
    else:
        raise ValueError(f"interaction: unknown mode {mode!r}")
    if damping > 0:
        return np.linalg.solve(L.T @ L + damping ** 2 * np.eye(L.shape[1]), L.T)
    return np.linalg.pinv(L)


def e_vs(C: np.ndarray, s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """e_vs = C (s − s*), eq. 5."""
    return C @ (s - s_star)


def qdot_vs(e: np.ndarray, phi: float, geom, lambda_vs: float) -> np.ndarray:
    """q̇_vs = −λ_vs J_red⁻¹ e_vs, eq. 7."""
    return -lambda_vs * (J_red_inv(phi, geom) @ e)


# --- B. occlusion avoidance ---------------------------------------------------

@dataclass(frozen=True)
class OcclusionGeometry:
    """The distances of fig. 3 (normalized units).

    ``occluder`` is False when no occluding object is in the image: d_occ is then
    measured to the image sides (the definition h_occ needs), Y_occ is that side
    (fixed, so ∂Y_occ/∂q = 0) and d_bord = 0.
    """

    d_occ: float
    d_bord: float
    j_s: int          # index of the feature point giving Y_s
    Y_s: float
    z_s: float
    Y_occ: float
    z_occ: float      # nan when Y_occ is an image side
    Y_bord: float
    eps_occ: float
    eps_bord: float
    occluder: bool
    overlap: bool     # a feature lies inside the occluder's silhouette


def occlusion_geometry(Y: np.ndarray, z: np.ndarray, occluder, Y_min: float, Y_max: float) -> OcclusionGeometry:
    """d_occ of eq. 10 and d_bord, with Y_s, Y_occ, Y_bord and the ε signs."""
    Y = np.asarray(Y, float)
    if occluder is None:
        to_min = Y - Y_min
        to_max = Y_max - Y
        j_min, j_max = int(to_min.argmin()), int(to_max.argmin())
        if to_min[j_min] <= to_max[j_max]:
            j, Y_occ = j_min, Y_min
        else:
            j, Y_occ = j_max, Y_max
        d = abs(Y[j] - Y_occ)
        return OcclusionGeometry(d, 0.0, j, float(Y[j]), float(z[j]), Y_occ, math.nan, Y_occ,
                                 _sign(Y[j] - Y_occ), 0.0, False, False)
    Ym = min(max(occluder.Y_minus, Y_min), Y_max)
    Yp = min(max(occluder.Y_plus, Y_min), Y_max)
    if (Y > Yp).all():            # target on the left of O: O must leave by Y_min
        j = int(Y.argmin())
        Y_occ, z_occ, Y_bord, overlap = Yp, occluder.z_plus, Y_min, False
    elif (Y < Ym).all():          # target on the right of O: O must leave by Y_max
        j = int(Y.argmax())
        Y_occ, z_occ, Y_bord, overlap = Ym, occluder.z_minus, Y_max, False
    else:                         # a point is inside the silhouette: occluded
        centre = float(np.mean(Y))
        if abs(centre - Yp) <= abs(centre - Ym):
            Y_occ, z_occ, Y_bord = Yp, occluder.z_plus, Y_min
        else:
            Y_occ, z_occ, Y_bord = Ym, occluder.z_minus, Y_max
        j = int(np.abs(Y - Y_occ).argmin())
        overlap = True
    d_occ = 0.0 if overlap else abs(Y[j] - Y_occ)
    d_bord = abs(Y_occ - Y_bord)
    return OcclusionGeometry(d_occ, d_bord, j, float(Y[j]), float(z[j]), Y_occ, z_occ, Y_bord,
                             _sign(Y[j] - Y_occ) if not overlap else _sign(centre - Y_occ),
                             _sign(Y_occ - Y_bord), True, overlap)


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def _dYocc_dq(g: OcclusionGeometry, J: np.ndarray) -> np.ndarray:
    if not g.occluder:
        return np.zeros(3)
    return dY_dq(g.Y_occ, g.z_occ, J)


def dd_occ_dq(g: OcclusionGeometry, J: np.ndarray) -> np.ndarray:
    """∂d_occ/∂q = ε_occ (∂Y_s/∂q − ∂Y_occ/∂q), from eq. 10 and 12."""
    return g.eps_occ * (dY_dq(g.Y_s, g.z_s, J) - _dYocc_dq(g, J))


def e_occ(g: OcclusionGeometry, D_plus: float, d_min: float) -> np.ndarray:
    """Eq. 11. The first component is saturated at d_occ = d_min (it is infinite at 0)."""
    d = max(g.d_occ, d_min)
    first = math.tan(0.5 * math.pi * (1.0 - d / D_plus)) if d < D_plus else 0.0
    return np.array([first, g.d_bord])


def W_occ(g: OcclusionGeometry, J: np.ndarray, D_plus: float, d_min: float) -> np.ndarray:
    """W_occ = ∂e_occ/∂q (section III-B), consistent with the saturation of ``e_occ``."""
    d = max(g.d_occ, d_min)
    W = np.zeros((2, 3))
    if d < D_plus:
        t = math.tan(0.5 * math.pi * (1.0 - d / D_plus))
        W[0] = -(0.5 * math.pi / D_plus) * (1.0 + t * t) * dd_occ_dq(g, J)
    W[1] = g.eps_bord * _dYocc_dq(g, J)
    return W


def g_s(s: np.ndarray, s_star: np.ndarray, L: np.ndarray, J: np.ndarray) -> np.ndarray:
    """g_s = ((s − s*)ᵀ L_red J_red)ᵀ, eq. 9, with L_red at the current features."""
    return ((s - s_star) @ L @ J).T


def qdot_oa(W: np.ndarray, e: np.ndarray, g: np.ndarray, beta_oa: float, lambda_oa: float) -> np.ndarray:
    """q̇_oa = −λ_oa e_oa with e_oa = W_occ⁺ e_occ + β_oa (I − W_occ⁺W_occ) g_s, eq. 8 and 13."""
    return -lambda_oa * redundant_task(W, e, beta_oa, g)


# --- C. obstacle avoidance ----------------------------------------------------

@dataclass(frozen=True)
class AvoidanceGeometry:
    """(δ, α, χ) of eq. 14 for one sense of motion around the obstacle.

    sense = +1: clockwise (obstacle on the robot's right); −1: counter-clockwise.
    With δ = d_av − d0 > 0 outside ξ0 and α = sense·(θ − θ_τ), both senses obey
    δ̇ = v sin α and α̇ = sense·ω + v χ cos α, χ = (σ/R)/(1 + σδ/R), where R is the
    curvature radius of the path ξ0 (obstacle radius + d0) and σ = +1 for a
    convex obstacle, 0 for a straight one. This is eq. 14 up to the signs, which
    the paper states for one sense only.
    """

    delta: float
    alpha: float
    chi: float
    sense: int


def choose_sense(normal_angle: float, phi: float) -> int:
    """The tangent at Q (normal ± π/2) closest to the pan direction φ: the paper's
    "around the obstacle in the direction given by the pan-platform"."""
    cw = math.cos(normal_angle - 0.5 * math.pi - phi)
    ccw = math.cos(normal_angle + 0.5 * math.pi - phi)
    return 1 if cw >= ccw else -1


def avoidance_geometry(d_av: float, normal_angle: float, radius: float, sense: int, d_0: float,
                       sigma: int = 1) -> AvoidanceGeometry:
    """δ, α, χ from the local obstacle model; ``normal_angle`` is the direction of
    Q→M in the robot frame, ``radius`` the obstacle's curvature radius at Q (inf: flat),
    ``sigma`` +1 convex, −1 concave. χ is the curvature of the level set of d_av
    through M: σ/(R + σδ) with R = radius + σ d_0 the radius of ξ0 (eq. 14)."""
    tau = normal_angle - 0.5 * math.pi * sense
    alpha = wrap(-sense * tau)
    delta = d_av - d_0
    if math.isinf(radius):
        chi = 0.0
    else:
        R = radius + sigma * d_0
        chi = (sigma / R) / (1.0 + sigma * delta / R)
    return AvoidanceGeometry(delta, alpha, chi, sense)


def e_av(l: float, l_ref: float, a: AvoidanceGeometry, k: float) -> np.ndarray:
    """e_av = (l − v_r t, δ + kα), eq. 15; l_ref = v_r t is supplied by the caller."""
    return np.array([l - l_ref, a.delta + k * a.alpha])


def W_av(a: AvoidanceGeometry, k: float) -> np.ndarray:
    """W_av = ∂e_av/∂q, from eq. 14-15 in the sign convention of AvoidanceGeometry."""
    return np.array([
        [1.0, 0.0, 0.0],
        [math.sin(a.alpha) + k * a.chi * math.cos(a.alpha), a.sense * k, 0.0],
    ])


def g_occ(g: OcclusionGeometry, J: np.ndarray, d_min: float) -> np.ndarray:
    """g_occ = ∂(1/d_occ)/∂q = −(1/d_occ²) ∂d_occ/∂q (section III-C)."""
    d = max(g.d_occ, d_min)
    return -dd_occ_dq(g, J) / (d * d)


BARRIER_P = 8.0


def barrier_pnorm_gradient(d: list[float], g: list[np.ndarray], d_min: float, p: float = BARRIER_P) -> np.ndarray:
    """Gradient of h = (Σ h_i^p)^(1/p) with h_i = 1/d_i, from the gradients g_i of the
    h_i: ∂h/∂q = Σ (h_i/h)^(p−1) g_i (p = 1: the sum; p → ∞: the largest)."""
    h_i = np.array([1.0 / max(x, d_min) for x in d])
    w = (h_i / np.max(h_i)) ** p
    w = (w / np.sum(w)) ** ((p - 1) / p)      # (h_i/h)^(p−1), overflow-free
    return sum(wi * gi for wi, gi in zip(w, g))


def qdot_ob(W: np.ndarray, e: np.ndarray, g: np.ndarray, beta_ob: float, lambda_ob: float) -> np.ndarray:
    """q̇_ob = −λ_ob e_ob with e_ob = W_av⁺ e_av + β_ob (I − W_av⁺W_av) g_occ, eq. 16-17."""
    return -lambda_ob * redundant_task(W, e, beta_ob, g)

