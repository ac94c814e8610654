"""Strict scenario loading: every error names the file and the key."""

from __future__ import annotations

import pytest

from harness.config import ConfigError
from harness.scenario import SCENARIO_DIR, load_scenario, resolve_scenario

NOMINAL = (SCENARIO_DIR / "nominal.yaml").read_text()


def _expect(write_yaml, text, key, reason):
    p = write_yaml(text)
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    err = ei.value
    assert err.path == str(p)
    assert err.key == key
    assert reason in err.reason
    assert str(p) in str(err) and key in str(err)


def test_shipped_scenarios_load_and_share_one_set_of_gains():
    files = sorted(SCENARIO_DIR.glob("*.yaml"))
    assert {f.stem for f in files} >= {"paper", "nominal", "obstacle_only", "occlusion_only"}
    loaded = [load_scenario(f) for f in files]
    assert len({s.control for s in loaded}) == 1
    assert len({s.robot for s in loaded}) == 1
    c = loaded[0].control
    assert (c.D_minus, c.D_0, c.D_plus) == (40.0, 60.0, 75.0)
    assert (c.d_minus, c.d_0, c.d_plus) == (0.45, 0.55, 0.70)
    assert all(s.Ts == 0.15 for s in loaded)


def test_unknown_key(write_yaml):
    _expect(write_yaml, NOMINAL + "colour: blue\n", "colour", "unknown key")


def test_unknown_nested_key(write_yaml):
    _expect(write_yaml, NOMINAL.replace("size: 0.30}", "size: 0.30, shape: round}"), "target.shape", "unknown key")


def test_missing_key(write_yaml):
    text = "\n".join(l for l in NOMINAL.splitlines() if not l.startswith("seed:"))
    _expect(write_yaml, text, "seed", "missing required key")


def test_wrong_type(write_yaml):
    _expect(write_yaml, NOMINAL.replace("Ts: 0.15", "Ts: fast"), "Ts", "must be a number")
    _expect(write_yaml, NOMINAL.replace("width: 640", "width: 640.5"), "camera.width", "integer")
    _expect(write_yaml, NOMINAL.replace("position: [6.0, 0.0, 0.70]", "position: [6.0, 0.0]"),
            "target.position", "exactly 3 items")


def test_inconsistent_intrinsics(write_yaml):
    _expect(write_yaml, NOMINAL.replace("cx: 320.0", "cx: 700.0"), "camera.cx", "inside the image")


def test_inconsistent_thresholds_in_included_controller_file(write_yaml, tmp_path):
    ctrl = tmp_path / "configs" / "controller.yaml"
    ctrl.write_text(ctrl.read_text().replace("D_0: 60.0", "D_0: 90.0"))
    p = write_yaml(NOMINAL)
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    assert ei.value.path == str(ctrl.resolve())
    assert ei.value.key == "D_minus/D_0/D_plus"


def test_included_file_missing(write_yaml):
    p = write_yaml(NOMINAL.replace("robot: ../robot.yaml", "robot: ../nope.yaml"))
    with pytest.raises(ConfigError, match="nope.yaml.*file not found"):
        load_scenario(p)


def test_invalid_yaml(write_yaml):
    _expect(write_yaml, "name: [unclosed\n", "", "invalid YAML")


def test_zero_Dx_names_the_key(write_yaml, tmp_path):
    robot = tmp_path / "configs" / "robot.yaml"
    robot.write_text(robot.read_text().replace("Dx: 0.10", "Dx: 0.0"))
    with pytest.raises(ConfigError) as ei:
        load_scenario(write_yaml(NOMINAL))
    assert ei.value.key == "Dx"


@pytest.mark.parametrize("obstacle,key,reason", [
    ("{x: 0.1, y: 1.0, radius: 0.2, height: 1.5}", "obstacles[0]", "overlaps the robot"),
    ("{x: 3.0, y: 0.5, radius: 0.25, height: 1.5}", "start", "occluded at the start"),
    ("{x: 3.0, y: 0.85, radius: 0.25, height: 1.5}", "obstacles[0]", "within D-"),
])
def test_out_of_scope_starts_are_rejected(write_yaml, obstacle, key, reason):
    _expect(write_yaml, NOMINAL.replace("obstacles: []", f"obstacles:\n  - {obstacle}"), key, reason)


def test_target_out_of_image_or_behind_at_start(write_yaml):
    _expect(write_yaml, NOMINAL.replace("pan: -0.16", "pan: 1.2"), "start", "not entirely in the image")
    _expect(write_yaml, NOMINAL.replace("theta: 0.0", "theta: 3.14"), "start", "behind the camera")


def test_resolve_shipped_names():
    assert resolve_scenario(None).name == "paper.yaml"
    assert resolve_scenario("nominal") == SCENARIO_DIR / "nominal.yaml"
    with pytest.raises(ConfigError, match="shipped: .*nominal"):
        resolve_scenario("no_such_scenario")
