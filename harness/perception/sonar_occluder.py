"""The occluding object's borders Y_obs−, Y_obs+ and depths (section III-B) from the
sonar ring, for a camera without depth: the paper's occluder is usually an obstacle
the sonar sees. Each tracked obstacle's circle (``ObstacleTracker``, robot frame) is
a vertical cylinder whose silhouette (its tangent lines from the optical centre C,
``world.silhouette``) is taken with the camera's pose on the base (eq. 2: D_x, a, b,
the camera's height, the pan angle φ); the occluder is chosen by
``world.nearest_silhouette``'s rule without the features' depths: a circle behind
the board is told by ``seen_over`` and ``_targets_own`` instead. Pure numpy."""

from __future__ import annotations

import math

import numpy as np

from harness import world
from harness.messages import OccluderPx, TargetFeatures
from harness.perception.tracker import ObstacleTracker
from harness.sensors import Intrinsics, SonarLayout

#: m: a circle whose surface comes this close to a target point is the target's own
#: (its board, its post), not an occluder: occluder_from_depth's depth margin
TARGET_MARGIN = world.OCCLUDER_MARGIN
#: px: how far inside a circle's silhouette a target point seen marks the circle as
#: seen over (``seen_over``): a few pixels of the silhouette's error
SEEN_OVER_PX = 5.0
#: m: a track is kept while the odometry's position error since its last fit stays
#: below it (ObstacleTracker.retain_sigma): about 2 m of travel at 5 % of the distance
RETAIN_SIGMA = 0.10


def camera_in_robot(Dx: float, a: float, b: float, height: float, phi: float):
    """(C, R) of the camera in the robot frame (M at the origin, x forward, y left):
    ``world.camera_pose`` of the base at the origin, heading 0, pan φ."""
    return world.camera_pose(world.RobotState(0.0, 0.0, 0.0, phi), Dx, a, b, height)


def occluder_px(sil: world.Silhouette, intr: Intrinsics) -> OccluderPx:
    """A silhouette's borders as pixel columns (Y = (cx − u)/fx: Y+ is the left border)."""
    return OccluderPx(intr.cx - intr.fx * sil.Y_plus, intr.cx - intr.fx * sil.Y_minus, sil.z_plus, sil.z_minus)


def occluder_from_circles(circles, C: np.ndarray, R: np.ndarray, intr: Intrinsics,
                          features: TargetFeatures) -> OccluderPx | None:
    """The occluder among ``circles`` (cx, cy, ρ) in the frame of (C, R): nearer than the
    target (the nearest of the features' depths) and closest in the image to the
    features found (``world.nearest_silhouette``'s rule, without the backdrop test). The ring also echoes the
    target's board and post: a circle within ``TARGET_MARGIN`` of a target point
    (placed from its ordinate and depth) is the target's own. The sonar does not
    give an obstacle's height: each circle is a cylinder reaching above the line of
    sight. None without a feature found."""
    px = np.asarray(features.points_px, float)
    z = np.asarray(features.depths, float)
    found = np.isfinite(px).all(axis=1) & np.isfinite(z)
    if not found.any() or not circles:
        return None
    Y, z = (intr.cx - px[found, 0]) / intr.fx, z[found]
    cyls = [world.Cylinder(cx, cy, rho, math.inf) for cx, cy, rho in circles
            if not _targets_own(Y, z, C, R, cx, cy, rho)]
    sil = world.nearest_silhouette(Y, float(z.min()), C, R, cyls, intr)
    return None if sil is None else occluder_px(sil, intr)


def _targets_own(Y: np.ndarray, z: np.ndarray, C: np.ndarray, R: np.ndarray, cx: float, cy: float,
                 rho: float) -> bool:
    """Whether the circle lies within ``TARGET_MARGIN`` of a target point (placed on the
    floor plane from its ordinate Y and depth z: C + z z_C + Y z y_C)."""
    tx = C[0] + z * R[2, 0] + Y * z * R[1, 0]
    ty = C[1] + z * R[2, 1] + Y * z * R[1, 1]
    return float(np.min(np.hypot(tx - cx, ty - cy))) - rho <= TARGET_MARGIN


def seen_over(circle, C: np.ndarray, R: np.ndarray, intr: Intrinsics, features: TargetFeatures,
              margin_px: float = SEEN_OVER_PX) -> bool:
    """Whether the camera sees the target through the circle's silhouette: every
    point found more than ``margin_px`` inside its borders and farther than the circle
    (a circle a few tens of pixels off a tall occluder beside the target, as the
    tracked ones are, seldom covers all of them).
    Were the obstacle as tall as the line of sight, that point would be hidden; the
    sonar gives no height, so this is how a low obstacle (or a circle the fit put
    where nothing stands) shows itself."""
    px = np.asarray(features.points_px, float)
    z = np.asarray(features.depths, float)
    found = np.isfinite(px).all(axis=1) & np.isfinite(z)
    if not found.any():
        return False
    cx, cy, rho = circle
    sil = world.silhouette(C, R, world.Cylinder(cx, cy, rho, math.inf), 0, intr.Y_min, intr.Y_max)
    if sil is None:
        return False
    u = px[found, 0]
    lo, hi = intr.cx - intr.fx * sil.Y_plus + margin_px, intr.cx - intr.fx * sil.Y_minus - margin_px
    return bool(np.all((u > lo) & (u < hi) & (z[found] > sil.range)))


def _axes_chord(layout: SonarLayout) -> float:
    """The distance, per metre of range, between adjacent sensors' axes at their widest."""
    yaw = np.sort(np.asarray(layout.yaw, float))
    gaps = np.diff(np.concatenate([yaw, yaw[:1] + 2 * math.pi]))
    return 2.0 * math.sin(0.5 * float(gaps.max()))


class SonarOccluder:
    """Each period: the ring's ranges into an obstacle tracker of its own, fitting out
    to the ring's range (occluders lie farther than the obstacles the avoidance
    tracks, which are fitted within ``ObstacleTracker.FIT_WITHIN``), joining
    adjacent echoes as far apart as the axes diverge (beyond about 0.9 m one
    cylinder in two beams gives echoes farther apart than ``join_gap``), and retaining
    tracks the odometry can still carry (``RETAIN_SIGMA``); then its circles'
    occluder. Flat objects (walls, a fit beyond ``max_radius``) have no circle, so
    they are no occluder here. A track the camera has once seen the target through
    (``seen_over``: a low obstacle, or a misplaced circle) is no occluder from then on.
    Without the odometry's heading nothing is tracked."""

    def __init__(self, layout: SonarLayout, intr: Intrinsics, Dx: float, a: float, b: float, camera_height: float,
                 retain_sigma: float = RETAIN_SIGMA):
        self.tracker = ObstacleTracker(layout, within=layout.range_max, fit_within=layout.range_max,
                                       retain_sigma=retain_sigma, join_spread=_axes_chord(layout))
        self.intr = intr
        self.pose = (Dx, a, b, camera_height)
        self.low: set[int] = set()      # the tracks the camera has seen the target over (``seen_over``)

    def __call__(self, ranges: np.ndarray, l: float, heading: float | None, phi: float,
                 features: TargetFeatures | None, layout: SonarLayout | None = None,
                 stamps: np.ndarray | None = None) -> OccluderPx | None:
        """Updates the tracks (every period, with or without features), then the
        occluder. ``layout``, ``stamps``: where and when each reading was taken
        (``ObstacleTracker``)."""
        self.tracker(ranges, l, heading, layout, stamps)
        if heading is None or features is None:
            return None
        C, R = camera_in_robot(*self.pose, phi)
        circles = self.tracker.identified_circles(float(l), float(heading))
        self.low |= {k for k, c in circles if k not in self.low and seen_over(c, C, R, self.intr, features)}
        return occluder_from_circles([c for k, c in circles if k not in self.low], C, R, self.intr, features)
