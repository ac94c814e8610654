"""harness.sonar_ring against a dense ray cast: 10,000 rays across each sensor's cone,
each ray's first hit (circle or face, exact intersections) echoing when its angle
off that surface's normal is within the specular cut-off; a sensor's range is its
nearest echoing ray. The two are independent: the ring model never casts a ray."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.sonar_ring import Beam, Circle, Segment, box_faces, ring_ranges

BEAM = Beam(half_beam=math.radians(12.5), cutoff=math.radians(20.0), half_vertical=math.radians(4.0),
            range_min=0.15, range_max=3.0)
N_RAYS = 10_000
RING = 16
SENSORS = (0.2 * np.cos(np.arange(RING) * 2 * math.pi / RING), 0.2 * np.sin(np.arange(RING) * 2 * math.pi / RING),
           np.arange(RING) * 2 * math.pi / RING)


def dense_ranges(x, y, yaw, beam: Beam, obstacles, n: int = N_RAYS) -> np.ndarray:
    out = np.full(len(x), np.inf)
    for i in range(len(x)):
        a = yaw[i] + np.linspace(-beam.half_beam, beam.half_beam, n)
        dx, dy = np.cos(a), np.sin(a)
        best_t = np.full(n, np.inf)
        best_inc = np.full(n, np.inf)          # the first hit's angle off its normal (rad)
        for ob in obstacles:
            if isinstance(ob, Circle):
                fx, fy = x[i] - ob.x, y[i] - ob.y
                b = fx * dx + fy * dy
                disc = b * b - (fx * fx + fy * fy - ob.radius ** 2)
                t = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
                t = np.where(t > 0, t, np.inf)
                with np.errstate(invalid="ignore"):
                    hx, hy = x[i] + t * dx, y[i] + t * dy
                nx, ny = (hx - ob.x) / ob.radius, (hy - ob.y) / ob.radius
            else:
                ex, ey = ob.x1 - ob.x0, ob.y1 - ob.y0
                den = dx * ey - dy * ex
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = ((ob.x0 - x[i]) * ey - (ob.y0 - y[i]) * ex) / den
                    u = ((ob.x0 - x[i]) * dy - (ob.y0 - y[i]) * dx) / den
                t = np.where((t > 0) & (u >= 0) & (u <= 1) & np.isfinite(t), t, np.inf)
                nx, ny = np.full(n, ob.normal[0]), np.full(n, ob.normal[1])
            cos_inc = -(nx * dx + ny * dy)             # the ray reversed against the normal
            inc = np.arccos(np.clip(cos_inc, -1, 1))
            nearer = t < best_t
            best_t = np.where(nearer, t, best_t)
            best_inc = np.where(nearer, inc, best_inc)
        echo = np.isfinite(best_t) & (best_inc <= beam.cutoff)
        r = best_t[echo].min() if echo.any() else np.inf
        out[i] = r if beam.range_min <= r < beam.range_max else np.inf
    return out


def _scene(rng) -> list:
    """1-3 obstacles about the ring: cylinders (4 cm to 0.5 m), boxes, long walls."""
    obs = []
    for _ in range(int(rng.integers(1, 4))):
        a, d = rng.uniform(-math.pi, math.pi), rng.uniform(0.4, 2.5)
        cx, cy = d * math.cos(a), d * math.sin(a)
        kind = rng.integers(3)
        if kind == 0:
            obs.append(Circle(cx, cy, float(rng.uniform(0.02, 0.5))))
        elif kind == 1:
            obs += box_faces(cx, cy, *rng.uniform(0.1, 0.8, 2), rng.uniform(-math.pi, math.pi))
        else:
            obs += box_faces(cx, cy, 4.0, 0.1, rng.uniform(-math.pi, math.pi))     # a wall
    return obs


def _clear(obs) -> bool:
    """No obstacle over the ring itself (the robot would stand inside it)."""
    for ob in obs:
        if isinstance(ob, Circle) and math.hypot(ob.x, ob.y) - ob.radius < 0.3:
            return False
        if isinstance(ob, Segment):
            for t in np.linspace(0, 1, 50):
                if math.hypot(ob.x0 + t * (ob.x1 - ob.x0), ob.y0 + t * (ob.y1 - ob.y0)) < 0.3:
                    return False
    return True


def test_the_ring_is_the_dense_ray_casts_limit():
    """On 150 random scenes (2,400 sensors): every sensor the dense cast hears, the ring
    hears, within 2 mm (the rays' spacing: 0.044 mrad, under 0.2 mm at 3 m, and the
    cut-off's edge); every sensor it does not, the ring does not."""
    rng = np.random.default_rng(31)
    scenes = heard = 0
    worst = 0.0
    while scenes < 150:
        obs = _scene(rng)
        if not _clear(obs):
            continue
        scenes += 1
        ring = ring_ranges(*SENSORS, 0.22, BEAM, obs)
        dense = dense_ranges(*SENSORS, BEAM, obs)
        np.testing.assert_array_equal(np.isfinite(ring), np.isfinite(dense), err_msg=str(obs))
        both = np.isfinite(ring)
        heard += int(both.sum())
        if both.any():
            worst = max(worst, float(np.abs(ring[both] - dense[both]).max()))
    assert worst <= 2e-3, worst
    assert heard > 400          # the scenes are heard, not all out of range


@pytest.mark.parametrize("angle_deg,heard", [(0, True), (10, True), (12, True), (20, True), (32, True),
                                             (33, False), (45, False)])
def test_a_wall_is_heard_within_the_cutoff_of_its_normal_only(angle_deg, heard):
    """A long wall 1 m ahead of one sensor, its normal ``angle`` off the sensor's axis.
    Up to the half-beam (12.5°) the wall's foot, at normal incidence, lies in the
    cone: range 1 m. Beyond, the nearest surface in the cone is met by the cone's
    nearer edge at angle − 12.5° off the normal, heard while that is within the
    cut-off (20°): up to 32.5°, at range 1 / cos(angle − 12.5°)."""
    a = math.radians(angle_deg)
    ux, uy = -math.sin(a), math.cos(a)               # along the wall; its normal is (cos a, sin a) outwards
    cx, cy = math.cos(a), math.sin(a)                # the foot of the perpendicular, 1 m from the sensor
    wall = Segment(cx - 3 * ux, cy - 3 * uy, cx + 3 * ux, cy + 3 * uy)
    if wall.normal[0] * cx + wall.normal[1] * cy > 0:     # face the sensor
        wall = Segment(wall.x1, wall.y1, wall.x0, wall.y0)
    r = ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, [wall])[0]
    d = dense_ranges([0.0], [0.0], [0.0], BEAM, [wall])[0]
    assert math.isfinite(r) == heard and math.isfinite(d) == heard
    if heard:
        want = 1.0 if angle_deg <= 12.5 else 1.0 / math.cos(a - BEAM.half_beam)
        assert r == pytest.approx(want, abs=1e-9)


def test_a_thin_post_is_heard_wherever_it_lies_in_a_cone():
    """A 4 cm post at 0.3-2.9 m, at 2,000 random bearings: every sensor whose cone
    holds any of it hears it, at its nearest point's distance. A ray cast with one ray
    per 5° (the rendered ring's 5 rays across 25°) lets it slip through at range."""
    rng = np.random.default_rng(4)
    x, y, yaw = SENSORS
    slipped = 0
    for _ in range(2000):
        a, d = rng.uniform(-math.pi, math.pi), rng.uniform(0.5, 3.1)
        post = Circle(d * math.cos(a), d * math.sin(a), 0.02)
        r = ring_ranges(x, y, yaw, 0.22, BEAM, [post])
        for i in range(RING):
            wx, wy = post.x - x[i], post.y - y[i]
            dist = math.hypot(wx, wy)
            off = abs(math.remainder(math.atan2(wy, wx) - yaw[i], 2 * math.pi))
            inside = off + math.asin(min(1.0, post.radius / dist)) < BEAM.half_beam   # wholly in the cone
            if inside and dist - post.radius < BEAM.range_max:
                assert r[i] == pytest.approx(dist - post.radius, abs=1e-9)
        five = dense_ranges(x, y, yaw, BEAM, [post], n=5)
        slipped += int(np.sum(np.isfinite(r) & ~np.isfinite(five)))
    assert slipped > 100            # the sparse cast misses what the ring hears


def test_a_low_obstacle_is_heard_only_where_the_beam_reaches_down_to_it():
    """A 0.1 m box before a sensor 0.22 m up with a 4° vertical half-beam: the beam's
    lowest edge is at 0.1 m at 1.716 m; nearer, the box is under the beam."""
    edge = (0.22 - 0.10) / math.tan(BEAM.half_vertical)
    for d, heard in ((edge - 0.05, False), (edge + 0.05, True)):
        box = box_faces(d + 0.1, 0.0, 0.2, 0.4, 0.0, height=0.10)
        r = ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, box)[0]
        assert math.isfinite(r) == heard, d
        if heard:
            assert r == pytest.approx(d, abs=1e-9)


def test_blanking_and_range_limits_give_no_echo():
    """Below the blanking range there is no echo, not range_min; at range_max neither."""
    near = Circle(0.12, 0.0, 0.02)                   # 0.10 m: inside the blanking range
    far = Circle(3.05, 0.0, 0.04)                    # 3.01 m
    assert not np.isfinite(ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, [near])).any()
    assert not np.isfinite(ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, [far])).any()
    assert ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, [Circle(1.0, 0.0, 0.1)])[0] == pytest.approx(0.9)


def test_an_obstacle_behind_another_is_not_heard():
    """A post hidden behind a wall turned away (which echoes nothing itself)."""
    wall = box_faces(0.8, 0.0, 0.05, 1.0, math.radians(40))
    post = Circle(1.5, 0.0, 0.1)
    assert ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, [post])[0] == pytest.approx(1.4)
    assert not np.isfinite(ring_ranges([0.0], [0.0], [0.0], 0.22, BEAM, wall + [post])[0])
    assert not np.isfinite(dense_ranges([0.0], [0.0], [0.0], BEAM, wall + [post])[0])


def _room(rng) -> list:
    """A room of walls that overlap at the corners (thin boxes), with a box pushed
    into a wall and a post against another: outlines that cross."""
    w, h = rng.uniform(3.0, 8.0), rng.uniform(3.0, 5.0)
    obs = box_faces(0.0, -h / 2 - 0.05, w + 0.2, 0.1, 0.0) + box_faces(0.0, h / 2 + 0.05, w + 0.2, 0.1, 0.0)
    obs += box_faces(-w / 2 - 0.05, 0.0, 0.1, h + 0.2, 0.0) + box_faces(w / 2 + 0.05, 0.0, 0.1, h + 0.2, 0.0)
    obs += box_faces(rng.uniform(-w / 3, w / 3), h / 2 - 0.1, *rng.uniform(0.3, 0.9, 2), rng.uniform(-0.6, 0.6))
    obs.append(Circle(-w / 2 + 0.05, rng.uniform(-h / 3, h / 3), float(rng.uniform(0.1, 0.3))))
    return obs


def test_the_simulated_ring_in_rooms_is_the_dense_ray_cast():
    """SimulatedRing evaluates each batch of firings on the obstacles within its reach
    that can face it, and the crossings between those: in 30 rooms, from 4 poses each
    (every group fired from its own), every sensor's reading is the dense cast's on
    the whole room, within 2 mm."""
    from dataclasses import replace

    from harness.scenario import SonarCfg
    from harness.sonar_ring import SimulatedRing
    rng = np.random.default_rng(7)
    cfg = replace(SonarCfg(), noise_m=0.0, noise_per_m=0.0, cutoff_deg=20.0, beam_deg=25.0, beam_vertical_deg=8.0)
    heard = compared = 0
    for _ in range(30):
        obs = _room(rng)
        ring = SimulatedRing(*SENSORS, 0.22, cfg, obs, 0)
        for _ in range(4):
            x, y, th = rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8), rng.uniform(-math.pi, math.pi)
            ring.fire_all([(n, x, y, th) for n in range(ring.n_groups)])
            got = ring.reading()[0]
            c, s = math.cos(th), math.sin(th)
            sx, sy = x + c * SENSORS[0] - s * SENSORS[1], y + s * SENSORS[0] + c * SENSORS[1]
            dense = dense_ranges(sx, sy, SENSORS[2] + th, cfg.beam, obs, n=4000)
            np.testing.assert_array_equal(np.isfinite(got), np.isfinite(dense), err_msg=f"{obs} {x, y, th}")
            both = np.isfinite(got)
            assert np.all(np.abs(got[both] - dense[both]) <= 2e-3)
            heard += int(both.sum())
            compared += len(got)
    assert heard > 0.3 * compared          # the walls are heard, not mostly glanced off
