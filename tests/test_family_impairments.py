"""Families that draw impairments: the layouts are those drawn without the block (a
stream of its own), every draw lies within its distribution and is reproducible, a
bad block names the file and the dotted key, ``extends:`` gives the extended
family's keys, and the robot_like families are their plain families plus one block."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest

from harness.campaign import draw_scenario, load_family, resolve_family
from harness.campaign.family import family_digest
from harness.campaign.impdraw import ImpairmentsDraw
from harness.config import ConfigError, from_dict, load_yaml, to_dict

REPO = Path(__file__).resolve().parents[1]
FAMILIES = REPO / "configs" / "campaigns"
SHIPPED = ("isolated", "clutter", "paper_like", "posts")

BLOCK = """impairments:
  timing: {dead_time_s: {uniform: [0.05, 0.15]}, sonar_age_s: {choice: [0.0, 0.15, 0.3]}}
  actuators:
    motor: {time_constant_s: {uniform: [0.01, 0.03]}}
    wheel_radius_error: [{uniform: [-0.005, 0.005]}, 0.002]
    encoder_counts: {uniform: [1000, 1003]}
  camera: {distortion: [{choice: [-0.1, -0.05]}, 0.0, 0.0, 0.0, 0.0]}
"""


def _family(tmp_path, text: str, name: str = "fam.yaml") -> Path:
    p = tmp_path / name
    p.write_text(f"extends: {FAMILIES / 'isolated.yaml'}\nname: t\n" + text)
    return p


def _layout(d, **same):
    """What a draw places: everything but the impairments and the name (and ``same``)."""
    if d.scenario is None:
        return d.rejected
    doc = to_dict(replace(d.scenario, impairments=None, name="", path="", **same))
    return json.dumps(doc, sort_keys=True)


@pytest.mark.parametrize("family", SHIPPED)
def test_robot_like_draws_its_plain_familys_layouts(family):
    plain, base = load_family(resolve_family(family))
    like, like_base = load_family(resolve_family(f"{family}_robot_like"))
    # the same base but for the controller's compensations (the family's control key)
    assert replace(like_base, control=base.control) == base
    assert like_base.control == replace(base.control, dead_time_s=0.09, motor_deadband=0.008, pan_backlash=0.0044,
                                        desired_features="taught")
    for i in range(40):
        a, b = draw_scenario(plain, base, 0, i), draw_scenario(like, like_base, 0, i)
        assert _layout(a) == _layout(b, control=base.control), i
        assert a.scenario is None or (a.scenario.impairments is None and b.scenario.impairments is not None)


def test_robot_like_families_are_their_plain_families_plus_one_block():
    shared = from_dict(ImpairmentsDraw, load_yaml(REPO / "configs" / "impairments" / "robot_like.yaml"))
    for family in SHIPPED:
        plain, _ = load_family(resolve_family(family))
        like, _ = load_family(resolve_family(f"{family}_robot_like"))
        same = {"name": f"{family}_robot_like", "description": like.description, "impairments": None,
                "control": {}, "path": ""}
        assert to_dict(replace(like, **same)) == to_dict(replace(plain, **same))
        assert like.impairments == shared and plain.impairments is None
        assert like.control == {"dead_time_s": 0.09, "motor_deadband": 0.008, "pan_backlash": 0.0044,
                                "desired_features": "taught"} and plain.control == {}


def test_an_included_block_names_its_file_in_errors(tmp_path):
    (tmp_path / "block.yaml").write_text("timing: {dead_tme_s: 0.1}\n")
    with pytest.raises(ConfigError) as exc:
        load_family(_family(tmp_path, "impairments: block.yaml\n"))
    assert exc.value.key == "impairments.timing.dead_tme_s" and "unknown key" in exc.value.reason
    (tmp_path / "list.yaml").write_text("[1, 2]\n")
    with pytest.raises(ConfigError, match="must be a mapping"):
        load_family(_family(tmp_path, "impairments: list.yaml\n"))
    with pytest.raises(ConfigError, match="file not found"):
        load_family(_family(tmp_path, "impairments: missing.yaml\n"))


def test_a_family_control_key_is_checked_as_controller_yaml_is(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_family(_family(tmp_path, "control: {dead_time_s: -1}\n"))
    assert exc.value.key == "control.dead_time_s" and exc.value.path == str(tmp_path / "fam.yaml")
    with pytest.raises(ConfigError) as exc:
        load_family(_family(tmp_path, "control: {lambda_vz: 1}\n"))
    assert exc.value.key == "control.lambda_vz" and "unknown key" in exc.value.reason


def test_draws_lie_within_their_distributions_and_are_reproducible(tmp_path):
    fam, base = load_family(_family(tmp_path, BLOCK))
    imps = [draw_scenario(fam, base, 3, i).scenario for i in range(300)]
    imps = [sc.impairments for sc in imps if sc is not None]
    assert len(imps) > 50
    dead = [m.timing.dead_time_s for m in imps]
    assert all(0.05 <= x <= 0.15 for x in dead) and max(dead) - min(dead) > 0.08
    assert {m.timing.sonar_age_s for m in imps} == {0.0, 0.15, 0.3}
    assert all(0.01 <= m.actuators.motor.time_constant_s <= 0.03 for m in imps)
    assert all(m.actuators.motor.wheel_accel_max == 25.0 for m in imps)       # left out: the model's default
    assert all(-0.005 <= m.actuators.wheel_radius_error[0] <= 0.005 and m.actuators.wheel_radius_error[1] == 0.002
               for m in imps)
    assert {m.actuators.encoder_counts for m in imps} == {1000, 1001, 1002, 1003}   # integers, both ends included
    assert {m.camera.distortion[0] for m in imps} == {-0.1, -0.05}
    assert all(m.timing.jitter_s == 0.0 and m.camera.read_noise_dn == 0.0 for m in imps)   # not given: ideal
    again = [draw_scenario(fam, base, 3, i).scenario for i in range(300)]
    assert [sc.impairments for sc in again if sc is not None] == imps
    other = [draw_scenario(fam, base, 4, i).scenario for i in range(20)]
    assert [sc.impairments.timing.dead_time_s for sc in other if sc is not None] != dead[:len(other)]


def test_a_key_left_out_is_the_base_scenarios(tmp_path):
    scen = load_yaml(REPO / "configs/scenarios/nominal.yaml")
    scen.update(robot=str(REPO / "configs/robot.yaml"), control=str(REPO / "configs/controller.yaml"),
                impairments={"timing": {"jitter_s": 0.004}, "camera": {"read_noise_dn": 1.5}})
    (tmp_path / "base.yaml").write_text(json.dumps(scen))
    fam_path = _family(tmp_path, "base: base.yaml\nimpairments: {timing: {dead_time_s: {uniform: [0.1, 0.2]}}}\n")
    fam, base = load_family(fam_path)
    sc = next(d.scenario for i in range(20) if (d := draw_scenario(fam, base, 0, i)).scenario is not None)
    assert sc.impairments.timing.jitter_s == 0.004 and sc.impairments.camera.read_noise_dn == 1.5
    assert 0.1 <= sc.impairments.timing.dead_time_s <= 0.2


@pytest.mark.parametrize("block, key, why", [
    ("timing: {dead_time_s: {uniform: [-0.1, 0.1]}}", "impairments.timing.dead_time_s", ">= 0"),
    ("timing: {frame_drop: {choice: [0.1, 1.5]}}", "impairments.timing.frame_drop", "[0, 1)"),
    ("timing: {sonar_age_s: {uniform: [0.0, 0.3]}}", "impairments.timing.sonar_age_s.uniform", "choice"),
    ("timing: {sonar_age_s: {choice: [0.0, 0.1]}}", "impairments.timing.sonar_age_s", "whole number of periods"),
    ("timing: {dead_time_s: {uniform: [0.2, 0.1]}}", "impairments.timing.dead_time_s.uniform", "lo <= hi"),
    ("timing: {deadtime: 0.1}", "impairments.timing.deadtime", "unknown key"),
    ("actuators: {encoder_counts: {uniform: [1000.5, 2000]}}", "impairments.actuators.encoder_counts", "integer"),
    ("actuators: {wheel_radius_error: [{uniform: [0.0, 0.7]}, 0.0]}", "impairments.actuators.wheel_radius_error",
     "(-0.5, 0.5)"),
    ("actuators: {wheel_radius_error: [0.1]}", "impairments.actuators.wheel_radius_error", "exactly 2"),
    ("actuators: {motor: {time_constant_s: {uniform: [0.0, 0.1]}}}", "impairments.actuators.motor.time_constant_s",
     "> 0"),
    ("actuators: {pan_end_stops: {choice: [1, 0]}}", "impairments.actuators.pan_end_stops", "true or false"),
    ("camera: {calibration_error: {fx: {uniform: [0.1, 0.6]}}}", "impairments.camera.calibration_error.fx",
     "(-0.5, 0.5)"),
])
def test_a_bad_block_names_the_file_and_the_dotted_key(tmp_path, block, key, why):
    path = _family(tmp_path, f"impairments: {{{block}}}\n")
    with pytest.raises(ConfigError) as exc:
        load_family(path)
    assert exc.value.path == str(path) and exc.value.key == key and why in exc.value.reason, str(exc.value)


def test_extends_takes_the_extended_keys_and_resolves_its_base_from_its_own_folder(tmp_path):
    path = _family(tmp_path / "", "description: moved\n")
    fam, base = load_family(path)
    iso, iso_base = load_family(FAMILIES / "isolated.yaml")
    assert (fam.name, fam.description) == ("t", "moved")
    assert to_dict(replace(fam, name="", description="", path="")) == \
        to_dict(replace(iso, base=fam.base, name="", description="", path=""))
    assert (tmp_path / fam.base).resolve() == (FAMILIES / iso.base).resolve() and base == iso_base


@pytest.mark.parametrize("text, why", [
    ("extends: nosuch.yaml\n", "no such family"),
    ("extends: 3\n", "family file or shipped name"),
    ("extends: me.yaml\n", "cannot extend itself"),
])
def test_a_bad_extends_names_the_file_and_the_key(tmp_path, text, why):
    path = tmp_path / "me.yaml"
    path.write_text("name: t\n" + text)
    with pytest.raises(ConfigError) as exc:
        load_family(path)
    assert exc.value.path == str(path) and exc.value.key == "extends" and why in exc.value.reason, str(exc.value)


def test_a_family_without_the_block_keeps_its_digest_and_one_with_it_differs(tmp_path):
    fam, base = load_family(FAMILIES / "isolated.yaml")
    with_block, _ = load_family(_family(tmp_path, BLOCK))
    assert family_digest(fam, base) != family_digest(replace(with_block, name=fam.name, base=fam.base), base)
    # the digest's formula before the block existed: the family's and the base's keys without it
    # (nor the family's control keys, nor controller.yaml's compensations, while they are empty and 0)
    doc = to_dict(replace(fam, path="", description=""))
    assert doc.pop("impairments") is None and doc.pop("control") == {}
    urdf = hashlib.sha256(Path(base.robot.urdf).read_bytes()).hexdigest()
    b = to_dict(replace(base, path="", driver="", sensors=replace(base.sensors, mode=None),
                        robot=replace(base.robot, urdf=urdf)))
    assert b.pop("impairments") is None
    assert b["control"].pop("dead_time_s") == 0.0 and b["control"].pop("motor_deadband") == 0.0
    assert b["control"].pop("pan_backlash") == 0.0 and b["control"].pop("desired_features") == "model"
    assert b["control"].pop("vs_damping") == 0.0
    assert family_digest(fam, base) == hashlib.sha256(json.dumps([doc, b], sort_keys=True).encode()).hexdigest()[:16]


def test_the_imperfect_ring_families_are_their_plain_families_plus_one_sonar_block():
    """clutter_sonar_imperfect and room_sonar_imperfect draw the ring the same way, and
    each is its plain family but for that block (so a comparison is the ring alone)."""
    blocks = []
    for family in ("clutter", "room"):
        plain, _ = load_family(resolve_family(family))
        imp, _ = load_family(resolve_family(f"{family}_sonar_imperfect"))
        same = {"name": family, "description": "", "sonar": None, "path": ""}
        assert to_dict(replace(imp, **same)) == to_dict(replace(plain, **same))
        assert imp.sonar is not None and imp.sonar != plain.sonar
        blocks.append(to_dict(imp.sonar))
    assert blocks[0] == blocks[1]
