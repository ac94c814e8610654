from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from harness.scenario import SCENARIO_DIR, SensorsCfg, load_scenario


@pytest.fixture(scope="session")
def nominal():
    return load_scenario(SCENARIO_DIR / "nominal.yaml")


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
    config.addinivalue_line("markers", "slow: takes more than a few seconds (the fast tier: -m 'not slow')")
    config.addinivalue_line("markers", "pybullet: runs the PyBullet backend")
    config.addinivalue_line("markers", "socketcan: needs vcan0 (run on the host when it has it, else in the VM "
                                       "that tests/test_socketcan.py::test_socketcan_suite boots)")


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
