"""Scenario loading: the shipped files, the geometry from the URDF, and the checks
of what a scenario means (intrinsics, thresholds, the start within scope), each
error naming the file and the key. The file's form (unknown and missing keys, types,
YAML, included files, the URDF path) is checked through the CLI in test_bad_input.py."""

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


def test_zero_Dx_names_the_key(write_yaml, tmp_path):
    robot = tmp_path / "configs" / "robot.yaml"
    geometry = ("Dx: 0.0\na: 0.05\nb: 0.02\ncamera_height: 0.6\nbody_radius: 0.2\n"
                "wheel_radius: 0.08\nwheel_separation: 0.36\n")
    robot.write_text(robot.read_text().replace("urdf: ../urdf/scout.urdf\n", geometry))
    with pytest.raises(ConfigError) as ei:
        load_scenario(write_yaml(NOMINAL))
    assert ei.value.key == "Dx"


def test_geometry_comes_from_the_urdf():
    sc = load_scenario(SCENARIO_DIR / "nominal.yaml")
    r = sc.robot
    assert (r.Dx, r.a, r.b, r.wheel_radius, r.wheel_separation, r.body_radius) == (0.1, 0.05, 0.02, 0.08, 0.36, 0.2)
    assert abs(r.camera_height - 0.6) < 1e-12


def test_geometry_stated_against_the_urdf_is_an_error(write_yaml, tmp_path):
    robot = tmp_path / "configs" / "robot.yaml"
    robot.write_text(robot.read_text() + "Dx: 0.12\n")
    with pytest.raises(ConfigError) as ei:
        load_scenario(write_yaml(NOMINAL))
    assert ei.value.key == "Dx" and ei.value.path == str(robot.resolve())
    assert "0.12" in ei.value.reason and "scout.urdf gives 0.1" in ei.value.reason
    robot.write_text(robot.read_text().replace("Dx: 0.12", "Dx: 0.10"))   # agreeing is fine
    assert load_scenario(write_yaml(NOMINAL)).robot.Dx == 0.1


def test_urdf_without_a_pan_joint(write_yaml, tmp_path):
    u = tmp_path / "urdf" / "scout.urdf"
    u.write_text(u.read_text().replace('name="pan_joint"', 'name="tilt_joint"'))
    with pytest.raises(ConfigError) as ei:
        load_scenario(write_yaml(NOMINAL))
    assert ei.value.path == str(u.resolve()) and ei.value.key == "joint pan_joint"


@pytest.mark.parametrize("obstacle,key,reason", [
    ("{x: 0.1, y: 1.0, radius: 0.2, height: 1.5}", "obstacles[0]", "overlaps the robot"),
    ("{x: 3.0, y: 0.5, radius: 0.25, height: 1.5}", "start", "occluded at the start"),
    # beside the sight lines, 27 px from the target: nearer (y 0.85) it cuts two markers and counts as occluding
    ("{x: 3.0, y: 1.0, radius: 0.25, height: 1.5}", "obstacles[0]", "within D-"),
    ("{x: 3.0, y: 0.85, radius: 0.25, height: 1.5}", "start", "markers of points 0, 3 partly hidden"),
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


def test_a_shipped_name_is_not_shadowed_by_a_folder_of_that_name(tmp_path, monkeypatch):
    """`harness run posts --out posts`, then `harness run posts` from the same folder: the
    name is still the shipped scenario, not the results folder; a file of that name wins."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "posts").mkdir()
    assert resolve_scenario("posts") == SCENARIO_DIR / "posts.yaml"
    (tmp_path / "mine").mkdir()
    assert resolve_scenario("mine") == tmp_path.joinpath("mine").relative_to(tmp_path)    # its loader says "folder"
    (tmp_path / "nominal").write_text("name: x\n")
    assert resolve_scenario("nominal") == tmp_path.joinpath("nominal").relative_to(tmp_path)
