"""The same checks, unchanged, against every registered backend."""

from __future__ import annotations

import contextlib
import math
import time
import uuid
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers import Command, DriverStateError
from harness.perception import Perception

# and the simulated backends behind the impairments wrapper (drivers.impaired), which
# must keep the protocol: the models that leave eq. 1's motion within the suite's 2 %
# (a dead time, the motors' acceleration bound or a wheel error move the plant off it by
# design: tests/test_impairments.py)
IMPAIRED = ("impaired:kinematic", "impaired:pybullet")
BACKENDS = drivers.available() + list(IMPAIRED)


def impairments_block():
    from harness.impairments import ActuatorsImp, Impairments, TimingImp
    return Impairments(timing=TimingImp(frame_drop=0.2, sonar_age_s=0.15),
                       actuators=ActuatorsImp(encoder_counts=4096, pan_backlash=0.002))


@pytest.fixture(scope="session")
def robot_camera(nominal, tmp_path_factory):
    """The robot backend's camera fake: a recorded video of the target (and its
    calibration file)."""
    from drivers.robot.fakes import record_camera_video
    return record_camera_video(nominal, tmp_path_factory.mktemp("robot") / "camera.avi")


class Backend:
    """A backend under test, with what it needs beyond the scenario to run here: the
    CAN backends get a fresh in-process bus with the motor node; the robot also gets
    a sonar node and a recorded video as its camera."""

    def __init__(self, name: str, stack: contextlib.ExitStack, request):
        self.name, self.impaired = name.removeprefix("impaired:"), name.startswith("impaired:")
        self.cls = drivers.get_driver_class(self.name)
        channel = f"conf-{uuid.uuid4().hex[:8]}"
        self.options: dict = {}
        if name == "hil":
            self.options = {"interface": "virtual", "channel": channel, "world": "kinematic", "motor_node": "thread"}
        elif name == "robot":
            from drivers.robot.fakes import FakeNodes, calibration_path
            video = request.getfixturevalue("robot_camera")
            nominal = request.getfixturevalue("nominal")
            stack.enter_context(FakeNodes(channel, "virtual", nominal.robot.urdf, [(1.0, 0.4, 0.3)]))
            self.options = {"interface": "virtual", "channel": channel, "camera": str(video),
                            "calibration": str(calibration_path(video))}

    def make(self, sc):
        if self.impaired:
            from drivers.impaired import ImpairedDriver
            return ImpairedDriver(self.cls, replace(sc, impairments=impairments_block()), **self.options)
        return drivers.create(self.name, sc, **self.options)


# the backends that need PyBullet (the robot's: its camera fake is a video PyBullet renders),
# and those that run in real time (a motion test waits its periods out)
NEEDS_PYBULLET = {"pybullet", "impaired:pybullet", "robot"}
REAL_TIME = {"hil", "robot"}


def _backends(slow=frozenset()) -> list:
    return [pytest.param(b, id=b, marks=[m for m, on in ((pytest.mark.pybullet, b in NEEDS_PYBULLET),
                                                         (pytest.mark.slow, b in slow)) if on])
            for b in BACKENDS]


@pytest.fixture(params=_backends())
def backend(request):
    with contextlib.ExitStack() as stack:
        yield Backend(request.param, stack, request)


def test_registry_lists_the_builtin_backends():
    assert {"kinematic", "pybullet"} <= set(drivers.available())


def test_an_installed_package_adds_a_backend_through_the_entry_point_group(tmp_path, monkeypatch):
    """A distribution on the path that declares ``harness.drivers`` entry points is
    found (the scan is cached once a process: cleared here before and after)."""
    from drivers import registry

    dist = tmp_path / "harness_fake_backend-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: harness-fake-backend\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[harness.drivers]\nfakeopt = tests.fake_drivers:OptionDriver\n")
    registry._plugins.cache_clear()
    assert "fakeopt" not in drivers.available()
    monkeypatch.syspath_prepend(str(tmp_path))
    registry._plugins.cache_clear()
    scans = []
    real = registry.entry_points
    monkeypatch.setattr(registry, "entry_points", lambda **kw: scans.append(kw) or real(**kw))
    try:
        assert "fakeopt" in drivers.available()
        assert registry.get_driver_class("fakeopt").__name__ == "OptionDriver"
        assert registry.get_driver_class("kinematic").__name__ == "KinematicDriver"
        assert scans == [{"group": "harness.drivers"}]        # one scan for every look-up since
    finally:
        registry._plugins.cache_clear()


def test_unknown_backend_is_a_clear_error(nominal):
    with pytest.raises(drivers.DriverConfigurationError, match="unknown driver 'nope'.*kinematic"):
        drivers.create("nope", nominal)


def test_io_before_activate_fails(backend, nominal):
    d = backend.make(nominal)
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
    with backend.make(nominal) as d:
        perceive = Perception.for_run(nominal, d)
        stamps = []
        for _ in range(5):
            obs, inp = perceive(d.read())
            assert all(math.isfinite(v) for v in _numeric_fields(obs))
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
    d = backend.make(nominal)
    d.close()                     # never configured
    d.close()
    d2 = backend.make(nominal)
    with d2:
        d2.read()
    assert d2.state == "finalized"
    d2.close()
    with pytest.raises(DriverStateError):
        d2.read()


def test_deactivate_then_reactivate(backend, nominal):
    d = backend.make(nominal)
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
    with backend.make(sc) as d:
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
    c = _run(backend, replace(noisy, seed=noisy.seed + 1))
    px = slice(3, None)
    if backend.cls.simulated:
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)      # the noise really comes from the seed
    elif not getattr(backend.cls, "seeded", True):
        # physical sensors: the same input (the recorded video) gives the same
        # detections, and no seed changes them
        assert np.max(np.abs(a[:, px] - b[:, px])) < 0.05
        assert np.max(np.abs(a[:, px] - c[:, px])) < 0.05
    else:
        # wall-clock backends: timing moves the robot by micrometres between runs; the
        # seeded pixel noise (0.5 px) must be the same draw, a different seed another one
        assert np.max(np.abs(a[:, px] - b[:, px])) < 0.05
        assert np.max(np.abs(a[:, px] - c[:, px])) > 0.3


@pytest.mark.parametrize("backend", _backends(slow=REAL_TIME), indirect=True)
def test_commands_move_the_robot_as_eq1(backend, nominal):
    """Driving straight at v for n periods advances l by n·v·Ts (odometry)."""
    with backend.make(nominal) as d:
        l0 = d.read().l
        for _ in range(10):
            d.write(Command(0.2, 0.0, 0.0))
            if d.simulated:
                d.advance(nominal.Ts)
            else:
                time.sleep(nominal.Ts)             # real time: the motors need the period
        if d.simulated:
            assert d.read().l - l0 == pytest.approx(10 * 0.2 * nominal.Ts, rel=0.02)
        else:                                      # motor lag and the schedule's lead: a few percent
            assert d.read().l - l0 == pytest.approx(10 * 0.2 * nominal.Ts, rel=0.15)


def test_ground_truth_matches_the_start_pose(backend, nominal):
    with backend.make(nominal) as d:
        gt = d.ground_truth()
        if backend.name == "robot":
            assert gt is None                  # the physical robot has no simulator truth
            return
        st = nominal.start_state()
        assert (gt.x, gt.y, gt.theta, gt.theta_pl) == pytest.approx((st.x, st.y, st.theta, st.theta_pl), abs=1e-3)
        assert not gt.collision and gt.occluded == 0 and gt.out_of_view == 0


@pytest.mark.parametrize("backend", _backends(slow=REAL_TIME), indirect=True)
def test_odometry_heading_follows_omega(backend, nominal):
    """Turning on the spot at ω for n periods turns the odometry heading by n·ω·Ts
    (r(φ_R − φ_L)/s from the wheels); the sonar track moves with it."""
    with backend.make(nominal) as d:
        h0 = d.read().heading
        assert h0 is not None and abs(h0) < 1e-3
        for _ in range(10):
            d.write(Command(0.0, 0.4, 0.0))
            if d.simulated:
                d.advance(nominal.Ts)
            else:
                time.sleep(nominal.Ts)
        turned = d.read().heading - h0
        assert turned == pytest.approx(10 * 0.4 * nominal.Ts, rel=0.02 if d.simulated else 0.15)


def _numeric_fields(obs) -> list[float]:
    """The observation's numbers that must be finite whatever the backend: t, φ, l and the
    depths of the points seen."""
    vals = [obs.t, obs.phi, obs.l]
    if obs.features is not None:
        vals += [x for x in obs.features.depths if math.isfinite(x)]
    return vals
