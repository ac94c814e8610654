"""The same checks, unchanged, against every registered backend: drivers.conformance's,
which a plugin backend's author runs with ``check_driver``."""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers.conformance import (CHECKS, ConformanceError, check_driver, commands_move_the_robot_as_eq1,
                                 odometry_heading_follows_omega, run_check)
from drivers.kinematic import KinematicDriver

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


# the checks that wait their periods out on a real-time backend
WAITS = {commands_move_the_robot_as_eq1, odometry_heading_follows_omega}


def _cases() -> list:
    """(backend, check) for every backend and every check, marked as they need."""
    return [pytest.param(b.values[0], check, id=f"{b.id}-{check.__name__}",
                         marks=list(b.marks) + ([pytest.mark.slow] if check in WAITS and b.values[0] in REAL_TIME
                                                else []))
            for b in _backends() for check in CHECKS]


@pytest.fixture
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


@pytest.mark.parametrize("backend,check", _cases(), indirect=["backend"])
def test_the_backend_keeps_the_protocol(backend, check, nominal, noisy):
    """drivers.conformance's checks (the public ``check_driver``), one at a time."""
    run_check(check, backend.make, nominal, noisy)


class _OdometryTwiceTheWheels(KinematicDriver):
    """A broken backend: its odometry reports twice the distance driven."""

    def _read(self):
        obs = super()._read()
        return replace(obs, l=2.0 * obs.l)


class _NoiseIgnoresTheSeed(KinematicDriver):
    """A broken backend: its pixel noise is drawn from a fixed seed, not the scenario's."""

    def _reset(self):
        super()._reset()
        self.rng = np.random.default_rng(0)


def test_check_driver_passes_a_conforming_backend(nominal, noisy):
    check_driver(lambda sc: KinematicDriver(sc), nominal, noisy)


@pytest.mark.parametrize("broken,rule", [(_OdometryTwiceTheWheels, "commands_move_the_robot_as_eq1"),
                                         (_NoiseIgnoresTheSeed, "same_seed_same_run")])
def test_check_driver_names_the_rule_a_backend_breaks(broken, rule, nominal, noisy):
    with pytest.raises(ConformanceError) as e:
        check_driver(lambda sc: broken(sc), nominal, noisy)
    assert e.value.check == rule and str(e.value).startswith(rule + ": ")
