"""The same checks, unchanged, against every registered backend."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers import Command, DriverStateError
from harness.perception import Perception

BACKENDS = drivers.available()


def test_registry_lists_the_builtin_backends():
    assert {"kinematic", "pybullet"} <= set(BACKENDS)


def test_unknown_backend_is_a_clear_error(nominal):
    with pytest.raises(drivers.DriverConfigurationError, match="unknown driver 'nope'.*kinematic"):
        drivers.create("nope", nominal)


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


def test_io_before_activate_fails(backend, nominal):
    d = drivers.create(backend, nominal)
    with pytest.raises(DriverStateError):
        d.write(Command.zero())
    with pytest.raises(DriverStateError):
        d.read()
    d.configure()
    with pytest.raises(DriverStateError, match="activate"):
        d.write(Command(0.1, 0.0, 0.0))
    with pytest.raises(DriverStateError):
        d.configure()            # twice
    d.close()


def test_reads_are_finite_and_time_stamped(backend, nominal):
    """Through the perception pipeline, every backend yields the 4 target points."""
    with drivers.create(backend, nominal) as d:
        perceive = Perception.for_run(nominal, d)
        stamps = []
        for _ in range(5):
            obs, inp = perceive(d.read())
            assert all(math.isfinite(v) for v in obs.numeric_fields())
            assert obs.features is not None and obs.features.points_px.shape == (4, 2)
            assert np.all(np.isfinite(inp.X)) and np.all(np.isfinite(inp.Y)) and np.all(inp.z > 0)
            stamps.append(obs.t)
            d.write(Command(0.2, 0.05, -0.02))
            if d.simulated:
                d.advance(nominal.Ts)
        assert np.all(np.diff(stamps) > 0)
        if d.simulated:
            np.testing.assert_allclose(np.diff(stamps), nominal.Ts)


def test_close_is_idempotent_and_final(backend, nominal):
    d = drivers.create(backend, nominal)
    d.close()                     # never configured
    d.close()
    d2 = drivers.create(backend, nominal)
    with d2:
        d2.read()
    assert d2.state == "finalized"
    d2.close()
    with pytest.raises(DriverStateError):
        d2.read()


def test_deactivate_then_reactivate(backend, nominal):
    d = drivers.create(backend, nominal)
    d.configure()
    d.activate()
    d.write(Command(0.3, 0.0, 0.0))
    d.deactivate()
    assert d.state == "inactive"
    with pytest.raises(DriverStateError):
        d.write(Command.zero())
    d.activate()
    d.read()
    d.close()


def _run(backend, sc, n=20):
    out = []
    with drivers.create(backend, sc) as d:
        perceive = Perception.for_run(sc, d)
        for k in range(n):
            obs, _ = perceive(d.read())
            out.append(np.concatenate([[obs.t, obs.phi, obs.l], obs.features.points_px.ravel()]))
            d.write(Command(0.2, 0.1 * math.sin(k), 0.05))
            if d.simulated:
                d.advance(sc.Ts)
    return np.array(out)


def test_same_seed_same_run(backend, noisy):
    a, b = _run(backend, noisy), _run(backend, noisy)
    np.testing.assert_array_equal(a, b)
    c = _run(backend, replace(noisy, seed=noisy.seed + 1))
    assert not np.array_equal(a, c)      # the noise really comes from the seed


def test_commands_move_the_robot_as_eq1(backend, nominal):
    """Driving straight at v for n periods advances l by n·v·Ts (odometry)."""
    with drivers.create(backend, nominal) as d:
        l0 = d.read().l
        for _ in range(10):
            d.write(Command(0.2, 0.0, 0.0))
            if d.simulated:
                d.advance(nominal.Ts)
        assert d.read().l - l0 == pytest.approx(10 * 0.2 * nominal.Ts, rel=0.02)


def test_ground_truth_matches_the_start_pose(backend, nominal):
    with drivers.create(backend, nominal) as d:
        gt = d.ground_truth()
        st = nominal.start_state()
        assert (gt.x, gt.y, gt.theta, gt.theta_pl) == pytest.approx((st.x, st.y, st.theta, st.theta_pl), abs=1e-3)
        assert not gt.collision and gt.occluded == 0 and gt.out_of_view == 0
