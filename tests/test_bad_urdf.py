"""Issue 14, malformed URDFs: each bad file below is made here from the shipped
``urdf/scout.urdf`` (an attribute removed, a value changed, a joint added) and must
give a ConfigError naming the file, the element and the reason, both from
``load_robot_description`` and end to end from ``harness run`` (exit 2, one stderr
line, no traceback, no results folder). The shipped file must load as before."""

from __future__ import annotations

import math
import shutil
import signal
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from harness import cli
from harness.config import ConfigError
from harness.scenario import load_scenario
from harness.urdf import load_robot_description

REPO = Path(__file__).resolve().parents[1]
SCOUT = REPO / "urdf" / "scout.urdf"
TIMEOUT_S = 20.0        # a loop in the joint tree once hung forever: fail instead


class _Hang(BaseException):
    """Raised by the alarm; a BaseException, so that no ``except Exception`` swallows it."""


def _within(fn, *args):
    """fn(*args), failing the test if it has not returned within TIMEOUT_S (on the main
    thread: harness.cli installs its SIGTERM handler, which only works there)."""
    def alarm(signum, frame):
        raise _Hang()

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, TIMEOUT_S)
    try:
        return fn(*args)
    except _Hang:
        pytest.fail(f"{fn.__name__} did not return within {TIMEOUT_S} s (a hang)")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# -- editing scout.urdf ------------------------------------------------------------------------

def _el(root, tag: str, name: str):
    found = [e for e in root.findall(tag) if e.get("name") == name]
    assert len(found) == 1, (tag, name)
    return found[0]


def _set(tag, name, path, attr, value):
    """Set (or with value None remove) ``attr`` of the element at ``path`` below <tag name>."""
    def edit(root):
        e = _el(root, tag, name)
        e = e.find(path) if path else e
        assert e is not None, (tag, name, path)
        if value is None:
            assert attr in e.attrib, (tag, name, path, attr)
            del e.attrib[attr]
        else:
            e.set(attr, value)
    return edit


def _remove(tag, name, path):
    """Remove the child ``path`` of <tag name>."""
    def edit(root):
        e = _el(root, tag, name)
        child = e.find(path)
        assert child is not None, (tag, name, path)
        e.remove(child)
    return edit


def _append(xml: str):
    def edit(root):
        root.append(ET.fromstring(xml))
    return edit


def _add_to(tag, name, xml):
    def edit(root):
        _el(root, tag, name).append(ET.fromstring(xml))
    return edit


def _rename_root(root):
    root.tag = "model"


def _joint(name, parent, child, origin='<origin xyz="0 0 0"/>'):
    return f'<joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>{origin}</joint>'


def _raw(fn):
    """An edit of the file's bytes rather than of its elements."""
    fn.raw = True
    return fn


@_raw
def _empty(data: bytes) -> bytes:
    return b""


@_raw
def _latin1(data: bytes) -> bytes:
    return data.replace(b"Super-Scout-like cart", "Super-Scout-like café cart".encode("latin-1"), 1)


@_raw
def _truncated(data: bytes) -> bytes:
    return data[: len(data) // 2]


# id: (edit, what the key names, what the reason says)
CASES = {
    "origin_xyz_words": (_set("joint", "pan_joint", "origin", "xyz", "a b c"),
                         "joint pan_joint <origin xyz>", "must be 3 finite numbers, got 'a b c'"),
    "origin_xyz_two_numbers": (_set("joint", "camera_joint", "origin", "xyz", "0.05 0.02"),
                               "joint camera_joint <origin xyz>", "must be 3 finite numbers, got '0.05 0.02'"),
    "origin_rpy_nan": (_set("joint", "camera_optical_joint", "origin", "rpy", "0 nan 0"),
                       "joint camera_optical_joint <origin rpy>", "must be 3 finite numbers"),
    "origin_xyz_inf": (_set("joint", "sonar_3_joint", "origin", "xyz", "inf 0 0.22"),
                       "joint sonar_3_joint <origin xyz>", "must be 3 finite numbers"),
    "collision_origin_overflow": (_set("link", "base_link", "collision[@name='body']/origin", "xyz", "0 0 1e999"),
                                  "link base_link <collision body> <origin xyz>", "must be 3 finite numbers"),
    "limit_without_velocity": (_set("joint", "pan_joint", "limit", "velocity", None),
                               "joint pan_joint <limit velocity>", "missing"),
    "limit_velocity_words": (_set("joint", "wheel_left_joint", "limit", "velocity", "fast"),
                             "joint wheel_left_joint <limit velocity>", "must be a finite number, got 'fast'"),
    "limit_velocity_negative": (_set("joint", "wheel_right_joint", "limit", "velocity", "-12"),
                                "joint wheel_right_joint <limit velocity>", "must be positive, got '-12'"),
    "limit_velocity_zero": (_set("joint", "pan_joint", "limit", "velocity", "0"),
                            "joint pan_joint <limit velocity>", "must be positive, got '0'"),
    "limit_without_effort": (_set("joint", "wheel_left_joint", "limit", "effort", None),
                             "joint wheel_left_joint <limit effort>", "missing"),
    "limit_missing": (_remove("joint", "pan_joint", "limit"), "joint pan_joint", "needs <limit"),
    "joint_without_child": (_remove("joint", "camera_joint", "child"), "joint camera_joint <child>", "missing"),
    "joint_without_parent": (_remove("joint", "sonar_5_joint", "parent"), "joint sonar_5_joint <parent>", "missing"),
    "child_names_no_link": (_set("joint", "camera_joint", "child", "link", "camera_lnk"),
                            "joint camera_joint <child link>", "names no link: 'camera_lnk'"),
    "parent_names_no_link": (_set("joint", "wheel_left_joint", "parent", "link", "base"),
                             "joint wheel_left_joint <parent link>", "names no link: 'base'"),
    "child_without_link_attribute": (_set("joint", "pan_joint", "child", "link", None),
                                     "joint pan_joint <child link>", "missing"),
    "joint_type_unknown": (_set("joint", "battery_joint", "", "type", "welded"),
                           "joint battery_joint type", "must be one of"),
    "axis_words": (_set("joint", "pan_joint", "axis", "xyz", "0 0 z"),
                   "joint pan_joint <axis xyz>", "must be 3 finite numbers, got '0 0 z'"),
    "axis_two_numbers": (_set("joint", "wheel_left_joint", "axis", "xyz", "0 1"),
                         "joint wheel_left_joint <axis xyz>", "must be 3 finite numbers, got '0 1'"),
    "axis_zero_length": (_set("joint", "wheel_right_joint", "axis", "xyz", "0 0 0"),
                         "joint wheel_right_joint <axis xyz>", "must have a non-zero length"),
    "cylinder_without_radius": (_set("link", "base_link", "collision[@name='body']/geometry/cylinder", "radius", None),
                                "link base_link <collision body> <cylinder radius>", "missing"),
    "cylinder_without_length": (_set("link", "base_link", "collision[@name='body']/geometry/cylinder", "length", None),
                                "link base_link <collision body> <cylinder length>", "missing"),
    "cylinder_negative_radius": (_set("link", "base_link", "collision[@name='body']/geometry/cylinder", "radius",
                                      "-0.2"),
                                 "link base_link <collision body> <cylinder radius>", "must be positive, got '-0.2'"),
    "cylinder_zero_length": (_set("link", "pan_link", "visual/geometry/cylinder", "length", "0"),
                             "link pan_link <visual #1> <cylinder length>", "must be positive, got '0'"),
    "sphere_radius_words": (_set("link", "wheel_left", "collision/geometry/sphere", "radius", "big"),
                            "link wheel_left <collision> <sphere radius>", "must be a finite number, got 'big'"),
    "box_two_sizes": (_set("link", "camera_link", "visual/geometry/box", "size", "0.03 0.08"),
                      "link camera_link <visual> <box size>", "must be 3 finite numbers, got '0.03 0.08'"),
    "geometry_empty": (_add_to("link", "battery", "<collision><geometry/></collision>"),
                       "link battery <collision> <geometry>", "must hold exactly one of"),
    "collision_mesh": (_add_to("link", "battery", '<collision><geometry><mesh filename="battery.stl"/></geometry>'
                                                  '</collision>'),
                       "link battery", "mesh is not supported"),
    "visual_mesh_missing_file": (_add_to("link", "battery", '<visual><geometry><mesh filename="battery.obj"/>'
                                                            '</geometry></visual>'),
                                 "link battery <visual> <mesh filename>", "file not found"),
    "visual_mesh_without_filename": (_add_to("link", "battery", "<visual><geometry><mesh/></geometry></visual>"),
                                     "link battery <visual> <mesh filename>", "missing"),
    "mass_words": (_set("link", "battery", "inertial/mass", "value", "heavy"),
                   "link battery <inertial> <mass value>", "must be a finite number, got 'heavy'"),
    "link_twice": (_append('<link name="battery"/>'), "link battery", "defined twice"),
    "joint_twice": (_append(_joint("battery_joint", "base_link", "camera_link")), "joint battery_joint",
                    "defined twice"),
    "link_without_name": (_append("<link/>"), "<link> #", "needs a name"),
    "link_with_two_parents": (_append(_joint("pan_loop_joint", "camera_link", "pan_link")),
                              "link pan_link", "has two parents, joints pan_joint and pan_loop_joint"),
    "loop_of_three_joints": (_set("joint", "pan_joint", "parent", "link", "camera_optical"),
                             "joints ", "form a loop"),
    "loop_through_base_link": (_append(_joint("back_joint", "sonar_0", "base_link")), "joints ", "form a loop"),
    "joint_own_parent": (_set("joint", "battery_joint", "parent", "link", "battery"),
                         "joints battery_joint", "form a loop (battery -> battery)"),
    "base_link_not_root": (lambda root: (_append('<link name="world"/>')(root),
                                         _append(_joint("world_joint", "world", "base_link"))(root)),
                           "link base_link", "must be the root of the tree, but it is the child of joint world_joint"),
    "link_not_connected": (_append('<link name="stray"/>'), "link stray", "is not connected to base_link"),
    "root_not_robot": (_rename_root, "root element", "must be <robot>, got <model>"),
    "empty_file": (_empty, "", "is empty"),
    "not_utf8": (_latin1, "", "is not UTF-8 text (byte 0xe9 on line 2)"),
    "not_xml": (_truncated, "", "not valid XML"),
}
LOOP_JOINTS = {"loop_of_three_joints": ("pan_joint", "camera_joint", "camera_optical_joint"),
               "loop_through_base_link": ("sonar_0_joint", "back_joint")}


def _bad_urdf(tmp_path: Path, case: str) -> Path:
    edit = CASES[case][0]
    data = SCOUT.read_bytes()
    if getattr(edit, "raw", False):
        data = edit(data)
    else:
        tree = ET.ElementTree(ET.fromstring(data))
        edit(tree.getroot())
        data = ET.tostring(tree.getroot(), encoding="utf-8", xml_declaration=True)
    out = tmp_path / "urdf" / f"{case}.urdf"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    return out


def _scenario(tmp_path: Path, urdf: Path) -> Path:
    """configs/scenarios/paper.yaml copied with the robot.yaml and controller.yaml it
    names (as ../robot.yaml, ../controller.yaml), that robot.yaml's urdf naming ``urdf``."""
    configs = tmp_path / "configs"
    (configs / "scenarios").mkdir(parents=True, exist_ok=True)
    scenario = configs / "scenarios" / "paper.yaml"
    shutil.copyfile(REPO / "configs" / "scenarios" / "paper.yaml", scenario)
    shutil.copyfile(REPO / "configs" / "controller.yaml", configs / "controller.yaml")
    robot = (REPO / "configs" / "robot.yaml").read_text()
    assert "urdf: ../urdf/scout.urdf\n" in robot
    rel = Path("..") / urdf.relative_to(tmp_path)         # resolved relative to robot.yaml
    (configs / "robot.yaml").write_text(robot.replace("urdf: ../urdf/scout.urdf\n", f"urdf: {rel.as_posix()}\n"))
    return scenario


def test_there_are_enough_distinct_bad_urdfs(tmp_path):
    contents = {_bad_urdf(tmp_path, case).read_bytes() for case in CASES}
    assert len(contents) == len(CASES) >= 15


@pytest.mark.parametrize("case", CASES)
def test_bad_urdf_names_file_element_and_reason(tmp_path, case):
    _, key, reason = CASES[case]
    bad = _bad_urdf(tmp_path, case)
    with pytest.raises(ConfigError) as e:
        _within(load_robot_description, bad)
    err = e.value
    assert err.path == str(bad.resolve())
    assert key in err.key and err.key.startswith(key), (err.key, key)
    assert reason in err.reason, err.reason
    assert str(err).startswith(f"{bad.resolve()}: ") and "\n" not in str(err)
    for joint in LOOP_JOINTS.get(case, ()):
        assert joint in err.key


@pytest.mark.parametrize("case", CASES)
def test_bad_urdf_end_to_end_is_one_line_and_exit_2(tmp_path, case, capsys):
    bad = _bad_urdf(tmp_path, case)
    scenario = _scenario(tmp_path, bad)
    out = tmp_path / "out"
    rc = _within(cli.main, ["run", str(scenario), "--driver", "kinematic", "--out", str(out), "--quiet",
                            "--no-plots", "--no-video"])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    assert lines[0].startswith("harness: error: ") and str(bad.resolve()) in lines[0], err
    assert CASES[case][2] in lines[0] and "Traceback" not in err
    assert not out.exists()


def test_the_scenario_layout_loads_with_a_good_copy(tmp_path):
    """The copies above fail because of the URDF alone: with an unchanged one they load."""
    good = tmp_path / "urdf" / "scout.urdf"
    good.parent.mkdir()
    shutil.copyfile(SCOUT, good)
    sc = load_scenario(_scenario(tmp_path, good))
    assert sc.robot.urdf == str(good.resolve()) and sc.robot.Dx == 0.1


def test_a_visual_mesh_whose_file_is_there_loads(tmp_path):
    """A mesh is fine where PyBullet can find it (beside the URDF, as referenced)."""
    path = tmp_path / "scout_mesh.urdf"
    root = ET.fromstring(SCOUT.read_bytes())
    _add_to("link", "battery", '<visual><geometry><mesh filename="meshes/board.obj" scale="1 1 1"/>'
                               '</geometry></visual>')(root)
    path.write_bytes(ET.tostring(root, encoding="utf-8", xml_declaration=True))
    (tmp_path / "meshes").mkdir()
    shutil.copyfile(REPO / "urdf" / "target_board.obj", tmp_path / "meshes" / "board.obj")
    assert load_robot_description(path).Dx == 0.1


def test_a_fixed_joint_may_have_a_zero_axis(tmp_path):
    """URDF exporters write <axis xyz="0 0 0"/> on fixed joints; the axis is unused there."""
    path = tmp_path / "scout_axis.urdf"
    root = ET.fromstring(SCOUT.read_bytes())
    _add_to("joint", "battery_joint", '<axis xyz="0 0 0"/>')(root)
    path.write_bytes(ET.tostring(root, encoding="utf-8", xml_declaration=True))
    assert load_robot_description(path).footprint == load_robot_description(SCOUT).footprint


# -- the shipped URDF loads as its numbers give it ----------------------------------------------

def test_shipped_urdf_loads_as_before():
    """The geometry the shipped URDF states, as the defensive parser reads it. Rotations
    to 1e-12: their last bits depend on how a matrix is computed, not on the file."""
    d = _within(load_robot_description, SCOUT)
    assert (d.Dx, d.a, d.b, d.camera_height, d.body_radius, d.wheel_radius, d.wheel_separation, d.base_height) == \
        (0.1, 0.05, 0.02, 0.6, 0.2, 0.08, 0.36, 0.08)
    assert d.footprint.reach == 0.26 and d.sonar_frames.shape[0] == 16
    assert (d.wheel_limits.effort, d.wheel_limits.velocity, d.pan_limits.effort, d.pan_limits.velocity) == \
        (20.0, 12.0, 5.0, 3.0)
    # camera_joint's xyz, camera_optical_joint's pitch of pi/2
    np.testing.assert_allclose(d.pan_to_camera, [[0.0, 0.0, 1.0, 0.05], [0.0, 1.0, 0.0, 0.02],
                                                 [-1.0, 0.0, 0.0, 0.18], [0.0, 0.0, 0.0, 1.0]], rtol=0, atol=1e-12)
    assert np.array_equal(d.base_to_pan, [[1.0, 0.0, 0.0, 0.1], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.34],
                                          [0.0, 0.0, 0.0, 1.0]])
    # the ring: sonar i faces i·22.5° from the base's x axis, on a 0.2 m circle 0.22 m up (the URDF
    # writes the origins to 6 decimals, hence the tolerance)
    for i, frame in enumerate(d.sonar_frames):
        a = i * math.pi / 8
        expect = [[math.cos(a), -math.sin(a), 0.0, 0.2 * math.cos(a)], [math.sin(a), math.cos(a), 0.0, 0.2 * math.sin(a)],
                  [0.0, 0.0, 1.0, 0.22], [0.0, 0.0, 0.0, 1.0]]
        np.testing.assert_allclose(frame, expect, rtol=0, atol=1e-6, err_msg=f"sonar {i}")
    # and each frame is its joint's numbers exactly (sonar_3_joint: xyz 0.076537 0.184776 0.22, yaw 1.178097245)
    c3, s3 = math.cos(1.178097245), math.sin(1.178097245)
    np.testing.assert_allclose(d.sonar_frames[3], [[c3, -s3, 0.0, 0.076537], [s3, c3, 0.0, 0.184776],
                                                   [0.0, 0.0, 1.0, 0.22], [0.0, 0.0, 0.0, 1.0]], rtol=0, atol=1e-12)
    # heights to 1e-9 (caster_rear's bottom, 0.08 - 0.047 - 0.03, is 0.0030000000000000027 in floats)
    parts = [(p.name, p.vertices, p.radius, round(p.z_min, 9), round(p.z_max, 9), p.sphere, p.on_pan)
             for p in d.footprint.parts]
    assert parts == [
        ("base_link/body", ((0.0, 0.0),), 0.2, 0.065, 0.415, False, False),
        ("base_link/caster_front", ((0.15, 0.0),), 0.03, 0.0, 0.06, True, False),
        ("base_link/caster_rear", ((-0.15, 0.0),), 0.03, 0.003, 0.063, True, False),
        ("wheel_left/collision", ((0.0, 0.18),), 0.08, 0.0, 0.16, True, False),
        ("wheel_right/collision", ((0.0, -0.18),), 0.08, 0.0, 0.16, True, False),
    ]
    assert d.footprint.pan_origin == (0.1, 0.0)
