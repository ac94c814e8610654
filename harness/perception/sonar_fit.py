"""One object's circle (cx, cy, ρ) fitted to its echoes on the ring's beam model
(``harness.sensors``), with a Gaussian prior: a few Gauss-Newton steps on x = (cx,
cy, log ρ).

The 3×3 algebra is written out in plain floats (``_normal_equations``,
``_solve3_py``, ``_inv3_spd``, ``_cholesky3``) because this is the sonar's inner
loop, run for 1-6 echoes per object per period, where numpy's per-call cost is
several times the arithmetic; tests compare each with numpy's."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.sensors import _MISS_SLOPE, SonarLayout, _beams


_RADIUS_PRIOR = 0.3       # m
_LOG_RADIUS_SIGMA = 0.7   # a weak prior: three echoes barely determine a radius


@dataclass(frozen=True)
class CirclePrior:
    """Gaussian prior on the fit's unknowns x = (cx, cy, log ρ): residual S (x − mean),
    S a square root of the information matrix."""

    mean: np.ndarray
    S: np.ndarray
    P: np.ndarray | None = None       # (SᵀS)⁻¹ where the maker has it: the covariance

    @staticmethod
    def radius_only() -> "CirclePrior":
        return CirclePrior(np.array([0.0, 0.0, math.log(_RADIUS_PRIOR)]), np.diag([0.0, 0.0, 1.0 / _LOG_RADIUS_SIGMA]))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


_RADIUS_ONLY = CirclePrior(_frozen(CirclePrior.radius_only().mean), _frozen(CirclePrior.radius_only().S))
_EPS = 1e-6               # finite-difference step of the fit's Jacobian
_PROBE = _frozen(np.vstack([np.zeros(3), _EPS * np.eye(3)]))     # x and its 3 probes

def _echo_rows(beams: list, half_cos: float, cx: float, cy: float, lr: float, r: list, noise: float):
    """The fit's range residuals (predicted − measured, over the noise) at x = (cx,
    cy, log ρ) and their analytic Jacobian rows, on the model of ``_predicted_ranges``
    (the same three pieces: on the axis, grazing an edge, missing the cone). Plain
    floats: for the 1-6 echoes of one object, numpy's per-call cost outweighs the
    arithmetic (this is the sonar fit's inner loop)."""
    rho = math.exp(lr) if lr < 700.0 else math.inf
    res, jac = [], []
    for (sx, sy, ca, sa, cp, sp, cm, sm), rk in zip(beams, r):
        wx, wy = cx - sx, cy - sy
        dist = math.hypot(wx, wy)
        if ca * wx + sa * wy >= half_cos * dist:            # the centre inside the cone
            pred = dist - rho
            g = (wx / dist, wy / dist, -rho) if dist > 0.0 else (0.0, 0.0, -rho)
        else:
            ex, ey = (cp, sp) if ca * wy - sa * wx >= 0.0 else (cm, sm)
            along, cross = ex * wx + ey * wy, ex * wy - ey * wx
            perp, sgn = abs(cross), (1.0 if cross >= 0.0 else -1.0)
            dpx, dpy = -sgn * ey, sgn * ex                  # ∂perp/∂(cx, cy)
            if perp < rho:                                  # the edge ray meets the circle
                q = math.sqrt(rho * rho - perp * perp)
                pred = along - q
                k = perp / q if q > 0.0 else math.inf
                g = (ex + k * dpx, ey + k * dpy, -rho * rho / q if q > 0.0 else -math.inf)
            else:
                pred = along + _MISS_SLOPE * (perp - rho)
                g = (ex + _MISS_SLOPE * dpx, ey + _MISS_SLOPE * dpy, -_MISS_SLOPE * rho)
        res.append((pred - rk) / noise)
        jac.append((g[0] / noise, g[1] / noise, g[2] / noise))
    return res, jac


def _normal_equations(res: list, jac: list):
    """(JᵀJ as 3 rows, Jᵀres, resᵀres), accumulated row by row."""
    a00 = a01 = a02 = a11 = a12 = a22 = g0 = g1 = g2 = cost = 0.0
    for (j0, j1, j2), e in zip(jac, res):
        a00 += j0 * j0
        a01 += j0 * j1
        a02 += j0 * j2
        a11 += j1 * j1
        a12 += j1 * j2
        a22 += j2 * j2
        g0 += j0 * e
        g1 += j1 * e
        g2 += j2 * e
        cost += e * e
    return [[a00, a01, a02], [a01, a11, a12], [a02, a12, a22]], [g0, g1, g2], cost


def _solve3_py(M: list, b: list) -> list:
    """The 3×3 system M x = b by Cramer's rule (M is LM-damped, positive definite);
    anything but a finite answer goes to np.linalg.solve for its exact outcome."""
    (a, b_, c), (d, e, f), (g, h, i) = M
    det = a * (e * i - f * h) - b_ * (d * i - f * g) + c * (d * h - e * g)
    if det != 0.0 and math.isfinite(det):
        x0 = (b[0] * (e * i - f * h) - b_ * (b[1] * i - f * b[2]) + c * (b[1] * h - e * b[2])) / det
        x1 = (a * (b[1] * i - f * b[2]) - b[0] * (d * i - f * g) + c * (d * b[2] - b[1] * g)) / det
        x2 = (a * (e * b[2] - b[1] * h) - b_ * (d * b[2] - b[1] * g) + b[0] * (d * h - e * g)) / det
        if math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2):
            return [x0, x1, x2]
    return np.linalg.solve(np.array(M, float), np.array(b, float)).tolist()


def _inv3_spd(M: list) -> list | None:
    """The inverse of a symmetric 3×3 matrix (nested lists) by its cofactors, or None
    unless it is positive definite and well conditioned: leading minors above 1e-6 of
    the products of their diagonals. Cofactors lose accuracy faster than LU as the
    condition grows; beyond that bound the caller goes to LAPACK."""
    (a, b, c), (_, d, e), (_, _, f) = M
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not (a > 0.0 and a * d - b * b > 1e-6 * a * d and det > 1e-6 * a * d * f and math.isfinite(det)):
        return None
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    return [[c00 / det, c01 / det, c02 / det], [c01 / det, c11 / det, c12 / det], [c02 / det, c12 / det, c22 / det]]


def _cholesky3(M: list) -> list | None:
    """The lower Cholesky factor of a symmetric 3×3 matrix, None where a pivot is not
    positive (numpy's cholesky would raise)."""
    (a, b, c), (_, d, e), (_, _, f) = M
    if not a > 0.0:
        return None
    l00 = math.sqrt(a)
    l10, l20 = b / l00, c / l00
    t = d - l10 * l10
    if not t > 0.0:
        return None
    l11 = math.sqrt(t)
    l21 = (e - l20 * l10) / l11
    t = f - l20 * l20 - l21 * l21
    if not (t > 0.0 and math.isfinite(t)):
        return None
    return [[l00, 0.0, 0.0], [l10, l11, 0.0], [l20, l21, math.sqrt(t)]]


def _fit_circle(layout: SonarLayout, idx: np.ndarray, r: np.ndarray, noise: float = 0.01,
                prior: CirclePrior | None = None, prior_start_only: bool = False):
    """Circle (centre, radius) whose beam-model echoes match the ranges ``r`` of the
    sensors ``idx``, with the information matrix of (cx, cy, log ρ) at the solution,
    or None.

    Levenberg–Marquardt on (cx, cy, log ρ) with the ranges weighted by the sonar
    noise and a Gaussian prior: by default a weak one on log ρ alone (a few echoes from
    wide beams leave the radius nearly unobservable: without it near-collinear returns
    give a needle or a wall); with a track's prediction (``ObstacleTracker``), that
    prediction. The beam model is piecewise (on a sensor's axis, grazing a cone's
    edge, missing it), so the cost has local minima: LM starts from each echoing
    sensor's axis at the prior radius, and from the prior's mean, and the lowest
    cost wins; ``prior_start_only``: from the prior's mean alone (a track's first try)."""
    if prior is None:
        prior = _RADIUS_ONLY
        starts = []
    else:
        starts = [[float(v) for v in prior.mean]]
    for k in range(0 if prior_start_only else len(idx)):
        i = int(idx[k])
        reach = float(r[k]) + _RADIUS_PRIOR
        starts.append([float(layout.x[i]) + reach * math.cos(float(layout.yaw[i])),
                       float(layout.y[i]) + reach * math.sin(float(layout.yaw[i])), math.log(_RADIUS_PRIOR)])
    beams = list(zip(*(b.tolist() for b in _beams(layout, idx))))
    half_cos = math.cos(layout.half_beam)
    rl = [float(v) for v in r]
    mean = [float(v) for v in prior.mean]
    S = [tuple(s) for s in prior.S.tolist()]

    def rows(x):                             # residuals and Jacobian: the echoes, then the prior
        res, jac = _echo_rows(beams, half_cos, x[0], x[1], x[2], rl, noise)
        d0, d1, d2 = x[0] - mean[0], x[1] - mean[1], x[2] - mean[2]
        for s0, s1, s2 in S:
            res.append(s0 * d0 + s1 * d1 + s2 * d2)
        return res, jac + S

    best = None
    for x in starts:
        lam = 1e-3
        A, g, cost = _normal_equations(*rows(x))
        for _ in range(15):
            (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A     # LM's damping on the diagonal
            M = [[a00 + lam * (a00 + 1e-12), a01, a02], [a10, a11 + lam * (a11 + 1e-12), a12],
                 [a20, a21, a22 + lam * (a22 + 1e-12)]]
            step = _solve3_py(M, [-g[0], -g[1], -g[2]])
            trial = [x[0] + step[0], x[1] + step[1], x[2] + step[2]]
            At, gt, new = _normal_equations(*rows(trial))
            if new < cost:
                x, A, g, lam = trial, At, gt, lam * 0.3
                done = cost - new < 1e-6 * cost + 1e-9 or max(map(abs, step)) < 1e-6
                cost = new
                if done:
                    break
            else:
                lam *= 10.0
                if lam > 1e4:
                    break
        if all(map(math.isfinite, x)) and math.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, x, A)
    if best is None:
        return None
    _, x, A = best
    return np.array(x[:2]), float(math.exp(x[2])), np.array(A)
