"""Dead-time compensation (harness.control.predictor): the prediction at t + d against
what the exact sensors read at t + d, on a plant that applies each command d late."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from drivers import Command
from drivers.impaired import ImpairedDriver
from drivers.kinematic import KinematicDriver
from harness.control import ObstacleModel
from harness.control.predictor import DeadTimePredictor, move_obstacle
from harness.impairments import Impairments, TimingImp
from harness.perception import Perception
from harness.scenario import SCENARIO_DIR, load_scenario

TS = 0.15


@pytest.mark.parametrize("k", [1, 2])
def test_the_prediction_is_what_the_sensors_read_d_later(k):
    paper = load_scenario(SCENARIO_DIR / "paper.yaml")
    d = k * TS
    sc = replace(paper, impairments=Impairments(timing=TimingImp(dead_time_s=d)))
    perception = Perception(sc.camera)
    pred = DeadTimePredictor(d, TS, sc.geometry)
    rng = np.random.default_rng(5)
    cmds = rng.uniform([0.05, -0.3, -0.4], [0.3, 0.3, 0.4], (14, 3))
    inputs, predicted = [], []
    with ImpairedDriver(KinematicDriver, sc) as drv:
        for c in cmds:
            _, inp = perception(drv.read())
            inputs.append(inp)
            predicted.append(pred.predict(inp))
            pred.record(inp.t, c)
            drv.write(Command(*c))
            drv.advance(TS)
    checked = 0
    for now, later in zip(predicted[:-k], inputs[k:]):
        assert now.t == pytest.approx(later.t)
        np.testing.assert_allclose(now.X, later.X, atol=1e-7)
        np.testing.assert_allclose(now.Y, later.Y, atol=1e-7)
        np.testing.assert_allclose(now.z, later.z, atol=1e-7)
        assert now.phi == pytest.approx(later.phi, abs=1e-12)
        assert now.l == pytest.approx(later.l, abs=1e-12)
        assert now.heading == pytest.approx(later.heading, abs=1e-12)
        # the closest cylinder (the exact sensors report it at any range), and those within
        # d+ (the only ones reported; one entering d+ over d is not known at t)
        assert now.obstacle.d_av == pytest.approx(later.obstacle.d_av, abs=1e-9)
        assert now.obstacle.normal_angle == pytest.approx(later.obstacle.normal_angle, abs=1e-9)
        near = [o for o in now.obstacles if o.d_av <= sc.control.d_plus]
        assert [o.d_av for o in near] == pytest.approx([o.d_av for o in later.obstacles][:len(near)], abs=1e-9)
        checked += 1
    assert checked == len(cmds) - k
    assert sum(bool(i.obstacles) for i in inputs) >= 3          # obstacles within d+ were predicted too
    # and the prediction is not the reading: the commands moved the robot over d
    assert max(abs(p.l - i.l) for p, i in zip(predicted, inputs)) > 0.01


def test_the_segments_over_the_dead_time_are_the_commands_that_land_in_it():
    pred = DeadTimePredictor(0.2, TS, load_scenario(SCENARIO_DIR / "nominal.yaml").geometry)
    a, b, c = np.array([1.0, 0, 0]), np.array([2.0, 0, 0]), np.array([3.0, 0, 0])
    pred.record(0.0, a)
    pred.record(0.15, b)
    pred.record(0.30, c)
    # at t = 0.45, over [0.45, 0.65]: b (landed at 0.35) until c lands at 0.50
    segs = pred.segments(0.45)
    assert [round(h, 12) for h, _ in segs] == [0.05, 0.15]
    assert [q[0] for _, q in segs] == [2.0, 3.0]


def test_a_zero_dead_time_predicts_nothing():
    nominal = load_scenario(SCENARIO_DIR / "nominal.yaml")
    pred = DeadTimePredictor(0.0, TS, nominal.geometry)
    _, inp = Perception(nominal.camera)(KinematicDriver(nominal).__enter__().read())
    assert pred.predict(inp) is inp
    from harness.run import make_controller
    assert make_controller(nominal).predictor is None        # the shipped controller.yaml: dead_time_s 0


def test_a_wall_and_a_cylinder_move_as_exact_geometry_says():
    # a wall 1 m ahead (normal from the wall to M points back: angle π); drive 0.3 m forward
    wall = ObstacleModel(1.0, math.pi, math.inf)
    moved = move_obstacle(wall, 0.3, 0.0, 0.0)
    assert moved.d_av == pytest.approx(0.7) and abs(math.cos(moved.normal_angle) + 1) < 1e-12
    # a cylinder of radius 0.5 whose centre is at (2, 1) in the robot frame; the robot moves
    # to (0.5, 0.2) and turns by 0.3: the centre's new coordinates by rotation
    c = np.array([2.0, 1.0])
    cyl = ObstacleModel(float(np.hypot(*c)) - 0.5, math.atan2(-c[1], -c[0]), 0.5)
    m = move_obstacle(cyl, 0.5, 0.2, 0.3)
    rot = np.array([[math.cos(0.3), math.sin(0.3)], [-math.sin(0.3), math.cos(0.3)]])
    c2 = rot @ (c - [0.5, 0.2])
    assert m.d_av == pytest.approx(np.hypot(*c2) - 0.5, abs=1e-12)
    assert m.normal_angle == pytest.approx(math.atan2(-c2[1], -c2[0]), abs=1e-12)
