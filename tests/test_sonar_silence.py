"""What a silent cone says of a circle: ``grazing_echoes`` against a dense ray cast,
and a tracked obstacle that one sensor alone hears, orbited, against the truth."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from harness import world
from harness.perception.sonar_objects import grazing_echoes


def _cast(layout, cx, cy, rho, rays=4001):
    """Each sensor's nearest echo from the circle by rays across its cone: a ray echoes
    where it meets the circle at an incidence within ``layout.cutoff``; inf where none."""
    out = np.full(len(layout.x), np.inf)
    u = np.linspace(-layout.half_beam, layout.half_beam, rays)
    for i in range(len(layout.x)):
        a = layout.yaw[i] + u
        dx, dy = np.cos(a), np.sin(a)
        wx, wy = cx - layout.x[i], cy - layout.y[i]
        along = dx * wx + dy * wy
        perp2 = wx * wx + wy * wy - along * along
        hit = (along > 0) & (perp2 <= rho * rho)
        t = along - np.sqrt(np.maximum(rho * rho - perp2, 0.0))
        nx, ny = (layout.x[i] + t * dx - cx) / rho, (layout.y[i] + t * dy - cy) / rho
        facing = -(nx * dx + ny * dy) >= math.cos(layout.cutoff) - 1e-12
        ok = hit & facing & (t > 0)
        if ok.any():
            out[i] = float(t[ok].min())
    return out


@pytest.mark.parametrize("seed", range(6))
def test_grazing_echoes_against_a_dense_ray_cast(sonar_layout, seed):
    """Random circles around the ring, cut-offs of 22.5° and 60°: every sensor's echo
    (or none) as 4,001 rays across its cone give it, within 2 mm; circles within 1 mm
    of a cone's echoing reach (where 4,001 rays cannot decide) are left out."""
    rng = np.random.default_rng(seed)
    checked = 0
    for cutoff in (22.5, 60.0):
        lay = replace(sonar_layout, cutoff=math.radians(cutoff))
        for _ in range(25):
            rho = float(rng.uniform(0.02, 0.8))
            b, d = rng.uniform(-math.pi, math.pi), rng.uniform(0.25 + rho, 2.0 + rho)
            cx, cy = d * math.cos(b), d * math.sin(b)
            got, want = grazing_echoes(lay, cx, cy, rho), _cast(lay, cx, cy, rho)
            # the cone's reach: how far the circle is from echoing in each cone
            wx, wy = cx - lay.x, cy - lay.y
            dist = np.hypot(wx, wy)
            psi = np.arccos(np.clip((np.cos(lay.yaw) * wx + np.sin(lay.yaw) * wy) / dist, -1, 1))
            phi = np.maximum(psi - lay.half_beam, 0.0)
            edge = np.abs(dist * np.sin(phi) - rho * math.sin(lay.cutoff)) < 1e-3
            sure = ~edge | (phi == 0.0)
            assert np.array_equal(np.isfinite(got[sure]), np.isfinite(want[sure])), (cx, cy, rho, got, want)
            both = sure & np.isfinite(got)
            assert np.all(np.abs(got[both] - want[both]) < 2e-3), (got[both], want[both])
            checked += int(both.sum())
    assert checked > 30, checked


def test_a_wall_at_30_degrees_is_heard_by_no_cone_the_ring_would_not_hear(sonar_layout):
    """A huge circle (a wall) whose nearest point lies 30° off a cone's axis: beyond a
    22.5° cut-off plus the half-beam none of that cone echoes; at 10° off the axis
    (inside the half-beam) the cone hears it at its normal distance."""
    lay = replace(sonar_layout, cutoff=math.radians(22.5))
    i = 0
    sx, sy, yaw = lay.x[i], lay.y[i], lay.yaw[i]
    for off, heard in ((math.radians(12.5 + 22.5 + 5), False), (math.radians(10.0), True)):
        R, gap = 50.0, 1.0
        cx, cy = sx + (gap + R) * math.cos(yaw + off), sy + (gap + R) * math.sin(yaw + off)
        r = grazing_echoes(lay, cx, cy, R)[i]
        assert math.isfinite(r) == heard, (math.degrees(off), r)
        if heard:
            assert abs(r - gap) < 1e-9


@pytest.mark.parametrize("groups", [1, 4])
def test_an_orbited_obstacle_one_sensor_hears_stays_where_it_is(paper_ring, groups):
    """The kinematic backend's ring (noise 1.2 cm + 1 %/m) while the base orbits a
    0.33 m cylinder at 0.41 m from M (v = 0.2 m/s, ω = 0.27 rad/s): the cylinder stays
    abeam, on one sensor's axis, where that sensor alone hears it. The tracked
    obstacle's normal angle against the truth each period: mean error within
    ±0.03 rad, spread under 0.08 rad. (A track born too large, which the silent
    neighbouring cones did not contradict, drifted round the base: mean −0.13 rad.)"""
    import drivers
    from harness.messages import Command
    from harness.perception.pipeline import Perception

    v, w = 0.2, 0.27
    son = replace(paper_ring.sensors.sonar, groups=groups, fire_interval_s=paper_ring.Ts / groups,
                  noise_m=0.012, noise_per_m=0.01)
    ob = world.Cylinder(0.0, v / w, 0.33, 0.4)
    sc = replace(paper_ring, sensors=replace(paper_ring.sensors, sonar=son), obstacles=[ob], boxes=[],
                 start=replace(paper_ring.start, x=0.0, y=0.0, theta=0.0), seed=3)
    d = drivers.get_driver_class("kinematic")(sc)
    d.configure()
    d.activate()
    per = Perception.for_run(sc, d)
    err = []
    for k in range(120):
        obs = d.read()
        seen, _ = per(obs)
        st = d.plant_state()
        c, s = math.cos(st.theta), math.sin(st.theta)
        tx, ty = c * (ob.x - st.x) + s * (ob.y - st.y), -s * (ob.x - st.x) + c * (ob.y - st.y)
        if k > 10:
            assert seen.obstacle is not None
            err.append(math.remainder(seen.obstacle.normal_angle - math.atan2(-ty, -tx), 2 * math.pi))
        d.write(Command(v, w, 0.0))
        d.advance(sc.Ts)
    d.close()
    e = np.array(err)
    assert abs(e.mean()) < 0.03 and e.std() < 0.08, (e.mean(), e.std())


def test_a_track_predicted_behind_its_echoes_is_not_coasted_on(sonar_layout):
    """Room seed 0 #451 at t = 3.75 s (the recorded period): the base beside a box's
    face, which sensors 12-14 hear at 0.18-0.21 m; the one track lies 0.86 m away (a
    circle from earlier echoes, its centre barely determined). That group's fresh fit
    is implausible, and coasting on the track's prediction put the box 0.47 m farther
    than it is: the base stood still against the echo barrier until the run was
    called blocked. An echo at r from a sensor at S bounds d_av by |S| + r, so the
    group's model is the flat surface through its echoes, checked against the box's
    exact distance from the true pose."""
    from harness.perception.sonar_fit import CirclePrior
    from harness.perception.sonar_objects import _sonar_objects

    inf = math.inf
    ranges = np.array([2.548, inf, inf, 1.431, 1.319, 1.33, inf, 2.1, 1.969, 2.052, inf, inf, 0.181, 0.181, 0.214,
                       inf])
    S = np.array([[9.444336531144007, -19.553522080131728, -6.509148370592132],
                  [0.0, 7.270906741467482e-05, 1.9625733297251587e-05], [0.0, 0.0, 1.427988695324891]])
    prior = CirclePrior(np.array([0.26911440299532985, -1.1265730095824587, -1.2039728043259361]), S)
    objects = _sonar_objects(ranges, sonar_layout, priors=[prior], bounds=[(0.532, 1.244)], merge=True)
    [ob] = [o for o in objects if 13 in o.sensors]
    assert ob.sensors == (12, 13, 14) and ob.track == 0 and ob.rejected      # the coasting branch
    assert not ob.coasted and math.isinf(ob.model.radius)
    box = world.Box(1.573009443397563, 0.38853094474012284, 0.19857827093818425, 0.8097607531822323,
                    0.5230539317148805, 0.9)
    d_av, normal = world.box_model(world.RobotState(1.179564074, 0.969987713, -0.12219498, 0.0), box)
    assert d_av == pytest.approx(0.386, abs=1e-3)
    assert abs(ob.model.d_av - d_av) < 0.03 and abs(ob.model.normal_angle - normal) < 0.05
