"""The ultrasonic ring as every simulated backend fires it (harness.sonar_ring's
SimulatedRing, drivers.geometric.simulated_ring): each group's readings from the pose
of its own firing time, PyBullet's world heard as PyBullet's own ray cast sees it, the
transducer's imperfections at their configured rates, and the keys that set them."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers.base import Command
from harness import world
from harness.config import ConfigError
from harness.scenario import BoxCfg, CylinderCfg, SonarCfg
from harness.sonar_ring import Circle, SimulatedRing, ring_ranges
from harness.urdf import load_robot_description


def _ring(sc, **sonar):
    sonar = {"model": "ring", **sonar}
    return replace(sc, sensors=replace(sc.sensors, sonar=replace(sc.sensors.sonar, **sonar)))


def _quiet(sc):
    return _ring(sc, noise_m=0.0, noise_per_m=0.0)


def _world_sensors(desc, st):
    """Each sensor's position and axis in the world, the base at pose ``st``."""
    F = desc.sonar_frames
    c, s = math.cos(st.theta), math.sin(st.theta)
    bx, by = F[:, 0, 3], F[:, 1, 3]
    return (st.x + c * bx - s * by, st.y + s * bx + c * by, st.theta + np.arctan2(F[:, 1, 0], F[:, 0, 0]),
            desc.base_height + float(F[:, 2, 3].mean()))


def test_each_group_reads_from_the_pose_of_its_firing_time(nominal):
    """Moving and turning through one period: sensor k's reading is stamped with its
    group's firing time (group k mod 4; firing n, at n · 37.5 ms, is group n mod 4) and
    equals the ring from the base's pose at that time (eq. 1 integrated to it), not from the period's end."""
    sc = _quiet(replace(nominal, obstacles=[CylinderCfg(1.0, 1.6, 0.3, 1.5), CylinderCfg(0.6, 0.2, 0.25, 1.5)]))
    desc = load_robot_description(sc.robot.urdf)
    cmd = Command(0.3, 0.8, 0.0)
    with drivers.create("kinematic", sc) as d:
        d.write(cmd)
        d.advance(sc.Ts)
        obs = d.read()
    cfg = sc.sensors.sonar
    start = sc.start_state()
    k = np.arange(16)
    np.testing.assert_allclose(obs.sonar_t, cfg.fire_interval_s * (1 + (k - 1) % 4), rtol=0, atol=1e-12)
    expected = np.full(16, np.inf)
    for g in range(4):
        st = world.integrate(start, cmd.v, cmd.omega, cmd.varpi, cfg.fire_interval_s * (g + 1))
        x, y, yaw, z = _world_sensors(desc, st)
        idx = k[k % 4 == (g + 1) % 4]
        expected[idx] = ring_ranges(x[idx], y[idx], yaw[idx], z, cfg.beam, sc.sonar_obstacles)
    assert np.count_nonzero(np.isfinite(expected)) >= 3
    np.testing.assert_allclose(obs.sonar, expected, rtol=0, atol=1e-12)
    x, y, yaw, z = _world_sensors(desc, world.integrate(start, cmd.v, cmd.omega, cmd.varpi, sc.Ts))
    at_end = ring_ranges(x, y, yaw, z, cfg.beam, sc.sonar_obstacles)
    assert np.nanmax(np.abs(np.where(np.isfinite(at_end), at_end, 0) - np.where(np.isfinite(obs.sonar),
                                                                                  obs.sonar, 0))) > 0.01


@pytest.mark.pybullet
def test_the_pybullet_world_rings_as_pybullets_own_ray_cast_hears_it(nominal):
    """The ring on PyBullet's world (cylinders, a thin post, two boxes) against
    PyBullet's own rayTestBatch: 2,000 rays across each cone at the ring's height, each
    first hit echoing when the surface there (the chord through its neighbours' hits)
    faces the ray within the cut-off, or lies within 2 mm of a box's vertical edge
    (which diffracts); a sensor's range is its nearest echoing ray. Same echoes, ranges
    within 3 mm (the edges' 2 mm window)."""
    import pybullet as p

    boxes = [BoxCfg(1.6, -0.5, 0.5, 1.2, 0.3, 1.0), BoxCfg(-0.4, 1.6, -0.2, 0.4, 0.4, 1.0)]
    cyls = [CylinderCfg(1.2, 0.9, 0.2, 1.5), CylinderCfg(-0.9, -0.8, 0.04, 1.5)]
    sc = _quiet(replace(nominal, obstacles=cyls, boxes=boxes))
    sc = replace(sc, target=replace(sc.target, position=(7.0, 0.0, 0.7)))      # the board beyond range
    cfg = sc.sensors.sonar
    rng = np.random.default_rng(3)
    poses = [world.RobotState(*rng.uniform(-0.4, 0.4, 2), rng.uniform(-math.pi, math.pi), 0.0) for _ in range(12)]
    n, k = 2000, 2
    corners = np.array([c for b in sc.boxes_world for c in b.corners])
    step = 2 * cfg.beam.half_beam / (n - 1)
    agree, echoes = 0, 0
    with drivers.create("pybullet", sc, sensors="geometric") as d:
        desc = d.desc
        for b in d.obstacle_ids:        # Bullet's ray test misses some boxes of zero margin (the
            # driver's, for exact closest points); the rays only need Bullet's default
            p.changeDynamics(b, -1, collisionMargin=0.001, physicsClientId=d.cid)
        for st in poses:
            ours = d.sonar_at(st)
            x, y, yaw, z = _world_sensors(desc, st)
            # the cone's rays, and k more either side for the normals at its edges
            m = n + 2 * k
            a = yaw[:, None] + (np.arange(m) - k - (n - 1) / 2)[None, :] * step
            o = np.column_stack([np.repeat(x, m), np.repeat(y, m), np.full(16 * m, z)])
            u = np.column_stack([np.cos(a).ravel(), np.sin(a).ravel(), np.zeros(16 * m)])
            a0, a1 = (o + 1e-3 * u).tolist(), (o + cfg.range_max * u).tolist()
            hits = [h for j in range(0, 16 * m, m)          # a sensor a batch (PyBullet's batch limit)
                    for h in p.rayTestBatch(a0[j:j + m], a1[j:j + m], physicsClientId=d.cid)]
            # each hit's surface normal from the hit points of the rays either side (the
            # surface's chord: PyBullet's own normals on boxes are a convex cast's, not
            # the face's), echoing within the cut-off of the ray
            body = np.array([h[0] for h in hits]).reshape(16, m)
            frac = np.array([h[2] for h in hits]).reshape(16, m)
            pts = np.array([h[3] for h in hits])[:, :2].reshape(16, m, 2)
            tang = np.zeros_like(pts)
            tang[:, k:-k] = pts[:, 2 * k:] - pts[:, :-2 * k]
            same = np.zeros_like(body, bool)
            same[:, k:-k] = (body[:, 2 * k:] == body[:, k:-k]) & (body[:, :-2 * k] == body[:, k:-k])
            # and on one face: the half-chords either side agree (not across a box's corner)
            back, ahead = np.zeros_like(pts), np.zeros_like(pts)
            back[:, k:-k], ahead[:, k:-k] = pts[:, k:-k] - pts[:, :-2 * k], pts[:, 2 * k:] - pts[:, k:-k]
            bend = np.abs(back[..., 0] * ahead[..., 1] - back[..., 1] * ahead[..., 0])
            same &= bend <= 0.02 * np.linalg.norm(back, axis=-1) * np.linalg.norm(ahead, axis=-1) + 1e-12
            normal = np.stack([tang[..., 1], -tang[..., 0]], axis=-1)
            normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
            cos_inc = np.abs((normal * u[:, :2].reshape(16, m, 2)).sum(axis=-1))
            # a box's vertical edge diffracts: a ray that hits within 2 mm of one echoes
            # whatever the angle (Bullet rounds the edge by its 1 mm margin)
            corner = np.hypot(*(pts[:, :, None, :] - corners[None, None]).transpose(3, 0, 1, 2)).min(axis=-1)
            solid = (body >= 0) & (body != d.robot)
            echo = solid & (corner <= 2e-3) | solid & same & (corner > 2e-3) & (cos_inc >= math.cos(cfg.beam.cutoff))
            r = np.where(echo, 1e-3 + frac * (cfg.range_max - 1e-3), np.inf)[:, k:-k]
            bullet = r.min(axis=1)
            np.testing.assert_array_equal(np.isfinite(ours), np.isfinite(bullet))
            fin = np.isfinite(ours)
            np.testing.assert_allclose(ours[fin], bullet[fin], rtol=0, atol=3e-3)
            agree += 1
            echoes += int(fin.sum())
    assert agree == len(poses) and echoes >= 30


def _rates_ring(**kw):
    cfg = replace(SonarCfg(), noise_m=0.0, noise_per_m=0.0, **kw)
    # a ring of 16 sensors 0.2 m out, inside a circular room of 1.5 m: every sensor
    # faces the wall at 1.3 m (a concave circle: the ring hears its inside)
    ang = np.arange(16) * 2 * math.pi / 16
    ring = SimulatedRing(0.2 * np.cos(ang), 0.2 * np.sin(ang), ang, 0.3, cfg,
                         [Circle(0.0, 0.0, 0.9), Circle(2.4, 0.0, 0.4)], 1)
    return ring, cfg


def test_dropouts_crosstalk_and_multipath_occur_at_their_rates():
    """Over 4,000 firings of a sensor facing a post 1.7 m out, the share of each outcome
    lies in its 99.9 % binomial interval: no echo (dropout), a nearer one (crosstalk),
    a farther one (multipath), the true one (the rest)."""
    ring, cfg = _rates_ring(dropout=0.1, crosstalk=0.05, multipath=0.08)
    clean, _ = _rates_ring()
    clean.fire_all([(n, 0.0, 0.0, 0.0) for n in range(4)])
    truth = clean.reading()[0][0]
    assert 1.0 < truth < 2.0
    out = []
    for n in range(4000):
        ring.fire_all([(4 * n, 0.0, 0.0, 0.0)])         # group 0: sensor 0 faces the post
        out.append(ring.reading()[0][0])
    out = np.array(out)
    shares = {"dropout": np.isinf(out).mean(), "crosstalk": (out < truth - 1e-9).mean(),
              "multipath": ((out > truth + 1e-9) & np.isfinite(out)).mean()}
    for k, share in shares.items():
        p = getattr(cfg, k)
        half = 3.29 * math.sqrt(p * (1 - p) / len(out))
        assert abs(share - p) < half, (k, share, p)
    assert (out[np.isfinite(out)] >= cfg.range_min).all() and (out[np.isfinite(out)] < cfg.range_max).all()


def test_range_noise_grows_with_range():
    """σ = noise_m + noise_per_m · r: measured on 3,000 readings at two ranges, each
    within 8 % of its own figure (the 99.9 % interval of a standard deviation from
    3,000 draws is about ±6 %)."""
    for dist in (0.6, 2.4):
        cfg = replace(SonarCfg(), noise_m=0.005, noise_per_m=0.02)
        ring = SimulatedRing([0.0], [0.0], [0.0], 0.3, replace(cfg, groups=1), [Circle(dist + 0.3, 0.0, 0.3)], 2)
        r = []
        for n in range(3000):
            ring.fire_all([(n, 0.0, 0.0, 0.0)])
            r.append(ring.reading()[0][0])
        sigma = cfg.noise_m + cfg.noise_per_m * dist
        assert np.std(r) == pytest.approx(sigma, rel=0.08)
        assert np.mean(r) == pytest.approx(dist, abs=4 * sigma / math.sqrt(3000))


def test_the_same_seed_gives_the_same_readings_after_reactivation(nominal):
    """The ring's draws restart with each activation, as the pixel noise's do: a
    driver activated again reads what a fresh one reads."""
    sc = _ring(replace(nominal, obstacles=[CylinderCfg(1.0, 1.6, 0.3, 1.5)]), dropout=0.3, crosstalk=0.1)

    def readings(d):
        out = []
        for _ in range(6):
            d.write(Command(0.2, 0.1, 0.0))
            d.advance(sc.Ts)
            out.append(d.read().sonar)
        return np.array(out)
    with drivers.create("kinematic", sc) as d:
        first = readings(d)
        d.deactivate()
        d.activate()
        again = readings(d)
    with drivers.create("kinematic", replace(sc, seed=sc.seed + 1)) as d:
        other = readings(d)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(np.isfinite(first), np.isfinite(other)) or not np.allclose(
        np.where(np.isfinite(first), first, 0), np.where(np.isfinite(other), other, 0))


def test_exact_obstacles_are_an_explicit_choice(nominal):
    """``sensors.sonar.model: exact``: no ring, each obstacle's exact model handed over;
    the default ring: readings, no models (the sonar fit and the tracker make them)."""
    sc = replace(nominal, obstacles=[CylinderCfg(1.0, 1.6, 0.3, 1.5)])
    with drivers.create("kinematic", _ring(sc, model="exact")) as d:
        obs = d.read()
    assert obs.sonar is None and obs.obstacle is not None
    assert obs.obstacle.d_av == pytest.approx(math.hypot(1.0, 0.6) - 0.3)
    with drivers.create("kinematic", sc) as d:
        obs = d.read()
    assert obs.sonar is not None and np.isfinite(obs.sonar).any() and obs.obstacle is None and obs.obstacles == ()


@pytest.mark.parametrize("key,value,words", [
    ("fire_interval_s", 0.01, "round trip at range_max (17.5 ms"),
    ("dropout", 1.0, "probability"),
    ("cutoff_deg", 0.0, "(0, 90]"),
    ("groups", 0, ">= 1"),
    ("model", "rays", "must be one of"),
])
def test_bad_ring_keys_are_refused_naming_file_and_key(write_yaml, key, value, words):
    from harness.scenario import SCENARIO_DIR, load_scenario
    path = write_yaml((SCENARIO_DIR / "nominal.yaml").read_text() + f"sensors: {{sonar: {{{key}: {value}}}}}\n")
    with pytest.raises(ConfigError) as e:
        load_scenario(path)
    assert e.value.key == f"sensors.sonar.{key}" and words in str(e.value), str(e.value)


def test_a_familys_sonar_draws_are_checked_and_drawn_apart(tmp_path):
    """A family's ``sonar:`` block: a value the ring refuses is refused at load, naming
    the family and the key; drawn values come from a stream of their own, so the layouts
    are those of the family without the block."""
    from harness.campaign.family import FAMILY_DIR, draw_scenario, load_family
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nextends: clutter\nsonar: {fire_interval_s: {uniform: [0.005, 0.05]}}\n")
    with pytest.raises(ConfigError) as e:
        load_family(bad)
    assert e.value.key == "sonar.fire_interval_s" and str(bad) in str(e.value)
    good = tmp_path / "good.yaml"
    good.write_text("name: good\nextends: clutter\nsonar: {dropout: {uniform: [0.0, 0.2]}, groups: {choice: [1, 8]}}\n")
    plain, drawn = load_family(FAMILY_DIR / "clutter.yaml"), load_family(good)
    seen = set()
    for i in range(40):
        a, b = draw_scenario(*plain[:2], 0, i), draw_scenario(*drawn[:2], 0, i)
        assert (a.scenario is None) == (b.scenario is None)
        if a.scenario is None:
            continue
        assert a.scenario.obstacles == b.scenario.obstacles and a.scenario.start == b.scenario.start
        s = b.scenario.sensors.sonar
        assert 0.0 <= s.dropout <= 0.2 and s.groups in (1, 8)
        seen.add((round(s.dropout, 6), s.groups))
    assert len(seen) >= 3
