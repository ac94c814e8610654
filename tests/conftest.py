from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from harness.scenario import SCENARIO_DIR, SensorsCfg, load_scenario


@pytest.fixture(scope="session")
def nominal():
    return load_scenario(SCENARIO_DIR / "nominal.yaml")


@pytest.fixture(scope="session")
def paper():
    return load_scenario(SCENARIO_DIR / "paper.yaml")


@pytest.fixture(scope="session")
def paper_ring(paper):
    """The paper mission heard through the sonar ring (paper.yaml takes each obstacle's
    exact model)."""
    return replace(paper, sensors=replace(paper.sensors, sonar=replace(paper.sensors.sonar, model="ring")))


@pytest.fixture(scope="session")
def sonar_layout(paper):
    """The shipped sonar ring: the URDF's sensor frames and the paper mission's beam."""
    from harness.sensors import SonarLayout
    from harness.urdf import load_robot_description
    return SonarLayout.from_frames(load_robot_description(paper.robot.urdf).sonar_frames, paper.sensors.sonar)


@pytest.fixture(scope="session")
def noisy(nominal):
    return replace(nominal, sensors=SensorsCfg(mode="geometric", pixel_noise_px=0.5), seed=7)


@pytest.fixture
def write_yaml(tmp_path: Path):
    """Write a scenario text next to copies of the shared robot/controller files."""
    import shutil

    cfg = SCENARIO_DIR.parent
    (tmp_path / "configs").mkdir()
    shutil.copy(cfg / "robot.yaml", tmp_path / "configs" / "robot.yaml")
    shutil.copy(cfg / "controller.yaml", tmp_path / "configs" / "controller.yaml")
    (tmp_path / "configs" / "scenarios").mkdir()
    shutil.copytree(cfg.parent / "urdf", tmp_path / "urdf")

    def write(text: str, name: str = "s.yaml") -> Path:
        p = tmp_path / "configs" / "scenarios" / name
        p.write_text(text)
        return p

    return write


def pytest_configure(config):
    # the fast tier, `pytest -m "not slow"`, runs in under a minute on a 2-core machine
    config.addinivalue_line("markers", "slow: takes more than about a second on 2 cores (a whole mission, a campaign, "
                                       "real-time waits); deselected by the fast tier")
    config.addinivalue_line("markers", "pybullet: needs PyBullet (the simulator, its renderer, or a video the "
                                       "robot's fakes record with it)")
    config.addinivalue_line("markers", "vm: boots a VM (virtme-ng) to run the socketcan group in it")
    config.addinivalue_line("markers", "socketcan: needs vcan0 (run on the host when it has it, else in the VM "
                                       "that the vm test, tests/test_socketcan.py::test_socketcan_suite, boots)")


def pytest_collection_modifyitems(config, items):
    """Without vcan0 here, the socketcan group runs inside the VM (one boot for all of
    them, by test_socketcan_suite), so it is deselected from this session, not skipped."""
    from tests.socketcan_vm import INSIDE, host_has_vcan0

    if INSIDE or host_has_vcan0():
        return
    keep, moved = [], []
    for it in items:
        (moved if it.get_closest_marker("socketcan") else keep).append(it)
    if moved:
        config.hook.pytest_deselected(items=moved)
        items[:] = keep
