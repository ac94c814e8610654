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
