"""The sonar's obstacle model over time: the circle fit's starts, the track's motion
model, and the tracked estimate on PyBullet's ray-cast ring against the exact
cylinder geometry."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers import Command
from harness import world
from harness.perception import ObstacleTracker, obstacle_from_sonar
from harness.sensors import beam_ranges
from harness.scenario import CylinderCfg, StartCfg


def _in_robot_frame(st: world.RobotState, x: float, y: float) -> np.ndarray:
    c, s = math.cos(st.theta), math.sin(st.theta)
    dx, dy = x - st.x, y - st.y
    return np.array([c * dx + s * dy, -s * dx + c * dy])


@pytest.mark.parametrize("v,omega", [(0.2, 0.0), (0.2, 0.6), (-0.15, -0.4), (0.0, 1.0)])
def test_track_prediction_is_the_rigid_motion_of_the_base(sonar_layout, v, omega):
    """The predicted circle is the static circle seen from where eq. 1 took the base
    (exact arc), from the odometry's Δl and Δθ alone."""
    st0 = world.RobotState(0.3, -0.2, 0.7, 0.0, 1.5)
    cx, cy, rho = 1.1, 0.4, 0.3
    trk = ObstacleTracker(sonar_layout)
    trk.x = np.r_[_in_robot_frame(st0, cx, cy), math.log(rho)]
    trk.info = np.eye(3) * 1e4
    trk.odo = (st0.l, st0.theta)
    st1 = world.integrate(st0, v, omega, 0.0, 0.45)
    pr = trk.predicted(st1.l, st1.theta)
    np.testing.assert_allclose(pr.mean[:2], _in_robot_frame(st1, cx, cy), atol=1e-12)
    assert pr.mean[2] == pytest.approx(math.log(rho))
    # the odometry's error only ever widens the prior
    P1 = np.linalg.inv(pr.S.T @ pr.S)
    assert np.all(np.linalg.eigvalsh(P1) > 1e-4 - 1e-12)


def test_one_scan_fit_recovers_circles_all_around_the_ring(sonar_layout):
    """Noise-free beam-model ranges (the sonar fake's) of a cylinder at any bearing and
    distance within ξ+ (beyond the sensors' 15 cm blind range): the multi-start fit
    recovers d_av and the normal. A single start on the nearest echo's axis fell into
    another minimum, 0.19 rad off, for 16 of these 144."""
    worst_n, worst_d = 0.0, 0.0
    for bearing in np.linspace(-math.pi, math.pi, 24, endpoint=False):
        for d_av in (0.4, 0.5, 0.65):
            for rho in (0.25, 0.4):
                c = (d_av + rho) * np.array([math.cos(bearing), math.sin(bearing)])
                r = beam_ranges(sonar_layout, [(c[0], c[1], rho)])
                m = obstacle_from_sonar(r, sonar_layout).model
                worst_n = max(worst_n, abs(math.remainder(m.normal_angle - (bearing + math.pi), math.tau)))
                worst_d = max(worst_d, abs(m.d_av - d_av))
    assert worst_n < 0.02 and worst_d < 0.005


def test_another_object_drops_the_track(sonar_layout):
    """A track of one cylinder is not forced onto another: the second (its echoes on
    neighbouring sensors confirm each other) is fitted afresh, and tracked from the
    next period on."""
    trk = ObstacleTracker(sonar_layout)
    a, b = (0.8, 0.5, 0.25), (-0.3, -0.75, 0.4)
    for _ in range(3):
        est = trk(beam_ranges(sonar_layout, [a]), 0.0, 0.0)
    assert est.tracked
    est = trk(beam_ranges(sonar_layout, [b]), 0.0, 0.0)
    assert not est.tracked
    assert est.model.d_av == pytest.approx(math.hypot(b[0], b[1]) - b[2], abs=0.005)
    assert trk(beam_ranges(sonar_layout, [b]), 0.0, 0.0).tracked
    # no odometry heading: nothing is carried
    assert not trk(beam_ranges(sonar_layout, [b]), 0.0, None).tracked and trk.x is None


def test_a_lone_echo_stands_once_the_next_firing_repeats_it(sonar_layout):
    """A lone echo (no neighbour at its range, no track explaining it) is held back
    until its sensor's next firing agrees; one that does not repeat (crosstalk) is
    never an obstacle; two neighbours at one range stand at once."""
    lone = np.full(16, np.inf)
    lone[3] = 0.45
    trk = ObstacleTracker(sonar_layout)
    assert trk(lone, 0.0, 0.0).model is None
    est = trk(lone, 0.0, 0.0)
    assert est.model is not None and est.model.d_av == pytest.approx(0.45 + 0.2, abs=0.01)
    trk = ObstacleTracker(sonar_layout)
    for k in range(6):                      # a spurious echo on another sensor each firing
        spur = np.full(16, np.inf)
        spur[(3 * k) % 16] = 0.3 + 0.05 * k
        assert trk(spur, 0.0, 0.0).model is None
    pair = np.full(16, np.inf)
    pair[[5, 6]] = 0.5
    assert ObstacleTracker(sonar_layout)(pair, 0.0, 0.0).model is not None
    # a stamped reading of a firing already weighed is not a new firing
    trk = ObstacleTracker(sonar_layout)
    stamps = np.zeros(16)
    assert trk(lone, 0.0, 0.0, stamps=stamps).model is None
    assert trk(lone, 0.0, 0.0, stamps=stamps).model is None        # the same firing again: no news
    assert trk(lone, 0.0, 0.0, stamps=stamps + 0.15).model is not None


@pytest.mark.pybullet
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tracking_holds_the_obstacle_model_on_the_pybullet_ring(paper_ring, seed):
    """Driving past a cylinder, the ring on PyBullet's world (1 cm + 1 % noise) through
    the tracker gives the normal at Q within 0.1 rad (measured 0.084 at worst over the
    four seeds) and d_av within 2.5 cm of the exact geometry in every period inside ξ+. One scan alone gives 0.1–0.19 rad with
    this seed set; on the paper mission such errors, up to 0.8 rad, turned the base
    off its path around the first obstacle (see docs/reference.md, "The PyBullet backend")."""
    cyl = CylinderCfg(1.5, 0.75, 0.25, 1.5)
    sc = replace(paper_ring, seed=seed, start=StartCfg(0.0, 0.0, 0.0, 0.0), obstacles=[cyl])
    err_n, err_d, held = [], [], 0
    from harness.perception import Perception
    with drivers.create("pybullet", sc) as d:
        seen = Perception(sc.camera, sonar_layout=d.sonar_layout)     # the readings placed by their firing times
        for _ in range(60):
            obs = d.read()
            gt = d.ground_truth()
            d_av, normal, _, _ = world.nearest_obstacle(world.RobotState(gt.x, gt.y, gt.theta, 0.0), sc.cylinders)
            est = seen(obs)[0].sonar
            if d_av < sc.control.d_plus:
                err_n.append(abs(math.remainder(est.model.normal_angle - normal, math.tau)))
                err_d.append(abs(est.model.d_av - d_av))
                held += est.tracked
            d.write(Command(0.2, 0.0, 0.0))
            d.advance(sc.Ts)
    assert len(err_n) >= 25
    assert max(err_n) < 0.1 and max(err_d) < 0.025
    assert held >= len(err_n) - 2
