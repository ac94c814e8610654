"""Exact (geometric) sensors from a simulator's state, shared by every simulated
backend: the projections of the 4 target points (hidden as the rendered detector
loses them: while any part of the point's marker is occluded or outside the image,
``harness.world.observe_target`` with the board's markers), the exact silhouette of the occluder and the exact local model of the
nearest obstacle (a cylinder or a box)."""

from __future__ import annotations

import math

import numpy as np

from drivers.base import OccluderPx, TargetFeatures
from harness import world
from harness.control import ObstacleModel
from harness.sensors import SonarLayout
from harness.sonar_ring import SimulatedRing
from harness.world import wrap


def exact_sensors(intr, cyl: list[world.Cylinder], st: world.RobotState, C, R, view: world.View,
                  rng: np.random.Generator, noise_px: float, min_height: float, boxes: list[world.Box] = ()):
    """(TargetFeatures, OccluderPx | None, ObstacleModel | None) of one instant, for the
    scenario's intrinsics, cylinders and boxes (which the backend holds: the scenario
    builds them afresh at each look-up)."""
    seen = view.in_image & ~view.occluded
    px = world.columns(view.u, view.v)
    if noise_px > 0:
        px = px + rng.normal(0.0, noise_px, px.shape)
    px[~seen] = np.nan
    depths = np.where(seen, view.z, np.nan)
    occ = None
    sil = world.select_occluder(view, C, R, cyl, intr, min_height, boxes)
    if sil is not None:
        occ = OccluderPx(intr.cx - intr.fx * sil.Y_plus, intr.cx - intr.fx * sil.Y_minus, sil.z_plus, sil.z_minus)
    near = world.nearest_obstacle(st, cyl, boxes)
    obstacle = None if near is None else ObstacleModel(near[0], near[1], near[2])
    return TargetFeatures(px, depths), occ, obstacle


def exact_obstacles(st: world.RobotState, cylinders, within: float, boxes=()) -> tuple:
    """The exact local model (d_av, normal, radius) of every cylinder and box whose
    surface lies within ``within`` of M, closest first: what a perfect obstacle tracker
    gives. A box's radius is inf: its faces are flat (at a corner too, whose outline
    is no circle: the local model stays a wall's)."""
    out = []
    for c in cylinders:
        dx, dy = st.x - c.x, st.y - c.y
        d_av = math.hypot(dx, dy) - c.radius
        if d_av <= within:
            normal = wrap(math.atan2(dy, dx) - st.theta)
            out.append(ObstacleModel(d_av, normal, c.radius))
    for b in boxes:
        d_av, normal = world.box_model(st, b)
        if d_av <= within:
            out.append(ObstacleModel(d_av, normal, math.inf))
    return tuple(sorted(out, key=lambda o: o.d_av))


SONAR_STREAM = 0x5050      # the ring's own random stream beside the seed's (pixel noise keeps its draws)


def ring_height(desc) -> float:
    """The ring's height above the floor: the URDF's sonar frames (base_link) on the base."""
    return desc.base_height + float(np.asarray(desc.sonar_frames, float)[:, 2, 3].mean())


def simulated_ring(sc, desc) -> tuple[SimulatedRing, SonarLayout]:
    """The scenario's ultrasonic ring on the URDF ``desc``'s sonar frames (its layout
    for the sonar fit, and the ring that fires in the simulated world), seeded from
    the scenario's seed on a stream of its own."""
    cfg = sc.sensors.sonar
    F = np.asarray(desc.sonar_frames, float)
    layout = SonarLayout.from_frames(F, cfg)
    ring = SimulatedRing(layout.x, layout.y, layout.yaw, ring_height(desc), cfg, sc.sonar_obstacles,
                         [sc.seed, SONAR_STREAM])
    return ring, layout


def ring_info(cfg, sensors: int) -> dict:
    """The ring's description for summary.json's driver info."""
    return {"model": "analytic ring (harness.sonar_ring)", "sensors": sensors, "beam_deg": cfg.beam_deg,
            "cutoff_deg": cfg.cutoff_deg, "range_m": [cfg.range_min, cfg.range_max], "groups": cfg.groups,
            "fire_interval_s": cfg.fire_interval_s, "noise_m": cfg.noise_m, "noise_per_m": cfg.noise_per_m,
            "dropout": cfg.dropout, "crosstalk": cfg.crosstalk, "multipath": cfg.multipath}
