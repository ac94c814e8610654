"""One footprint: the ground truth's clearance and collision come from the URDF's
collision geometry on every backend. The kinematic distance is checked against
hand-computed geometry and against PyBullet's own closest points and contacts on
poses grazing a cylinder."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import drivers
from harness import world
from harness.config import ConfigError
from harness.scenario import D_MINUS_MARGIN, SCENARIO_DIR, CylinderCfg, StartCfg, load_scenario
from harness.urdf import load_robot_description

REPO = SCENARIO_DIR.parent.parent
URDF = REPO / "urdf" / "scout.urdf"

# scout.urdf by hand: body cylinder r 0.2 from 0.065 to 0.415 m above the floor (centre
# 0.16 above M, M 0.08 up), wheel spheres r 0.08 at y = ±0.18, casters r 0.03 at x = ±0.15
BODY_R, BODY_BOTTOM, WHEEL_Y, WHEEL_R, CASTER_X, CASTER_R = 0.2, 0.065, 0.18, 0.08, 0.15, 0.03

# a collision element on the pan link: a 0.3 m bar pointing along the pan direction,
# from 0.0 to 0.3 m ahead of the pan axis (which is 0.1 m ahead of M)
PAN_BAR = ('<collision name="bar"><origin xyz="0.15 0 0.05"/><geometry><box size="0.3 0.04 0.04"/></geometry>'
           '</collision>')


@pytest.fixture(scope="module")
def fp():
    return load_robot_description(URDF).footprint


def _clear(fp, x, y, theta, phi, *cyl):
    return world.footprint_clearance(world.RobotState(x, y, theta, phi), [world.Cylinder(*c) for c in cyl], fp)



def test_the_clearance_among_many_cylinders_is_the_least_of_each_alone(fp, tmp_path):
    """footprint_clearance skips the cylinders that cannot be nearest (a bound from
    the footprint's reach): with several, it must equal, bit for bit, the least of the
    clearances computed for each cylinder alone, on random poses and layouts that
    hold near ties, overlaps and low cylinders (the pan bar's footprint too)."""
    bar = load_robot_description(_urdf_with(tmp_path, "pan_link", PAN_BAR)).footprint
    rng = np.random.default_rng(7)
    for f in (fp, bar):
        for _ in range(400):
            st = world.RobotState(*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-2, 2))
            n = int(rng.integers(2, 7))
            cyl = [world.Cylinder(*rng.uniform(-2.5, 2.5, 2), rng.uniform(0.05, 0.6), float(rng.choice([0.05, 0.3, 1.5])))
                   for _ in range(n)]
            if rng.random() < 0.3:      # a mirror pair: two cylinders at one distance
                c = cyl[0]
                cyl[1] = world.Cylinder(2 * st.x - c.x, 2 * st.y - c.y, c.radius, c.height)
            alone = min(world.footprint_clearance(st, [c], f) for c in cyl)
            assert world.footprint_clearance(st, cyl, f) == alone


def _urdf_with(tmp_path: Path, link: str, element: str, replaces: str = "") -> Path:
    """scout.urdf with ``element`` added to ``link`` (or put in place of ``replaces``)."""
    text = URDF.read_text()
    tag = f'<link name="{link}">'
    old, new = (replaces, element) if replaces else (tag, tag + element)
    assert old in text
    out = tmp_path / "scout_variant.urdf"
    out.write_text(text.replace(old, new, 1))
    return out


# -- exact geometry, by hand -------------------------------------------------------------------

def test_reach_is_the_wheels_outer_side(fp):
    assert load_robot_description(URDF).footprint.reach == pytest.approx(WHEEL_Y + WHEEL_R)
    assert world.Footprint.disc(0.2).reach == 0.2


def test_tall_cylinder_by_the_wheel_and_ahead(fp):
    R = 0.3
    # beside the left wheel, 0.1 m beyond its outer side; the body is 0.16 m away
    assert _clear(fp, 0, 0, 0, 0, (0, WHEEL_Y + WHEEL_R + 0.1 + R, R, 1.0)) == pytest.approx(0.1, abs=1e-12)
    # straight ahead: the body's front (0.3 m) is nearer than the caster (0.32 m)
    assert _clear(fp, 0, 0, 0, 0, (0.5 + R, 0, R, 1.0)) == pytest.approx(0.3, abs=1e-12)
    # the same, turned and moved: robot at (1, 2) heading +y, obstacle on its right (+x)
    assert _clear(fp, 1, 2, math.pi / 2, 0.7, (1 + WHEEL_Y + WHEEL_R + 0.05 + R, 2, R, 1.0)) == \
        pytest.approx(0.05, abs=1e-12)
    # penetration: the wheel 3 mm into the cylinder
    assert _clear(fp, 0, 0, 0, 0, (0, -(WHEEL_Y + WHEEL_R - 0.003 + R), R, 1.0)) == pytest.approx(-0.003, abs=1e-12)
    # the nearest of several
    assert _clear(fp, 0, 0, 0, 0, (0.5 + R, 0, R, 1.0), (-0.4 - R, 0, R, 1.0)) == pytest.approx(0.2, abs=1e-12)
    assert _clear(fp, 0, 0, 0, 0) == math.inf


def test_low_cylinder_under_the_body_front(fp):
    """A 5 cm cylinder reaching 1 cm under the body's front (40° to the left), where
    the casters and wheels are far: the gap is the body's bottom above its top."""
    R, h, a = 0.1, 0.05, math.radians(40)
    d = BODY_R - 0.01 + R
    assert _clear(fp, 0, 0, 0, 0, (d * math.cos(a), d * math.sin(a), R, h)) == pytest.approx(BODY_BOTTOM - h, abs=1e-12)


def test_low_cylinder_beside_the_wheel_meets_the_sphere_below_its_centre(fp):
    """Beside the wheel, 9 cm from its centre horizontally, a 5 cm cylinder's top rim is
    3 cm below the wheel's centre: the distance is that of the rim to the sphere."""
    R, h = 0.1, 0.05
    got = _clear(fp, 0, 0, 0, 0, (0, WHEEL_Y + 0.09 + R, R, h))
    assert got == pytest.approx(math.hypot(0.09, WHEEL_R - h) - WHEEL_R, abs=1e-12)
    # a 2 cm cylinder 5 cm from the wheel's centre horizontally cuts the sphere's lower part
    assert _clear(fp, 0, 0, 0, 0, (0, WHEEL_Y + 0.05 + R, R, 0.02)) == pytest.approx(
        math.hypot(0.05, WHEEL_R - 0.02) - WHEEL_R, abs=1e-12)


def test_disc_footprint_is_the_round_body():
    fp = world.Footprint.disc(0.2)
    assert _clear(fp, 0, 0, 1.0, 0, (1.0, 0, 0.3, 0.01)) == pytest.approx(0.5)


def test_pan_link_collision_turns_with_the_pan(tmp_path):
    fp = load_robot_description(_urdf_with(tmp_path, "pan_link", PAN_BAR)).footprint
    bar = [p for p in fp.parts if p.on_pan]
    assert len(bar) == 1 and bar[0].z_min == pytest.approx(0.08 + 0.34 + 0.03)
    assert fp.reach == pytest.approx(0.1 + math.hypot(0.3, 0.02))     # pan axis 0.1 ahead of M, bar's far corners
    R, cyl = 0.2, (0.0, 0.6 + 0.2, 0.2, 1.0)                  # 0.6 m to the left of M
    # pan straight ahead: the bar is out of the way, the left wheel is 0.34 m from it
    assert _clear(fp, 0, 0, 0, 0, cyl) == pytest.approx(0.6 - WHEEL_Y - WHEEL_R)
    # pan at +90°: the bar covers x in [0.08, 0.12], y in [0, 0.3]; its corner (0.08, 0.3)
    # is the nearest point to the cylinder's axis
    assert _clear(fp, 0, 0, 0, math.pi / 2, cyl) == pytest.approx(math.hypot(0.08, 0.8 - 0.3) - R)
    # a thin cylinder 3 cm under the bar's end: the bar cuts it when it is tall; 40 cm
    # high, it passes 5 cm under the bar (z 0.45 m) and the left wheel is the nearest
    thin = (0.1, 0.32, 0.05)
    assert _clear(fp, 0, 0, 0, math.pi / 2, (*thin, 1.0)) == pytest.approx(0.02 - 0.05)
    assert _clear(fp, 0, 0, 0, math.pi / 2, (*thin, 0.4)) == \
        pytest.approx(math.hypot(0.1, 0.32 - WHEEL_Y) - 0.05 - WHEEL_R)


@pytest.mark.parametrize("link, element, words", [
    ("base_link", '<collision><geometry><mesh filename="x.stl"/></geometry></collision>', "mesh is not supported"),
    ("base_link", '<collision><origin rpy="1.5707963 0 0"/><geometry><cylinder radius="0.1" length="0.1"/></geometry>'
                  '</collision>', "axis is not vertical"),
    ("base_link", '<collision><origin rpy="0.3 0.2 0"/><geometry><box size="0.1 0.1 0.1"/></geometry></collision>',
     "no vertical edge"),
    ("wheel_left", '<collision><origin xyz="0.01 0 0"/><geometry><sphere radius="0.08"/></geometry></collision>',
     "moves with joint wheel_left_joint"),
])
def test_unsupported_collision_geometry_names_file_and_link(tmp_path, link, element, words):
    wheel = '<collision><geometry><sphere radius="0.08"/></geometry></collision>'      # the left wheel's, first
    path = _urdf_with(tmp_path, link, element, wheel if link == "wheel_left" else "")
    with pytest.raises(ConfigError) as e:
        load_robot_description(path)
    assert e.value.path == str(path.resolve()) and e.value.key == f"link {link}" and words in e.value.reason


# -- agreement with PyBullet --------------------------------------------------------------------

# tall, cutting the wheels and the body's bottom, and lower than the body (5 cm)
CYLINDERS = [CylinderCfg(0.0, 0.0, 0.3, 1.2), CylinderCfg(4.0, 0.0, 0.45, 0.12), CylinderCfg(0.0, 4.0, 0.2, 0.05)]


def _grazing_poses(rng, n):
    """Robot poses that put one part (the body, a wheel or the front caster) at a
    clearance drawn in [−5, 20] mm from one cylinder's side, as a tall cylinder would
    see it, approached from that part's outer side (so the rest of the robot stays
    out); another part may be nearer. By hand from scout.urdf (each part's centre in
    the base frame, its radius, the spread of directions in which it is the robot's
    outermost point), so that the poses owe nothing to the footprint under test."""
    # (centre, radius, direction of its outer side in the base frame, spread about it)
    parts = [((0.0, 0.0), BODY_R, 0.0, 0.6), ((0.0, 0.0), BODY_R, math.pi, 0.6),      # front and back
             ((0.0, WHEEL_Y), WHEEL_R, math.pi / 2, 0.7), ((0.0, -WHEEL_Y), WHEEL_R, -math.pi / 2, 0.7),
             ((CASTER_X, 0.0), CASTER_R, 0.0, 0.5)]
    out = []
    while len(out) < n:
        c = CYLINDERS[rng.integers(len(CYLINDERS))]
        (px, py), r, side, spread = parts[rng.integers(len(parts))]
        gap = rng.uniform(-0.005, 0.02)
        if abs(gap) < 5e-4:           # a sign both can hold within rounding: not a test of anything
            continue
        theta, phi = rng.uniform(-math.pi, math.pi, 2)
        a = theta + side + rng.uniform(-spread, spread)      # from the part to the cylinder's axis
        cx, cy = c.x - (c.radius + r + gap) * math.cos(a), c.y - (c.radius + r + gap) * math.sin(a)
        x = cx - (px * math.cos(theta) - py * math.sin(theta))
        y = cy - (px * math.sin(theta) + py * math.cos(theta))
        out.append(world.RobotState(x, y, theta, phi))
    return out


def _agreement(sc, fp, poses):
    """(kinematic, PyBullet clearance, PyBullet collision) per pose, the PyBullet robot
    put there by the driver's own placement and its contacts computed afresh."""
    rows = []
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        for st in poses:
            d._place(st)
            d.p.performCollisionDetection(physicsClientId=d.cid)
            gt = d.ground_truth()
            assert (gt.x, gt.y) == pytest.approx((st.x, st.y), abs=1e-6)
            rows.append((world.footprint_clearance(st, sc.cylinders, fp), gt.clearance_m, gt.collision))
    return np.array(rows, dtype=float)


@pytest.mark.pybullet
def test_kinematic_and_pybullet_agree_on_grazing_poses(paper, fp):
    sc = replace(paper, start=StartCfg(8.0, 8.0, 0.0, 0.0), obstacles=CYLINDERS)
    poses = _grazing_poses(np.random.default_rng(12), 300)
    kin, pb, hit = _agreement(sc, fp, poses).T
    # the poses do graze (a caster lies within the body's outline, so the body cuts a tall
    # cylinder the caster grazes)
    assert np.all((kin > -0.035) & (kin < 0.025)) and 40 < np.count_nonzero(kin < 0) < 150
    np.testing.assert_allclose(kin, pb, atol=1e-3)
    np.testing.assert_array_equal(kin < 0, hit.astype(bool))
    # by the tall cylinder every contact is on its side: exact on both sides. Bullet
    # rounds a cylinder's rim, so where a wheel meets a low one's top edge they differ
    # by up to 0.8 mm
    tall = np.array([math.hypot(st.x - CYLINDERS[0].x, st.y - CYLINDERS[0].y) < 1.0 for st in poses])
    assert 50 < np.count_nonzero(tall) and np.max(np.abs(kin - pb)[tall]) < 1e-5
    print(f"\ngrazing poses: {len(kin)} ({np.count_nonzero(kin < 0)} in collision), max |kinematic - pybullet| = "
          f"{np.max(np.abs(kin - pb)) * 1e3:.3f} mm, {np.max(np.abs(kin - pb)[tall]) * 1e3:.4f} mm by the tall one")


@pytest.mark.pybullet
def test_pan_link_geometry_agrees_with_pybullet(paper, tmp_path):
    path = _urdf_with(tmp_path, "pan_link", PAN_BAR)
    fp = load_robot_description(path).footprint
    sc = replace(paper, robot=replace(paper.robot, urdf=str(path)), start=StartCfg(8.0, 8.0, 0.0, 0.0),
                 obstacles=CYLINDERS[:1])
    # the cylinder straight beyond the bar's end (the middle of its end face is then the
    # nearest point), at a gap of 1 to 10 mm either way
    rng, c = np.random.default_rng(3), CYLINDERS[0]
    poses = []
    for _ in range(60):
        theta, phi = rng.uniform(-math.pi, math.pi, 2)
        gap = rng.choice([-1, 1]) * rng.uniform(0.001, 0.01)
        u = np.array([math.cos(theta + phi), math.sin(theta + phi)])
        end = np.array([c.x, c.y]) - (c.radius + gap) * u                           # world
        M = end - 0.1 * np.array([math.cos(theta), math.sin(theta)]) - 0.3 * u        # pan axis 0.1 ahead of M
        poses.append(world.RobotState(M[0], M[1], theta, phi))
    kin, pb, hit = _agreement(sc, fp, poses).T
    np.testing.assert_allclose(kin, pb, atol=1e-3)
    np.testing.assert_array_equal(kin < 0, hit.astype(bool))


def test_kinematic_ground_truth_uses_the_footprint(paper):
    """The wheel 5 mm into a cylinder whose distance to the round body is +5.5 cm."""
    c = CylinderCfg(0.0, 0.0, 0.3, 1.2)
    sc = replace(paper, start=StartCfg(0.0, -(0.3 + WHEEL_Y + WHEEL_R - 0.005), 0.0, 0.0), obstacles=[c])
    with drivers.create("kinematic", sc) as d:
        gt = d.ground_truth()
    assert gt.collision and gt.clearance_m == pytest.approx(-0.005, abs=1e-12)


# -- configuration -----------------------------------------------------------------------------

def test_start_overlap_counts_the_wheels(write_yaml):
    text = (SCENARIO_DIR / "paper.yaml").read_text()
    # the start is (0, 1): a cylinder 5.5 cm beyond the body's side, 0.5 cm into the wheel's
    text = text.replace("  - {x: 1.0, y: 1.5, radius: 0.25, height: 1.5}",
                        f"  - {{x: 0.0, y: {1.0 + 0.2 + 0.055 + 0.25}, radius: 0.25, height: 1.5}}")
    with pytest.raises(ConfigError) as e:
        load_scenario(write_yaml(text))
    assert e.value.key == "obstacles[0]" and "overlaps the robot" in e.value.reason


def test_d_minus_below_the_reach_is_a_config_error(write_yaml, tmp_path):
    """A bumper 0.45 m ahead of M: the shipped d− = 0.45 m is then inside the robot."""
    urdf = tmp_path / "urdf" / "scout.urdf"
    bumper = ('<collision name="bumper"><origin xyz="0.4 0 0.1"/><geometry><sphere radius="0.05"/></geometry>'
              '</collision>')
    urdf.write_text(urdf.read_text().replace('<link name="base_link">', '<link name="base_link">' + bumper, 1))
    reach = 0.45
    text = (SCENARIO_DIR / "paper.yaml").read_text()
    ctrl = tmp_path / "configs" / "controller.yaml"
    # in the included controller.yaml
    with pytest.raises(ConfigError) as e:
        load_scenario(write_yaml(text))
    assert (e.value.path, e.value.key) == (str(ctrl.resolve()), "d_minus")
    assert "0.45 m" in e.value.reason and f"{reach:.3f} m" in e.value.reason and \
        f"{reach + D_MINUS_MARGIN:.3f} m" in e.value.reason
    # inline in the scenario
    import yaml
    inline = yaml.safe_load(ctrl.read_text())
    doc = text.replace("control: ../controller.yaml",
                       "control: " + yaml.safe_dump(inline, default_flow_style=True).strip())
    path = write_yaml(doc, "inline.yaml")
    with pytest.raises(ConfigError) as e:
        load_scenario(path)
    assert (e.value.path, e.value.key) == (str(path), "control.d_minus")
    # at the reach plus the margin it is accepted (d0 = 0.55 m stays above it), with the
    # paper's law alone: the clutter barrier's d_safe (inside ξ−) would need the margin too
    ctrl.write_text(ctrl.read_text().replace("d_minus: 0.45", f"d_minus: {reach + D_MINUS_MARGIN + 1e-9}")
                    .replace("clutter: barrier", "clutter: paper"))
    load_scenario(write_yaml(text), check=False)
