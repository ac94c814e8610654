"""The data a driver and the loop exchange each period: the command (v, ω, ϖ), one
observation of the sensors, and (simulators) the ground truth. They sit below
every layer that uses them: drivers make them, perception and the runtime read
them (``drivers.base`` re-exports them for backends)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Command:
    v: float
    omega: float
    varpi: float

    @staticmethod
    def zero() -> "Command":
        return Command(0.0, 0.0, 0.0)

    def as_array(self) -> np.ndarray:
        return np.array([self.v, self.omega, self.varpi])


@dataclass(frozen=True)
class TargetFeatures:
    """The 4 target points in pixels (nan rows where a point is not detected), in
    the pattern's fixed order, with their depths in F_C (m)."""

    points_px: np.ndarray   # (4, 2) columns u, v
    depths: np.ndarray      # (4,)


@dataclass(frozen=True)
class OccluderPx:
    """Occluding object's borders in the image (pixel columns, u_left < u_right) and
    the depths of the points they are the image of."""

    u_left: float
    u_right: float
    z_left: float
    z_right: float


@dataclass(frozen=True)
class Observation:
    """One time-stamped sensor reading."""

    t: float                        # seconds since activation (sim or monotonic)
    phi: float                      # pan encoder: θ_pl − θ (rad)
    l: float                        # odometry: curvilinear abscissa (m)
    features: TargetFeatures | None = None
    occluder: OccluderPx | None = None
    obstacle: Any = None            # harness.control.ObstacleModel or None (nothing within range)
    image: np.ndarray | None = None
    depth_image: np.ndarray | None = None     # linear depth (m); may be lazy (index it, or np.asarray)
    sonar: np.ndarray | None = None           # each sensor's latest range (m; inf: no echo)
    sonar_t: np.ndarray | None = None         # each reading's firing time (s, the clock of ``t``); None: at ``t``
    heading: float | None = None    # odometry: base heading turned since activation, r(φ_R − φ_L)/s (rad)
    obstacles: tuple = ()           # every obstacle's ObstacleModel, closest first (``obstacle`` is the first)


@dataclass(frozen=True)
class GroundTruth:
    """Simulator truth, independent of perception."""

    x: float
    y: float
    theta: float
    theta_pl: float
    clearance_m: float
    collision: bool
    occluded: int          # target points hidden by an obstacle
    out_of_view: int       # target points outside the image
    pixels: np.ndarray = field(default_factory=lambda: np.full((4, 2), np.nan))
