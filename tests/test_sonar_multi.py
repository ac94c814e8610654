"""Several obstacles through the sonar: every cylinder within
d+ tracked with a stable identity, and implausible circle fits rejected, on the ring's
ranges on PyBullet's world (1–2 cm noise) against the exact cylinder geometry. The
fitter's own beam model is never the reference; which cylinder an echo is of comes
from the ring on each cylinder alone (the ring itself is checked against PyBullet's
ray cast in tests/test_sonar_wiring.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from harness import world
from harness.perception import ObstacleTracker
from harness.scenario import CylinderCfg, StartCfg

pytestmark = [pytest.mark.pybullet, pytest.mark.slow]

D_PLUS = 0.70
#: d_av against the exact cylinder: the worst over the six drives below, on the
#: earlier 5-ray ring, was 3.9 cm (p95 1.0 cm); 6 cm is that worst case with half
#: again as margin, and the ring keeps within it
TOL_D = 0.06


def _path(omega: float, n: int = 100) -> list[world.RobotState]:
    st = world.RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    out = [st]
    for _ in range(n - 1):
        st = world.integrate(st, 0.2, omega, 0.0, 0.15)
        out.append(st)
    return out


def _beside(path, k: int, side: int, clear: float, radius: float, height: float) -> CylinderCfg:
    """A cylinder ``clear`` from the path's point ``k`` (d_av at the closest pass), to its left (+1) or right."""
    p = path[k]
    nx, ny = -math.sin(p.theta), math.cos(p.theta)
    return CylinderCfg(p.x + side * (clear + radius) * nx, p.y + side * (clear + radius) * ny, radius, height)


def _echo_bodies(d, st: world.RobotState) -> np.ndarray:
    """The cylinder each sensor's echo comes from (-1: none), from the ring alone on
    each cylinder at the pose (noise-free): the nearest of them is the one heard."""
    from harness.sonar_ring import Circle, ring_ranges
    r = d.ring
    c, s = math.cos(st.theta), math.sin(st.theta)
    x, y = st.x + c * r.bx - s * r.by, st.y + s * r.bx + c * r.by
    alone = np.array([ring_ranges(x, y, st.theta + r.byaw, r.z, r.beam, [Circle(o.x, o.y, o.radius, o.height)])
                      for o in d.scenario.obstacles])
    return np.where(np.isfinite(alone).any(axis=0), np.argmin(alone, axis=0), -1)


def _drives():
    out = []
    for w in (0.0, 0.08, -0.08):
        P = _path(w)
        out.append((f"two, ω={w}", w, [_beside(P, 40, 1, 0.38, 0.25, 1.5), _beside(P, 55, -1, 0.36, 0.4, 0.4)]))
        out.append((f"three, ω={w}", w, [_beside(P, 30, 1, 0.40, 0.25, 0.4), _beside(P, 48, -1, 0.37, 0.3, 1.5),
                                         _beside(P, 80, 1, 0.36, 0.4, 1.5)]))
    return out


def test_every_cylinder_within_d_plus_is_tracked_with_a_stable_identity(paper_ring):
    """Six drives (straight and on arcs of 2.5 m radius) past two or three cylinders,
    low (0.4 m) and tall, radius 0.25–0.4 m, passed at 0.36–0.40 m, 0.4–0.9 m apart.
    Each period, each reported track's echoes are attributed to the cylinder their
    rays hit: no track is a ghost (echoes from no cylinder, or a second track of one
    cylinder), every track's d_av is within TOL_D of the exact one, every cylinder
    within d+ that at least two sensors hear has a track in all but a few periods
    (cylinders just entering d+ or crossing a neighbour's echoes),
    and a cylinder keeps one identity (measured on the ring: two switches in the six
    drives, 0 ghosts)."""
    errs, ghosts, missing, in_view, switches = [], 0, 0, 0, 0
    for name, w, cyls in _drives():
        gaps = [math.hypot(a.x - b.x, a.y - b.y) - a.radius - b.radius
                for i, a in enumerate(cyls) for b in cyls[i + 1:]]
        assert min(gaps) > 0.4, name
        sc = replace(paper_ring, start=StartCfg(0.0, 0.0, 0.0, 0.0), obstacles=cyls)
        ids_of = {i: [] for i in range(len(cyls))}
        with drivers.create("pybullet", sc, sensors="rendered") as d:
            trk = ObstacleTracker(d.sonar_layout, within=D_PLUS)
            for st in _path(w):
                bodies = [int(b) for b in _echo_bodies(d, st)]
                est = trk(d.sonar_at(st), st.l, st.theta)
                exact = [math.hypot(st.x - c.x, st.y - c.y) - c.radius for c in cyls]
                assert min(exact) > 0.35, name                      # the drive never enters the sonar's blind range
                track_of = dict(zip(map(id, est.models), est.ids))
                claimed = {}
                for ob in est.objects:
                    tid = track_of[id(ob.model)]
                    if tid is None or not ob.sensors:      # (a track the ring cannot hear: no echoes)
                        continue
                    src = [bodies[s] for s in ob.sensors]
                    ci = max(set(src), key=src.count)
                    if ci < 0 or ci in claimed.values():
                        ghosts += 1
                        continue
                    claimed[tid] = ci
                    if exact[ci] <= D_PLUS:
                        errs.append(abs(ob.model.d_av - exact[ci]))
                        ids_of[ci].append(tid)
                for ci in range(len(cyls)):
                    if exact[ci] <= D_PLUS and bodies.count(ci) >= 2:
                        in_view += 1
                        missing += ci not in claimed.values()
        switches += sum(sum(a != b for a, b in zip(v, v[1:])) for v in ids_of.values())
    assert ghosts == 0
    assert max(errs) < TOL_D
    assert in_view > 400 and missing <= 0.02 * in_view
    assert switches <= 2


def test_implausible_fits_are_rejected_on_a_low_wide_cylinder(paper_ring):
    """A wide, low cylinder (radius 0.42 m, height 0.35 m) on which an unchecked fit
    finds concave circles behind M (d_av far below zero). 40 drives towards and past
    it with 2 cm range noise, tracked: no period within 0.75 m of the cylinder is off
    by more than 0.15 m or puts the obstacle inside the body (d_av below the body's 0.2 m radius). The drives stop at
    0.35 m: nearer, the sensors' ranges fall below range_min (0.15 m) and are
    clamped there, and no fit of them is exact (up to 0.36 m off at 0.28 m)."""
    cyl = CylinderCfg(2.0, 0.0, 0.42, 0.35)
    sc = replace(paper_ring, sensors=replace(paper_ring.sensors, sonar=replace(paper_ring.sensors.sonar, noise_m=0.02)),
                 start=StartCfg(0.0, 0.0, 0.0, 0.0), obstacles=[cyl])
    rng = np.random.default_rng(1)
    worst, periods = 0.0, 0
    with drivers.create("pybullet", sc, sensors="rendered") as d:
        for _ in range(40):
            y0, omega = rng.uniform(-0.9, 0.9), rng.uniform(-0.3, 0.3)
            st = world.RobotState(0.6, y0, rng.uniform(-0.3, 0.3), 0.0, 0.0)
            trk = ObstacleTracker(d.sonar_layout, within=D_PLUS)
            for _ in range(70):
                exact = math.hypot(st.x - cyl.x, st.y - cyl.y) - cyl.radius
                if exact < 0.35:        # the sonar's blind range (0.15 m from the sensors) begins
                    break
                est = trk(d.sonar_at(st), st.l, st.theta)
                if exact < 0.75:
                    periods += 1
                    assert est.model.d_av > 0.2
                    worst = max(worst, abs(est.model.d_av - exact))
                st = world.integrate(st, 0.25, omega, 0.0, 0.15)
    assert periods > 600
    assert worst < 0.15          # measured 0.104 m


def test_a_circle_the_robot_would_stand_in_is_rejected(paper):
    """One scan (1 cm noise) of two overlapping circles 0.61 m away: the multi-start
    fit's best circle has a 1.7 mm radius, 3 cm behind M: concave (nearer M than the
    echoes), d_av = −0.03 m, which an unchecked fit would give. A concave
    surface the robot is not inside is no surface at all, so the object is treated
    as flat through its echoes: d_av 0.51 m, positive and nearer the exact 0.61 m.
    (The scan is an input here, from the fitter's beam model, the one scene of the
    equivalence test's 600 with such a fit; the reference is the exact geometry.)"""
    from harness.perception import obstacle_from_sonar
    from harness.perception.sonar_fit import _fit_circle
    from harness.sensors import SonarLayout
    from harness.urdf import load_robot_description
    layout = SonarLayout.from_frames(load_robot_description(paper.robot.urdf).sonar_frames, paper.sensors.sonar)
    circles = [(0.246, 1.724, 1.132), (-0.015, 2.571, 0.701), (1.158, 0.753, 0.773)]
    r = np.array([0.544, 0.426, 0.426, 0.414, 0.417, 0.484] + [np.inf] * 10)
    exact = min(math.hypot(x, y) - rho for x, y, rho in circles)
    c, rho, _ = _fit_circle(layout, np.arange(6), r[:6])
    robot = np.vstack([[0.0, 0.0], np.column_stack([layout.x, layout.y])])
    inside = np.hypot(*(robot - c).T) < rho
    echoes = np.column_stack([layout.x[:6] + r[:6] * np.cos(layout.yaw[:6]),
                              layout.y[:6] + r[:6] * np.sin(layout.yaw[:6])])
    # nearer M than its echoes, so they would come off its inside (a concave wall), which
    # needs the robot inside it: M and every sensor lie outside
    assert math.hypot(*c) < np.hypot(*echoes.T).mean() and not inside.any()
    est = obstacle_from_sonar(r, layout)
    assert est.objects[0].rejected
    assert 0.2 < est.model.d_av and abs(est.model.d_av - exact) < 0.11
