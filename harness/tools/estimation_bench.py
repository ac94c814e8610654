"""How far the feature estimate drifts while the target is fully hidden, scored
against the exact projection of the target points from the robot's true pose
(``harness bench --estimation``).

A recorded run's trace gives the true pose each period. From each start period the
four points are taken as measured for the periods before it, then hidden: the
estimator runs on the motion applied over each period, as the controller takes it
from odometry (the increments of l, θ and φ over the period; θ here the true one,
which the wheels' odometry follows closely), and its pixels are compared with the
truth after 0.5, 1, 2 and 5 s.
"""

from __future__ import annotations

import math

import numpy as np

from harness.control.estimation import SCHEMES, FeatureEstimator
from harness.control.laws import wrap
from harness.trace import TRACE_COLUMNS
from harness.world import RobotState, camera_pose, project, target_points

AGES = (0.5, 1.0, 2.0, 5.0)
_COLS = ("t", "x", "y", "theta", "theta_pl", "l", "omega", "varpi", "mu_ob")


def _table(rows: list) -> np.ndarray:
    ix = [TRACE_COLUMNS.index(c) for c in _COLS]
    return np.array([[float(r[i]) if r[i] != "" else math.nan for i in ix] for r in rows])


def _truth(sc, states: list) -> np.ndarray:
    """(X, Y, z) of the 4 points at every period, shape (n, 4, 3), from the true poses."""
    g, pts = sc.geometry, target_points(sc.target.position, sc.target.yaw, sc.target.size)
    out = []
    for st in states:
        C, R = camera_pose(st, g.Dx, g.a, g.b, sc.robot.camera_height)
        out.append(np.column_stack(project(pts, C, R)))
    return np.array(out)


def starts(table: np.ndarray, Ts: float, avoidance: bool, every: int = 5) -> list[int]:
    """Start periods: every ``every`` periods with 4 measured periods before and 5 s
    after; ``avoidance``: only where obstacle avoidance acts (μ_ob > 0) at the start."""
    n_after = int(math.ceil(max(AGES) / Ts)) + 1
    ks = range(4, len(table) - n_after, 1 if avoidance else every)
    ks = [k for k in ks if not avoidance or table[k, 8] > 0]
    return ks[::every] if avoidance else ks


def _applied(table: np.ndarray, states: list, k: int) -> np.ndarray:
    """(v, ω, ϖ) applied from period k−1 to k: the increments of l, θ and φ over it."""
    if k == 0:
        return np.zeros(3)
    dt = table[k, 0] - table[k - 1, 0]
    a, b = states[k - 1], states[k]
    return np.array([table[k, 5] - table[k - 1, 5], wrap(b.theta - a.theta), wrap(b.phi - a.phi)]) / dt


def hidden_errors(sc, rows: list, avoidance: bool = False, schemes=SCHEMES, every: int = 5) -> dict:
    """{scheme: {age: array of the worst point's error (px) at that age, one per start}}."""
    table = _table(rows)
    states = [RobotState(a[1], a[2], a[3], a[4] - a[3]) for a in table]
    truth = _truth(sc, states)
    fx, fy, Ts = sc.camera.fx, sc.camera.fy, sc.Ts
    at = {a: int(round(a / Ts)) for a in AGES}           # periods hidden ≈ the age
    res = {}
    for scheme in schemes:
        errs = {a: [] for a in AGES}
        for k0 in starts(table, Ts, avoidance, every):
            est = FeatureEstimator(scheme, sc.geometry, Ts)
            hidden = np.full((4, 3), np.nan)
            for k in range(k0 - 4, k0 + max(at.values())):
                P = truth[k] if k < k0 else hidden
                out = est.update(table[k, 0], *P.T, states[k].phi, _applied(table, states, k))
                for a, m in at.items():
                    if k == k0 + m - 1:
                        d = np.hypot(fy * (out.X - truth[k, :, 0]), fx * (out.Y - truth[k, :, 1]))
                        errs[a].append(float(np.max(d)))
        res[scheme] = {a: np.array(v) for a, v in errs.items()}
    return res


def summary(errs: dict) -> dict:
    """Median and worst (px) per scheme and age, and the number of starts."""
    out = {}
    for scheme, by_age in errs.items():
        for a, v in by_age.items():
            out[f"{scheme}_{a:g}s_median_px"] = round(float(np.median(v)), 3) if v.size else None
            out[f"{scheme}_{a:g}s_max_px"] = round(float(np.max(v)), 3) if v.size else None
        out["starts"] = int(next(iter(by_age.values())).size)
    return out
