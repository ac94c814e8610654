"""The clutter barrier on the sonar's echoes themselves (harness.perception.echoes):
the arc points against exact geometry, their carriage against the exact motion,
what the memory keeps, the point constraint against finite differences, and a room
layout whose box the circle fit misplaces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness import world
from harness.control.barrier import ABEAM_DEG, apply_barrier, point_bounds
from harness.perception.echoes import ARC_POINTS, EchoMemory, arc_points, audible, carry


def test_arc_points_lie_on_the_cone_arc_at_the_range(sonar_layout):
    rng = np.random.default_rng(0)
    r = np.where(rng.random(len(sonar_layout.x)) < 0.5, rng.uniform(0.2, 2.5, len(sonar_layout.x)), np.inf)
    pts = arc_points(r, sonar_layout)
    heard = np.flatnonzero(np.isfinite(r))
    assert pts.shape == (ARC_POINTS * len(heard), 2)
    for k, i in enumerate(heard):
        p = pts[k * ARC_POINTS:(k + 1) * ARC_POINTS]
        d = np.hypot(p[:, 0] - sonar_layout.x[i], p[:, 1] - sonar_layout.y[i])
        np.testing.assert_allclose(d, r[i], atol=1e-12)
        off = np.arctan2(p[:, 1] - sonar_layout.y[i], p[:, 0] - sonar_layout.x[i]) - sonar_layout.yaw[i]
        off = np.remainder(off + math.pi, 2 * math.pi) - math.pi
        # from one edge of the cone to the other, its axis in the middle
        np.testing.assert_allclose([off.min(), off.max(), np.median(off)],
                                   [-sonar_layout.half_beam, sonar_layout.half_beam, 0.0], atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_carried_points_are_the_world_points_seen_from_the_new_pose(seed):
    """A world point in the robot frame of one pose, carried by the odometry of an
    exact arc (eq. 1 integrated), is the same world point in the frame of the next."""
    rng = np.random.default_rng(seed)
    st0 = world.RobotState(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3), 0.0)
    st1 = world.integrate(st0, rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), 0.0, rng.uniform(0.1, 1.5))
    P = rng.uniform(-3, 3, (7, 2))

    def in_frame(st):
        c, s = math.cos(st.theta), math.sin(st.theta)
        d = P - [st.x, st.y]
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    got = carry(in_frame(st0), (st0.l, st0.theta), st1.l, st1.theta)
    np.testing.assert_allclose(got, in_frame(st1), atol=1e-9)


def test_memory_keeps_what_the_ring_cannot_hear_and_drops_what_it_can(sonar_layout):
    """A point heard at 0.30 m ahead stays once the base has driven to within the
    blanking range of it, however long the base stands there, until it has driven
    keep_m; an echo the ring could hear again and did not is gone the next period."""
    n = len(sonar_layout.x)
    front = int(np.argmin(np.abs(sonar_layout.yaw)))
    r = np.full(n, np.inf)
    r[front] = 0.30
    mem = EchoMemory(keep_m=1.0, within=0.7)
    first = mem(r, sonar_layout, sonar_layout, 0.0, 0.0)
    assert len(first) == ARC_POINTS
    none = np.full(n, np.inf)
    # 0.2 m on: the points are 0.10 m from the front sensor, inside its 0.15 m blanking range
    kept = mem(none, sonar_layout, sonar_layout, 0.20, 0.0)
    assert len(kept) == ARC_POINTS and not audible(kept, sonar_layout, EchoMemory.MARGIN).any()
    np.testing.assert_allclose(kept[:, 0], first[:, 0] - 0.20, atol=1e-12)
    for _ in range(100):                            # standing still: 15 s of periods
        assert len(mem(none, sonar_layout, sonar_layout, 0.20, 0.0)) == ARC_POINTS
    # turning on the spot, 0.3 rad one way and back (0.15 m of path each at TURN_M): the
    # points stay blind, and go once the path since they were heard passes keep_m
    path, heading = 0.20, 0.0
    while path + 0.15 <= 1.0:
        heading = 0.3 - heading
        path += 0.15
        assert len(mem(none, sonar_layout, sonar_layout, 0.20, heading)) == ARC_POINTS, path
    assert len(mem(none, sonar_layout, sonar_layout, 0.20, 0.3 - heading)) == 0
    # heard at 0.40 m and not again: the ring hears there, and the point goes
    r[front] = 0.40
    mem.reset()
    assert len(mem(r, sonar_layout, sonar_layout, 0.0, 0.0)) == ARC_POINTS
    assert len(mem(none, sonar_layout, sonar_layout, 0.0, 0.0)) == 0


@pytest.mark.parametrize("seed", range(8))
def test_point_bounds_against_finite_differences(seed):
    """v_hi and v_lo are where some point's ḋ, measured by moving M along x by
    v·h, first reaches −γ·max(d − d_safe, 0): just inside the interval every point
    meets it, just outside one does not."""
    rng = np.random.default_rng(seed)
    d_safe, gamma, h = 0.36, 2.0, 1e-7
    pts = rng.uniform(-0.8, 0.8, (12, 2))
    # outside d_safe (inside it the interval can close to [0, 0]: the next test), and
    # out of the abeam band, which does not bind (test_points_abeam_do_not_bind)
    d = np.hypot(pts[:, 0], pts[:, 1])
    pts = pts[(d > d_safe + 0.02) & (np.abs(pts[:, 0]) > math.sin(math.radians(ABEAM_DEG + 1)) * d)]
    lo, hi = point_bounds(pts, d_safe, gamma)

    def meets(v):
        d0 = np.hypot(pts[:, 0], pts[:, 1])
        d1 = np.hypot(pts[:, 0] - v * h, pts[:, 1])
        return np.all((d1 - d0) / h >= -gamma * np.maximum(d0 - d_safe, 0.0) - 1e-5)
    for bound, side in ((hi, 1.0), (lo, -1.0)):
        assert math.isfinite(bound)
        assert meets(bound - side * 1e-3) and not meets(bound + side * 1e-3)


def test_points_on_either_side_inside_d_safe_hold_the_base():
    res = apply_barrier(0.3, [], 0.36, 2.0, np.array([[0.3, 0.0], [-0.3, 0.0]]))
    assert res.v == 0.0 and res.active
    assert apply_barrier(0.3, [], 0.36, 2.0, np.array([[2.0, 0.0]])).v == 0.3       # far: nothing binds


def test_points_abeam_do_not_bind():
    """Inside d_safe, a point 14° ahead of abeam leaves v alone (a base sliding past
    an obstacle is not held beside it); at 16° ahead it holds the base still."""
    def at(deg, d=0.3):
        a = math.radians(90.0 - deg)                # bearing from the heading
        return np.array([[d * math.cos(a), d * math.sin(a)]])
    assert apply_barrier(0.3, [], 0.36, 2.0, at(ABEAM_DEG - 1)).v == 0.3
    assert apply_barrier(0.3, [], 0.36, 2.0, at(ABEAM_DEG + 1)).v == 0.0


@pytest.mark.parametrize("seed", range(4))
def test_a_base_driving_under_the_barrier_keeps_d_cos15_from_every_point(seed):
    """A base asked to drive straight on at 0.3 m/s (and to turn at a random rate)
    past random points, its v clipped by the barrier each 150 ms period and its pose
    integrated exactly: no point ever comes nearer than min(d_0, d_safe)·cos 15°
    (d_0: its distance at the start), however the abeam band lets it pass."""
    rng = np.random.default_rng(seed)
    d_safe, gamma, T = 0.36, 2.0, 0.15
    pts = rng.uniform(-1.2, 1.2, (40, 2))
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) > 0.15]
    floor = np.minimum(np.hypot(pts[:, 0], pts[:, 1]), d_safe) * math.cos(math.radians(ABEAM_DEG))
    x = y = th = 0.0
    worst = np.inf
    for _ in range(200):
        c, s_ = math.cos(th), math.sin(th)
        rel = np.column_stack([c * (pts[:, 0] - x) + s_ * (pts[:, 1] - y), -s_ * (pts[:, 0] - x) + c * (pts[:, 1] - y)])
        v = apply_barrier(0.3, [], d_safe, gamma, rel).v
        w = float(rng.uniform(-0.6, 0.6))
        for _ in range(30):                          # the period's motion, finely
            x, y, th = x + v * math.cos(th) * T / 30, y + v * math.sin(th) * T / 30, th + w * T / 30
            worst = min(worst, float(np.min(np.hypot(pts[:, 0] - x, pts[:, 1] - y) - floor)))
    # the period's discretisation: a point may leave the band within a period of 4.5 cm
    # of travel and 5° of turn, closing by at most 4.5·sin 20° ≈ 1.5 cm; seen: 5 mm
    assert worst >= -0.01, worst


@pytest.mark.slow
def test_a_box_the_circle_fit_misplaces_is_not_hit(monkeypatch):
    """room seed 0 #115: a 0.55 m box against the side wall, passed by its corner.
    Under the silence rule that counts only cones holding a circle's centre
    (``GRAZE_WITHIN`` < 0), the circle fitted to the box's edge and the wall put it
    0.6 m away as the footprint touched it: without the echo points the run collides
    (measured clearance −3 cm), with them it keeps clear (10 cm). The shipped rule
    keeps it clear as well."""
    from harness.campaign.family import draw_scenario, load_family, resolve_family
    from harness.perception import echoes, sonar_objects
    from harness.run import simulate

    fam, base = load_family(resolve_family("room"))
    sc = draw_scenario(fam, base, 0, 115).scenario
    assert sc is not None and sc.sensors.sonar.model == "ring" and len(sc.boxes) == 7
    s = simulate(sc, "kinematic", {}).summary
    assert not s["collision"] and s["min_clearance_m"] > 0.05, s["min_clearance_m"]
    monkeypatch.setattr(sonar_objects, "GRAZE_WITHIN", -1.0)
    s_centre = simulate(sc, "kinematic", {}).summary
    assert not s_centre["collision"] and s_centre["min_clearance_m"] > 0.05, s_centre["min_clearance_m"]
    monkeypatch.setattr(echoes.EchoMemory, "__call__", lambda self, *a: np.empty((0, 2)))
    s_off = simulate(sc, "kinematic", {}).summary
    assert s_off["collision"] and s_off["min_clearance_m"] < -0.02, s_off["min_clearance_m"]
