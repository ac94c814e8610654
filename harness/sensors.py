"""The sensors' models, beside the URDF that places them: the pinhole camera
(intrinsics, matrix, undistortion criteria) and the ultrasonic ring's layout and beam model (each sensor's first echo
on circles). The simulated ring, the HIL sonar node and the sonar fit all use this
one beam model."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from harness.config import ParameterError


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ParameterError(name, f"must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (the robot backend takes its own from its
    calibration file). Pixel (u, v) relates to the paper's (X, Y) by u = cx − fx·Y,
    v = cy + fy·X (x_C down, y_C left)."""

    fx: float               # px: focal length along u (across the image)
    fy: float               # px: focal length along v (down the image)
    cx: float               # px: the principal point's u, inside the image
    cy: float               # px: the principal point's v, inside the image
    width: int              # px
    height: int             # px

    def __post_init__(self) -> None:
        for n in ("fx", "fy"):
            _positive(n, getattr(self, n))
        for n in ("width", "height"):
            v = getattr(self, n)
            if not (isinstance(v, int) and v > 0):
                raise ParameterError(n, f"must be a positive integer, got {v!r}")
        if not (0 < self.cx < self.width):
            raise ParameterError("cx", f"must lie inside the image (0, {self.width}), got {self.cx}")
        if not (0 < self.cy < self.height):
            raise ParameterError("cy", f"must lie inside the image (0, {self.height}), got {self.cy}")

    @property
    def Y_min(self) -> float:
        """Normalized ordinate of the right image side (u = width)."""
        return -(self.width - self.cx) / self.fx

    @property
    def Y_max(self) -> float:
        """Normalized ordinate of the left image side (u = 0)."""
        return self.cx / self.fx

    def to_pixels(self, X, Y):
        X = np.asarray(X, float)
        Y = np.asarray(Y, float)
        return self.cx - self.fx * Y, self.cy + self.fy * X

    def to_normalized(self, u, v):
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        return (v - self.cy) / self.fy, (self.cx - u) / self.fx


def camera_matrix(intr: Intrinsics) -> np.ndarray:
    return np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])


# OpenCV's default runs 5 fixed-point iterations, which stop short of the point at the
# corners of a strong webcam barrel (k1 = -0.35); these run to 1e-9 in at most 50
# (16 points a frame)
UNDISTORT_CRITERIA = (3, 50, 1e-9)      # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS


@dataclass(frozen=True)
class SonarLayout:
    """Sensor positions (x, y) and axis directions ``yaw`` in the robot frame (M at
    the origin, x forward), horizontal half-beam, range limits, and the specular
    cut-off (rad: a surface seen farther off its normal gives no echo; π/2: any)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    half_beam: float
    range_min: float
    range_max: float
    noise_m: float = 0.01
    cutoff: float = math.pi / 2

    def __post_init__(self):
        # the sensor positions as Python floats, for the per-fit plausibility test
        ring = tuple(zip(np.asarray(self.x, float).tolist(), np.asarray(self.y, float).tolist()))
        object.__setattr__(self, "_ring", ring)
        object.__setattr__(self, "_reach", max((math.hypot(x, y) for x, y in ring), default=0.0))

    @functools.cached_property
    def beam_table(self) -> np.ndarray:
        """(8, n): each sensor's x, y, its axis's cosine and sine, and its cone's edges'
        (yaw + half-beam, then yaw − half-beam): the beam model's constants, once per
        layout (the fit and the gates evaluate the same sensors many times a period)."""
        yaw, hb = np.asarray(self.yaw, float), self.half_beam
        return np.array([np.asarray(self.x, float), np.asarray(self.y, float), np.cos(yaw), np.sin(yaw),
                         np.cos(yaw + hb), np.sin(yaw + hb), np.cos(yaw - hb), np.sin(yaw - hb)])

    @classmethod
    def from_frames(cls, frames: np.ndarray, cfg) -> "SonarLayout":
        """From the URDF's sonar frames (base frame, (S, 4, 4)) and the scenario's
        ``sensors.sonar`` (beam, range limits, noise)."""
        F = np.asarray(frames, float)
        return cls(x=F[:, 0, 3].copy(), y=F[:, 1, 3].copy(), yaw=np.arctan2(F[:, 1, 0], F[:, 0, 0]),
                   half_beam=math.radians(cfg.beam_deg) / 2, range_min=cfg.range_min, range_max=cfg.range_max,
                   noise_m=cfg.noise_m, cutoff=math.radians(getattr(cfg, "cutoff_deg", 90.0)))


_MISS_SLOPE = 10.0        # fit surrogate for a cone the circle misses (see _predicted_ranges)


def _beams(layout: SonarLayout, idx: np.ndarray):
    """What ``_predicted_ranges`` needs of the sensors ``idx``: x, y, the axis's
    cosine and sine, and the directions of the cone's two edges (yaw ± half-beam),
    from the layout's table (``SonarLayout.beam_table``), not once per evaluation."""
    return tuple(layout.beam_table[:, idx])


def _predicted_ranges(layout: SonarLayout, idx: np.ndarray, c: np.ndarray, rho, no_echo=None,
                      beams=None) -> np.ndarray:
    """First echo of each sensor's (horizontal) beam on circles (c, rho); c is (2,) or
    (m, 2) with rho (m,), giving (n,) or (m, n). A sensor whose cone misses the circle
    gets ``no_echo``, or for the fit a surrogate continuous with the grazing echo:
    the distance along the cone's edge ray to its closest approach plus
    ``_MISS_SLOPE`` times the miss distance, so an echo the circle does not explain
    pulls it into that cone. (The circle's centre distance less ρ would push it away
    from the cone instead; and with a slope of 1 a circle beside the cone could still
    explain the echo, a false minimum: hence a slope well above 1.) ``beams``: ``_beams(layout,
    idx)``, when the caller evaluates the same sensors many times.

    The centre's bearing ψ off the axis is never computed as an angle: the centre is
    inside the cone when cos ψ ≥ cos(half-beam), and the nearer edge is the one on
    the side of sin ψ (the fit's hot path: no arctan2, cos or sin per evaluation)."""
    c = np.asarray(c, float)
    rho = np.asarray(rho, float)[..., None]
    sx, sy, ca, sa, cp, sp, cm, sm = _beams(layout, idx) if beams is None else beams
    wx, wy = c[..., 0:1] - sx, c[..., 1:2] - sy
    dist = np.hypot(wx, wy)
    left = ca * wy - sa * wx >= 0.0                # ψ ≥ 0: the centre is left of the axis
    inside = ca * wx + sa * wy >= math.cos(layout.half_beam) * dist
    ex, ey = np.where(left, cp, cm), np.where(left, sp, sm)
    along = ex * wx + ey * wy
    perp = np.abs(ex * wy - ey * wx)
    edge_hit = along - np.sqrt(np.maximum(rho * rho - perp * perp, 0.0))
    if no_echo is None:
        return np.where(inside, dist - rho, np.where(perp < rho, edge_hit, along + _MISS_SLOPE * (perp - rho)))
    # the cone's edge ray meets the circle ahead of the sensor: an echo
    return np.where(inside, dist - rho, np.where((perp < rho) & (along > 0), edge_hit, no_echo))


def beam_ranges(layout: SonarLayout, circles) -> np.ndarray:
    """Every sensor's first echo (m; inf: none within range) from circles
    ``(x, y, radius)`` in the robot frame, on the beam model the sonar fit uses."""
    idx = np.arange(len(layout.x))
    C = np.array(circles, float).reshape(-1, 3)
    if not len(C):
        return np.full(len(idx), np.inf)
    r = _predicted_ranges(layout, idx, C[:, :2], C[:, 2], no_echo=np.inf).min(axis=0)     # (circles, sensors)
    return np.where((r >= layout.range_min) & (r < layout.range_max), r, np.inf)
