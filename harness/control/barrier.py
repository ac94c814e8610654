"""The clutter extension: a barrier on every obstacle within reach, after eq. 18.

Section III-C assumes obstacles more than 2 d+ apart, so that the avoidance law
of eq. 14-17 only ever sees one. In clutter the law follows ξ0 of the closest
obstacle while another one's envelope overlaps it, and nothing slows the base.

On the paper's own model, the distance d_i from M to obstacle i changes only with
the base's forward motion (M is the centre of rotation, so ω and ϖ leave it
unchanged):

    ḋ_i = v cos n_i,         n_i: direction of Q_i→M in the robot frame.

The barrier keeps every d_i at or above a safety distance d_s inside ξ− (the
paper's own law already enters ξ− on the shipped paper mission, so a barrier at
d− would change it) and beyond the footprint's
reach from M by a margin (configuration: ``d_safe``, 0.36 m for a reach of
0.26 m, so the body keeps 10 cm):

    ḋ_i ≥ −γ (d_i − d_s)     for every tracked obstacle i.

Each constraint bounds v alone: v ≤ γ(d_i − d_s)/(−cos n_i) for an obstacle M
moves towards, v ≥ −γ(d_i − d_s)/cos n_i for one it moves away from. Inside d_s
(a start there) the constraint is ḋ_i ≥ 0: the base may not come closer, and is
not driven out backwards, which would swing the camera off the target. The
smallest change of (v, ω, ϖ) that meets them is v clipped into the interval they
leave, with ω and ϖ unchanged: the robot slows down and turns as eq. 18 asks. If
no v meets them all (obstacles ahead of and behind M, both inside ξ−), v = 0,
where every d_i stands still and turning on the spot is safe. The set {d_i ≥ d_s}
is thereby forward invariant for exact distances, and nothing binds while every
obstacle is far or passed tangentially, which is the paper's case.

Discretely, with the command held over a period T_s, d_i changes by at most
T_s·v·cos n_i ≥ −γT_s(d_i − d_s): γT_s < 1 keeps each step short of d_s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BarrierResult:
    v: float             # the forward speed that meets every constraint
    v_lo: float          # the interval the constraints leave (v_lo > v_hi: none)
    v_hi: float
    active: bool         # v was changed


def v_bounds(obstacles, d_safe: float, gamma: float) -> tuple[float, float]:
    """(v_lo, v_hi) of ḋ_i = v cos n_i ≥ −γ max(d_i − d_safe, 0) over ``obstacles``
    (ObstacleModel: d_av, normal_angle)."""
    lo, hi = -math.inf, math.inf
    for ob in obstacles:
        c = math.cos(ob.normal_angle)
        b = gamma * max(ob.d_av - d_safe, 0.0)
        if c < -1e-9:
            hi = min(hi, b / -c)
        elif c > 1e-9:
            lo = max(lo, -b / c)

    return lo, hi


ABEAM_DEG = 15.0        # points this close to abeam do not bind (see point_bounds)


def point_bounds(points, d_safe: float, gamma: float) -> tuple[float, float]:
    """(v_lo, v_hi) of the same constraint on points (N, 2) of the robot frame, each
    an obstacle of radius 0 (the sonar's echoes, ``harness.perception.echoes``):
    d_i = |p_i|, cos n_i = −p_x/|p_i|.

    Points within ``ABEAM_DEG`` of abeam are left out. An echo's arc spreads over the
    cone, so a base sliding past an obstacle always has arc points just ahead of
    abeam; inside d_safe each bounds v by 0 and holds the base still beside the
    obstacle. Left out, such a point comes no closer than d·cos 15° (0.966 d, the
    closest approach of a straight line passing it at 75° off the heading), and a turn
    towards it brings it out of the band and back under the barrier."""
    p = np.asarray(points, float).reshape(-1, 2)
    d = np.hypot(p[:, 0], p[:, 1])
    ok = (d > 1e-9) & (np.abs(p[:, 0]) >= math.sin(math.radians(ABEAM_DEG)) * d)
    c, b = -p[ok, 0] / d[ok], gamma * np.maximum(d[ok] - d_safe, 0.0)
    ahead, behind = c < -1e-9, c > 1e-9
    hi = float(np.min(b[ahead] / -c[ahead])) if ahead.any() else math.inf
    lo = float(np.max(-b[behind] / c[behind])) if behind.any() else -math.inf
    return lo, hi


def apply_barrier(v: float, obstacles, d_safe: float, gamma: float, points=None,
                  d_safe_points: float | None = None) -> BarrierResult:
    """``v`` clipped into the barrier's interval (the obstacles' at ``d_safe``, the
    ``points``' at ``d_safe_points``, default ``d_safe``); 0 when the interval is empty."""
    lo, hi = v_bounds(obstacles, d_safe, gamma)
    if points is not None and len(points):
        plo, phi = point_bounds(points, d_safe if d_safe_points is None else d_safe_points, gamma)
        lo, hi = max(lo, plo), min(hi, phi)
    if lo > hi:
        return BarrierResult(0.0, lo, hi, v != 0.0)
    out = min(max(v, lo), hi)
    return BarrierResult(out, lo, hi, out != v)
