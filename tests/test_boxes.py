"""Boxes and walls in the world (``boxes:`` in a scenario): the exact geometry of
``harness.world`` against hand-computed cases and against PyBullet's own evidence
(closest points and contacts over the URDF's links, ray casts, the rendered depth
image's occluder), the scenario checks that name ``boxes[i]``, and missions with a
box in the way."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from harness import world
from harness.config import ConfigError
from harness.scenario import SCENARIO_DIR, BoxCfg, StartCfg, check_scope, load_scenario, spacing_warnings
from harness.sonar_ring import box_faces
from harness.urdf import load_robot_description
from tests.test_footprint import PAN_BAR, _urdf_with

URDF = SCENARIO_DIR.parent.parent / "urdf" / "scout.urdf"


@pytest.fixture(scope="module")
def fp():
    return load_robot_description(URDF).footprint


def _plate(vertices, z_min=0.0, z_max=0.1, radius=0.0):
    """A footprint of one prism part on base_link."""
    return world.Footprint((world.FootprintPart("plate", tuple(vertices), radius, z_min, z_max),))


# -- exact geometry, by hand ----------------------------------------------------------------------

def test_corners_are_counter_clockwise_and_the_sonar_rings(fp):
    b = world.Box(1.0, 2.0, 0.3, 0.8, 0.2, 1.0)
    c = np.array(b.corners)
    area = 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(c, np.roll(c, -1, axis=0)))
    assert area == pytest.approx(0.8 * 0.2, abs=1e-12)             # positive: counter-clockwise
    np.testing.assert_allclose(c, [(f.x0, f.y0) for f in box_faces(1.0, 2.0, 0.8, 0.2, 0.3)], atol=1e-15)
    # size_x lies along the box's own x axis, at yaw
    assert math.dist(c[0], c[1]) == pytest.approx(0.2) and math.dist(c[1], c[2]) == pytest.approx(0.8)
    assert math.atan2(c[0][1] - c[3][1], c[0][0] - c[3][0]) == pytest.approx(0.3)


def test_nearest_point_and_outline_distance():
    b = world.Box(0.0, 0.0, math.pi / 2, 2.0, 1.0, 1.0)        # turned: 1 m along x, 2 m along y
    assert b.nearest_point(1.5, 0.2) == pytest.approx((0.5, 0.2, 1.0))
    assert b.nearest_point(1.5, 2.0)[2] == pytest.approx(math.hypot(1.0, 1.0))    # the corner (0.5, 1)
    assert b.nearest_point(0.3, 0.1) == pytest.approx((0.5, 0.1, -0.2))          # inside: the nearer face
    assert world.outline_distance(b, 0.0, -1.25) == pytest.approx(0.25)


def test_footprint_against_a_box_by_hand(fp):
    """A square plate (prism) and the round body against boxes: face, corner,
    penetration, a plate above a low box's top."""
    sq = _plate([(0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1)])
    st = world.RobotState(0.0, 0.0, 0.0, 0.0)
    box = world.Box(1.0, 0.0, 0.0, 1.0, 1.0, 1.0)               # its face at x = 0.5
    assert world.footprint_clearance(st, [], sq, [box]) == pytest.approx(0.4, abs=1e-12)
    # the plate turned 45°: its corner at 0.1·√2 meets the face
    assert world.footprint_clearance(world.RobotState(0, 0, math.pi / 4, 0), [], sq, [box]) == \
        pytest.approx(0.5 - 0.1 * math.sqrt(2), abs=1e-12)
    # corner to corner: the box at 45° off, its nearest corner (0.3, 0.3) from the plate's (0.1, 0.1)
    assert world.footprint_clearance(st, [], sq, [world.Box(0.8, 0.8, 0.0, 1.0, 1.0, 1.0)]) == \
        pytest.approx(math.hypot(0.2, 0.2), abs=1e-12)
    # penetration: 3 cm into the face, the least overlap (not the 17 cm across)
    assert world.footprint_clearance(st, [], sq, [world.Box(0.57, 0.0, 0.0, 1.0, 1.0, 1.0)]) == \
        pytest.approx(-0.03, abs=1e-12)
    # a plate from 0.3 m up over a box 0.2 m high: the gap is vertical; beside it, diagonal
    high = _plate(sq.parts[0].vertices, 0.3, 0.5)
    assert world.footprint_clearance(st, [], high, [world.Box(0.05, 0.0, 0.7, 1.0, 1.0, 0.2)]) == \
        pytest.approx(0.1, abs=1e-12)
    assert world.footprint_clearance(st, [], high, [world.Box(0.7, 0.0, 0.0, 1.0, 1.0, 0.2)]) == \
        pytest.approx(math.hypot(0.1, 0.1), abs=1e-12)
    # scout's body (r 0.2) facing a wall 0.25 m ahead of M (the front caster reaches 0.18 m)
    wall = world.Box(0.3, 0.0, 0.0, 0.1, 4.0, 2.0)
    assert world.footprint_clearance(st, [], fp, [wall]) == pytest.approx(0.25 - 0.2, abs=1e-12)
    # beside it, the left wheel (outer side at 0.26 m) is the nearest
    side = world.Box(0.0, 0.3, 0.0, 4.0, 0.1, 2.0)
    assert world.footprint_clearance(st, [], fp, [side]) == pytest.approx(0.25 - 0.26, abs=1e-12)
    # the nearest of a cylinder and a box
    assert world.footprint_clearance(st, [world.Cylinder(-0.6, 0.0, 0.2, 1.0)], fp, [wall]) == \
        pytest.approx(0.05, abs=1e-12)
    assert world.footprint_clearance(st, [world.Cylinder(-0.42, 0.0, 0.2, 1.0)], fp, [wall]) == \
        pytest.approx(0.02, abs=1e-12)


def test_a_box_model_is_flat_with_q_to_m_normal():
    from drivers.geometric import exact_obstacles
    st = world.RobotState(0.0, 0.0, 0.5, 0.0)
    wall = world.Box(0.0, 1.0, 0.0, 4.0, 0.2, 1.0)              # its face at y = 0.9
    corner = world.Box(1.5, -1.5, 0.0, 1.0, 1.0, 1.0)            # its corner (1, −1)
    obs = exact_obstacles(st, [], 2.0, [wall, corner])
    assert [o.radius for o in obs] == [math.inf, math.inf]
    assert (obs[0].d_av, obs[0].normal_angle) == pytest.approx((0.9, -math.pi / 2 - 0.5))
    assert (obs[1].d_av, obs[1].normal_angle) == pytest.approx((math.sqrt(2), 3 * math.pi / 4 - 0.5))
    assert world.nearest_obstacle(st, [world.Cylinder(0.0, -3.0, 0.5, 1.0)], [wall, corner])[::3] == \
        pytest.approx((0.9, 1))      # the index counts the cylinders first


def test_segments_through_a_box_by_hand():
    C = np.array([0.0, 0.0, 1.0])
    box = world.box_table([world.Box(2.0, 0.0, 0.3, 0.5, 1.0, 0.8)])
    pts = np.array([[4.0, 0.0, 1.0],      # through it at 1 m: above its top
                    [4.0, 0.0, 0.2],      # down through it
                    [4.0, 1.5, 0.2],      # beside it
                    [2.0, 0.0, 0.5],      # ends inside it
                    [1.0, 0.0, 0.2]])     # stops short
    np.testing.assert_array_equal(world.segments_hit_boxes(C, pts, box), [False, True, False, True, False])
    # a segment parallel to a face, just inside and just outside the slab
    b = world.box_table([world.Box(0.0, 0.0, 0.0, 2.0, 2.0, 2.0)])
    par = np.array([[-3.0, 0.999, 0.5], [-3.0, 1.001, 0.5]])
    np.testing.assert_array_equal(world.segments_hit_boxes(np.array([3.0, 0.999, 0.5]), par[:1], b), [True])
    np.testing.assert_array_equal(world.segments_hit_boxes(np.array([3.0, 1.001, 0.5]), par[1:], b), [False])


# -- agreement with PyBullet ----------------------------------------------------------------------

def _random_boxes(rng, heights):
    """One box per height, 10 m apart, of random yaw and size (walls among them)."""
    return [BoxCfg(10.0 * (k % 3), 10.0 + 10.0 * (k // 3), float(rng.uniform(-math.pi, math.pi)),
                   float(rng.uniform(0.05, 1.5)), float(rng.uniform(0.05, 1.0)), h) for k, h in enumerate(heights)]


def _poses_near(rng, boxes, n, pan=2.0):
    """Robot poses with M 0.17 to 0.45 m from a box's outline, any heading and pan angle."""
    out = []
    while len(out) < n:
        b = boxes[rng.integers(len(boxes))]
        a, r = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 1.5)
        x, y = b.x + r * math.cos(a), b.y + r * math.sin(a)
        if 0.17 < world.outline_distance(b, x, y) < 0.45:
            out.append(world.RobotState(x, y, rng.uniform(-math.pi, math.pi), rng.uniform(-pan, pan)))
    return out


def _pybullet_clearances(sc, poses):
    """(PyBullet clearance, PyBullet collision) per pose, the robot put there by the
    driver's own placement and its contacts computed afresh."""
    rows = []
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        for st in poses:
            d._place(st)
            d.p.performCollisionDetection(physicsClientId=d.cid)
            gt = d.ground_truth()
            rows.append((gt.clearance_m, gt.collision))
    return np.array(rows, float).T


@pytest.mark.pybullet
@pytest.mark.parametrize("bar", [False, True], ids=["scout", "pan-bar"])
def test_box_clearance_agrees_with_pybullet(paper, tmp_path, bar):
    """Random boxes (walls, tall ones, and low ones under the body, the bar and the
    wheels' centres) at random poses and pan angles, grazing ones among them: the footprint's clearance against
    PyBullet's closest points over every link, and the sign against its contacts.
    Deep penetrations are left out (Bullet's penetration depth there is its solver's
    estimate, not the geometry's: poses its clearance puts below −5 mm)."""
    path = _urdf_with(tmp_path, "pan_link", PAN_BAR) if bar else URDF
    fp = load_robot_description(path).footprint
    rng = np.random.default_rng(31 + bar)
    boxes = _random_boxes(rng, [0.03, 0.05, 0.07, 0.25, 0.3, 0.47, 1.2])
    sc = replace(paper, robot=replace(paper.robot, urdf=str(path)), start=StartCfg(-8.0, -8.0, 0.0, 0.0),
                 obstacles=[], boxes=boxes)
    first = _poses_near(rng, sc.boxes_world, 400)
    pb, _ = _pybullet_clearances(sc, first)
    # and as many grazing ones: each moved along the normal from its nearest box by what
    # PyBullet's clearance there lacks from a gap drawn in [−4, 10] mm
    grazing = []
    for st, g in zip(first, pb):
        b = min(sc.boxes_world, key=lambda b: world.outline_distance(b, st.x, st.y))
        qx, qy, d = b.nearest_point(st.x, st.y)
        step = (rng.uniform(-0.004, 0.01) - g) / d
        grazing.append(world.RobotState(st.x + step * (st.x - qx), st.y + step * (st.y - qy), st.theta, st.phi))
    poses = first + grazing
    pb, hit = _pybullet_clearances(sc, poses)
    kin = np.array([world.footprint_clearance(st, [], fp, sc.boxes_world) for st in poses])
    keep = pb > -0.005
    assert np.count_nonzero(keep) > 350 and np.count_nonzero(kin[keep] < 0) > 10
    np.testing.assert_allclose(kin[keep], pb[keep], atol=1e-3)
    np.testing.assert_array_equal(kin < 0, hit.astype(bool))          # every pose, deep ones too
    # by a box between the body's bottom (6.5 cm) and 30 cm, at clearances under 12 cm
    # (the bar, 45 cm up, is then farther), every contact is on the box's side: exact
    # on both sides. Elsewhere Bullet's GJK runs with its default margins on the robot's
    # shapes: the body cylinder's rim over a low box's top edge, and the bar's box,
    # measure up to 0.7 mm long
    side = np.array([0.2 < min(sc.boxes_world, key=lambda b: world.outline_distance(b, st.x, st.y)).height <= 0.3
                     for st in poses]) & keep & (pb < 0.12)
    assert np.count_nonzero(side) > 100
    err = np.abs(kin - pb)
    assert np.max(err[side]) < 1e-5
    print(f"\nbox poses ({'pan bar' if bar else 'scout'}): {np.count_nonzero(keep)} ({np.count_nonzero(kin[keep] < 0)} "
          f"in collision), max |kinematic - pybullet| = {np.max(err[keep]) * 1e3:.3f} mm, "
          f"{np.max(err[side]) * 1e3:.4f} mm on the boxes' sides")


@pytest.mark.pybullet
def test_sight_segments_through_boxes_agree_with_pybullet_rays():
    """Random segments among random boxes: ``segments_hit_boxes`` against PyBullet's
    ``rayTestBatch`` on the same boxes, identical away from grazing (a segment whose
    answer changes when every box grows or shrinks by 1 mm is grazing, and left out)."""
    import pybullet as p
    rng = np.random.default_rng(4)
    boxes = [world.Box(*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi), *rng.uniform(0.05, 1.2, 2),
                       rng.uniform(0.1, 1.5)) for _ in range(6)]
    cid = p.connect(p.DIRECT)
    try:
        for b in boxes:
            cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=[b.size_x / 2, b.size_y / 2, b.height / 2],
                                        physicsClientId=cid)
            p.createMultiBody(0, cs, -1, [b.x, b.y, b.height / 2], p.getQuaternionFromEuler([0, 0, b.yaw]),
                              physicsClientId=cid)
        a = np.column_stack([rng.uniform(-3, 3, (4000, 2)), rng.uniform(0.0, 2.0, 4000)])
        e = np.column_stack([rng.uniform(-3, 3, (4000, 2)), rng.uniform(0.0, 2.0, 4000)])

        def grown(g):
            return world.box_table([world.Box(b.x, b.y, b.yaw, b.size_x + 2 * g, b.size_y + 2 * g, b.height + g)
                                    for b in boxes])
        # a segment starts outside every box (Bullet's ray does not see a box it starts in)
        starts = np.array([all(world.outline_distance(b, *q[:2]) > 1e-3 or q[2] > b.height + 1e-3 for b in boxes)
                           for q in a])
        a, e = a[starts], e[starts]
        ours = np.array([world.segments_hit_boxes(q, e[k:k + 1], world.box_table(boxes))[0]
                         for k, q in enumerate(a)])
        lo = np.array([world.segments_hit_boxes(q, e[k:k + 1], grown(-1e-3))[0] for k, q in enumerate(a)])
        hi = np.array([world.segments_hit_boxes(q, e[k:k + 1], grown(1e-3))[0] for k, q in enumerate(a)])
        hits = p.rayTestBatch(a.tolist(), e.tolist(), physicsClientId=cid)
    finally:
        p.disconnect(cid)
    bullet = np.array([h[0] >= 0 for h in hits])
    clear = lo == hi
    assert np.count_nonzero(clear) > 0.95 * len(a) and 0.2 < ours[clear].mean() < 0.8
    np.testing.assert_array_equal(ours[clear], bullet[clear])
    # one camera, many points at once (the vectorised grid), as the ground truth calls it
    C = a[0]
    np.testing.assert_array_equal(world.segments_hit_boxes(C, e, world.box_table(boxes)),
                                  [world.segments_hit_boxes(C, e[k:k + 1], world.box_table(boxes))[0]
                                   for k in range(len(e))])


# boxes that occlude the paper mission's start view beside the target's line of sight:
# a yawed box where the paper's second cylinder stands, a wall across, a thin post,
# a wall along the path running out of the image's left side and one across it
OCCLUDING = [BoxCfg(3.5, 1.25, 0.4, 0.8, 0.6, 1.5), BoxCfg(3.0, 1.6, 1.2, 1.4, 0.08, 1.2),
             BoxCfg(2.5, 1.1, -0.3, 0.12, 0.12, 1.0), BoxCfg(2.2, 1.75, -0.2, 3.0, 0.1, 1.3),
             BoxCfg(3.0, 2.0, 1.2, 1.4, 0.08, 1.2)]


@pytest.mark.pybullet
@pytest.mark.parametrize("k", range(len(OCCLUDING)))
def test_box_occluder_borders_match_the_depth_image(paper, k):
    """The exact occluder of a box (its silhouette's corners of extreme bearing, or
    the image side) against the one the rendered depth image gives
    (``occluder_from_depth`` in the rendered perception), on PyBullet's render."""
    from harness.perception import Perception
    sc = replace(paper, obstacles=[], boxes=[OCCLUDING[k]])
    with drivers.create("pybullet", sc, sensors="geometric") as dg:
        exact = dg.read().occluder
        _, C, R, _, _ = dg._state()
        view = dg._marker_view()
    sil = world.select_occluder(view, C, R, [], sc.camera, 0.5, sc.boxes_world)
    assert sil is not None and sil.kind == "box" and exact is not None
    with drivers.create("pybullet", sc) as dr:
        obs, _ = Perception.for_run(sc, dr)(dr.read())
    occ = obs.occluder
    assert occ is not None
    print(f"\nbox {k}: exact u {exact.u_left:.2f} .. {exact.u_right:.2f}, depth image {occ.u_left} .. {occ.u_right}; "
          f"z {exact.z_left:.3f}, {exact.z_right:.3f} against {occ.z_left:.3f}, {occ.z_right:.3f}")
    assert occ.u_left == pytest.approx(exact.u_left, abs=1.0)
    assert occ.u_right == pytest.approx(exact.u_right, abs=1.0)
    assert occ.z_left == pytest.approx(exact.z_left, rel=0.01)
    assert occ.z_right == pytest.approx(exact.z_right, rel=0.01)


def _board_on_a_wall(paper, y: float, pan: float):
    """The paper's board 8 cm before a wall's face (the 0.1 m wall's centre 13 cm behind it),
    seen obliquely from 1.5 m before the wall and ``y`` m aside, the camera turned
    ``pan`` rad towards the board."""
    wall = BoxCfg(6.13, 0.0, 0.0, 0.1, 5.0, 1.2)
    return replace(paper, obstacles=[], boxes=[wall], start=StartCfg(4.5, y, 0.0, pan))


@pytest.mark.parametrize("y, pan", [(-1.0, 0.55), (-1.3, 0.7), (1.1, -0.6)])
def test_a_backdrop_wall_occludes_from_where_it_is_nearer_than_the_board(paper, y, pan):
    """The wall behind the board, in the exact rule: its inner border is the ordinate
    whose ray meets the wall's face (the plane x = 6.08) at the board's centre depth
    less OCCLUDER_MARGIN, solved by hand; the border beyond is the image side."""
    sc = _board_on_a_wall(paper, y, pan)
    st = world.RobotState(sc.start.x, sc.start.y, sc.start.theta, sc.start.pan)
    r = sc.robot
    C, R = world.camera_pose(st, r.Dx, r.a, r.b, r.camera_height)
    view = world.observe_target(sc.points, C, R, [], sc.camera, None, sc.boxes_world)
    sil = world.select_occluder(view, C, R, [], sc.camera, 0.5, sc.boxes_world)
    assert sil is not None and sil.kind == "box"
    z_max = float(np.mean(view.z)) - world.OCCLUDER_MARGIN
    # depth t along the ray of ordinate Y: C_x + t (R[2,0] + Y R[1,0]) = 6.08
    y_star = ((6.08 - C[0]) / z_max - R[2, 0]) / R[1, 0]
    # Y grows to the image's left (u = cx − fx Y): from y < 0 the near end is on the right
    inner, outer = (sil.Y_plus, sil.Y_minus) if y < 0 else (sil.Y_minus, sil.Y_plus)
    assert inner == pytest.approx(y_star, abs=1e-5)
    assert outer == pytest.approx(sc.camera.Y_min if y < 0 else sc.camera.Y_max, abs=1e-12)
    assert (view.Y > sil.Y_plus).all() or (view.Y < sil.Y_minus).all()      # clear of the board
    # a post halfway to the board, beside its line of sight: the occluder
    mid = 0.5 * (C[:2] + np.asarray(sc.target.position[:2]))
    post = world.Cylinder(float(mid[0]), float(mid[1]) + 0.35, 0.1, 1.5)
    occ = world.select_occluder(view, C, R, [post], sc.camera, 0.5, sc.boxes_world)
    assert occ is not None and occ.kind == "cylinder"


@pytest.mark.pybullet
@pytest.mark.parametrize("y, pan", [(-1.0, 0.55), (-1.3, 0.7), (1.1, -0.6)])
def test_the_wall_a_board_hangs_on_occludes_by_its_near_part_only(paper, y, pan):
    """Seen obliquely, the wall's near end comes nearer the camera than the board and
    its silhouette covers the whole image; yet no line of sight to the board crosses
    it. The rendered depth image (``occluder_from_depth``) finds the occluder in the
    wall's columns nearer than the board by its margin, clear of the board; the exact
    rule (``world.select_occluder``) must find the same, where it took the whole
    silhouette and fed eq. 8-13 d_occ = 0 (the room family's runs that did not
    converge, the pan banging between the image sides)."""
    from harness.perception import Perception
    sc = _board_on_a_wall(paper, y, pan)
    with drivers.create("pybullet", sc, sensors="geometric") as dg:
        obs = dg.read()
        _, C, R, _, _ = dg._state()
        view = dg._marker_view()
    assert obs.features is not None and np.isfinite(obs.features.points_px).all()
    sil = world.box_silhouette(C, R, sc.boxes_world[0], 0, sc.camera.Y_min, sc.camera.Y_max)
    assert sil is not None and sil.range < float(view.z.min())      # nearer than the board, around it
    assert sil.Y_minus <= view.Y.min() and view.Y.max() <= sil.Y_plus
    exact = obs.occluder
    with drivers.create("pybullet", sc) as dr:
        seen, _ = Perception.for_run(sc, dr)(dr.read())
    image = seen.occluder
    assert exact is not None and image is not None and seen.features is not None
    u = obs.features.points_px[:, 0]
    for occ in (exact, image):           # clear of the board, on one side of it
        assert occ.u_left > u.max() + 50 or occ.u_right < u.min() - 50, (occ, u)
    print(f"\nwall at y {y}: exact u {exact.u_left:.1f} .. {exact.u_right:.1f}, depth image "
          f"{image.u_left} .. {image.u_right}")
    assert exact.u_left == pytest.approx(image.u_left, abs=6.0)
    assert exact.u_right == pytest.approx(image.u_right, abs=6.0)


# -- scenarios ------------------------------------------------------------------------------------

def _paper_with(text: str) -> str:
    return (SCENARIO_DIR / "paper.yaml").read_text() + text


@pytest.mark.parametrize("line, key, words", [
    ("  - {x: 3.0, y: 1.0, yaw: 0.0, size_x: 0, size_y: 0.5, height: 1.0}", "boxes[0].size_x", "must be > 0"),
    ("  - {x: 3.0, y: 1.0, yaw: 0.0, size_x: 0.5, size_y: 0.5, height: -1.0}", "boxes[0].height", "must be > 0"),
    ("  - {x: 3.0, y: 1.0, yaw: 0.0, size_x: 0.5, size_y: 0.5, height: 1.0, colour: red}", "boxes[0].colour",
     "unknown key"),
    ("  - {x: 3.0, y: 1.0, size_x: 0.5, size_y: 0.5, height: 1.0}", "boxes[0].yaw", ""),
    # 5 mm into the left wheel (the start is (0, 1), heading +x)
    ("  - {x: 0.0, y: 1.505, yaw: 0.0, size_x: 0.4, size_y: 0.5, height: 1.0}", "boxes[0]", "overlaps the robot"),
    ("  - {x: 0.0, y: 1.55, yaw: 0.3, size_x: 0.4, size_y: 0.5, height: 1.0}", "boxes[0]", "turn on the spot"),
    ("  - {x: 5.5, y: 0.0, yaw: 0.0, size_x: 0.3, size_y: 0.3, height: 1.0}", "boxes[0]", "desired camera pose"),
    ("  - {x: 3.0, y: 0.45, yaw: 0.0, size_x: 0.3, size_y: 0.3, height: 1.5}", "start", "behind a cylinder or a box"),
    ("  - {x: 3.2, y: 0.9, yaw: 0.0, size_x: 0.3, size_y: 0.3, height: 1.5}", "boxes[0]", "within D-"),
])
def test_bad_boxes_are_refused_naming_file_and_key(write_yaml, line, key, words):
    path = write_yaml(_paper_with("boxes:\n" + line + "\n"))
    with pytest.raises(ConfigError) as e:
        load_scenario(path)
    assert (e.value.path, e.value.key) == (str(path), key) and words in e.value.reason, e.value


def test_a_box_holding_a_target_point_is_refused(paper):
    sc = replace(paper, obstacles=[], boxes=[BoxCfg(6.1, 0.0, 0.0, 0.4, 0.6, 0.5)])
    with pytest.raises(ConfigError) as e:
        check_scope(sc)
    assert e.value.key == "boxes[0]" and "contains target point 0" in e.value.reason


def test_boxes_load_and_round_trip(write_yaml):
    from harness.scenario import scenario_from_dict, scenario_to_dict
    sc = load_scenario(write_yaml(_paper_with("boxes:\n  - {x: 3.5, y: 1.25, yaw: 0.4, size_x: 0.8, size_y: 0.6, "
                                              "height: 1.5}\n")))
    assert sc.boxes_world == [world.Box(3.5, 1.25, 0.4, 0.8, 0.6, 1.5)]
    assert scenario_from_dict(scenario_to_dict(sc), sc.path).boxes == sc.boxes
    assert "boxes" not in scenario_to_dict(load_scenario(SCENARIO_DIR / "paper.yaml"))
    # a box 0.5 m beside the second cylinder: closer than 2 d+
    near = replace(sc, boxes=[BoxCfg(3.5, 2.2, 0.0, 0.5, 0.2, 1.0)])
    assert any("boxes[0] and obstacles[1] are 0.45 m apart" in w for w in spacing_warnings(near))
    # walls that meet are one outline: no warning between them
    room = replace(sc, obstacles=[], boxes=[BoxCfg(8.0, 0.0, 0.0, 0.1, 4.0, 1.0), BoxCfg(5.0, 2.0, 0.0, 6.1, 0.1, 1.0)])
    assert not [w for w in spacing_warnings(room) if "boxes[0] and boxes[1]" in w]


# -- missions -------------------------------------------------------------------------------------

def _box_mission(paper):
    """The paper mission with its second cylinder replaced by a box of its size, turned."""
    return replace(paper, obstacles=paper.obstacles[:1], boxes=[BoxCfg(3.5, 1.25, 0.4, 0.8, 0.6, 1.5)])


@pytest.mark.slow
@pytest.mark.parametrize("driver, sensors", [("kinematic", None),
                                             pytest.param("pybullet", "geometric", marks=pytest.mark.pybullet)])
def test_a_mission_round_a_box(paper, tmp_path, driver, sensors):
    """The robot goes round the box (obstacle avoidance on its flat model) and reaches
    the target, with no contact; on PyBullet the ground truth's clearance comes from
    Bullet's own closest points on the GEOM_BOX body."""
    from harness.run import run_scenario
    from harness.trace import read_trace
    sc = _box_mission(paper)
    check_scope(sc)
    summary = run_scenario(sc, driver, tmp_path, plots=True, video=False,
                           driver_options={"sensors": sensors} if sensors else {})
    assert summary["success"] and not summary["collision"], summary
    assert math.isfinite(summary["min_clearance_m"]) and summary["min_clearance_m"] > 0.05
    # the box came within ξ+ and hid the target's side of the image: both avoidances ran
    c = read_trace(tmp_path / "trace.csv")
    assert min(world.outline_distance(sc.boxes_world[0], x, y) for x, y in zip(c["x"], c["y"])) < sc.control.d_plus
    assert summary["mu_ob_max"] == 1.0 and summary["mu_oa_max"] > 0.5
    assert (tmp_path / "plots" / "trajectory.png").is_file()


def test_the_plots_grown_outline_lies_at_its_distance():
    from harness.run_plots import box_outline
    b = world.Box(1.0, -2.0, 0.7, 1.2, 0.3, 1.0)
    assert box_outline(b) == list(b.corners)
    pts = box_outline(b, 0.45)
    assert len(pts) == 4 * 9
    np.testing.assert_allclose([world.outline_distance(b, x, y) for x, y in pts], 0.45, atol=1e-12)
    area = 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1]))
    # the rounded rectangle's area: the box, four side strips, four quarter discs
    assert area == pytest.approx(1.2 * 0.3 + 2 * 0.45 * (1.2 + 0.3) + math.pi * 0.45 ** 2, rel=0.01)
