"""The pipeline the loop runs on each observation: detectors where the backend gave
raw sensor data, pass-through where it gave exact (geometric) data, and the
paper's normalized (X, Y) for the controller."""

from __future__ import annotations

import collections
import itertools
import math
import time
from typing import NamedTuple

import numpy as np

from harness.control import ControlInput, Intrinsics, ObstacleModel, Occluder
from harness.messages import Observation, OccluderPx, TargetFeatures
from harness.perception.echoes import EchoMemory
from harness.perception.occluder import depths_at, occluder_from_depth, target_depth_from_image
from harness.perception.sonar_occluder import SonarOccluder
from harness.perception.target import TargetDetector
from harness.perception.tracker import ObstacleTracker, layout_at
from harness.perception.sonar_objects import SonarEstimate
from harness.sensors import SonarLayout


# observations whose odometry places the sonar's readings: a ring cycle of up to
# this many periods (np.interp holds the oldest's for anything older; the longest
# cycle a family draws, 8 groups × 60 ms, is 4 periods)
ODOMETRY_KEPT = 64


class Percept(NamedTuple):
    """What perception gives for one observation, beside the driver's own: the
    target's points, the occluder and the obstacle models, derived by the detectors
    from raw sensor data or passed through where the backend gave them exactly.
    ``sonar``: the ring's fit in detail where one ran (for drawing and diagnosis)."""

    features: TargetFeatures | None = None
    occluder: OccluderPx | None = None
    obstacle: ObstacleModel | None = None
    obstacles: tuple = ()                    # every obstacle's model, closest first
    sonar: SonarEstimate | None = None
    echoes: np.ndarray | None = None         # (N, 2) the ring's confirmed echoes as points (``EchoMemory``)


def passed_through(obs: Observation) -> Percept:
    """The percept of an observation whose backend measured everything exactly."""
    return Percept(obs.features, obs.occluder, obs.obstacle, tuple(obs.obstacles))


def control_input(obs: Observation, seen: Percept, intr: Intrinsics) -> ControlInput:
    """Pixels → the paper's (X, Y): X = (v − cy)/fy (down), Y = (cx − u)/fx (left)."""
    if seen.features is None:
        nan = np.full(4, np.nan)
        X, Y, z = nan, nan, nan
    else:
        px = seen.features.points_px
        X, Y = intr.to_normalized(px[:, 0], px[:, 1])
        z = np.asarray(seen.features.depths, float)
    occ = None
    if seen.occluder is not None:
        o = seen.occluder
        occ = Occluder(Y_minus=(intr.cx - o.u_right) / intr.fx, Y_plus=(intr.cx - o.u_left) / intr.fx,
                       z_minus=o.z_right, z_plus=o.z_left)
    return ControlInput(obs.t, X, Y, z, obs.phi, obs.l, occ, seen.obstacle, seen.obstacles,
                        obs.heading if obs.heading is not None else math.nan, echoes=seen.echoes)


def perceive(obs: Observation, intr: Intrinsics) -> ControlInput:
    """The controller's input from an observation with exact (geometric) sensors."""
    return control_input(obs, passed_through(obs), intr)


class Perception:
    """Runs on each observation: detectors where the backend gave raw sensor data,
    pass-through where it gave exact (geometric) data. Stage times go to ``stages``.

    ``occluders`` (controller.yaml): ``depth``, the occluder from the depth image
    (or the backend's exact one); ``sonar``, from the sonar ring's tracked obstacles
    projected into the image through the camera's pose on the base ``camera_pose``
    (D_x, a, b), never from the depth image nor the backend (none without the ring's ranges)."""

    def __init__(self, intr: Intrinsics, target_size: float | None = None, camera_height: float | None = None,
                 sonar_layout: SonarLayout | None = None, stages=None, distortion=None, track_within: float = 0.70,
                 occluders: str = "depth", camera_pose: tuple | None = None, echoes_within: float | None = None):
        self.intr = intr
        # the clutter barrier's echo points: None, none kept (the barrier is off)
        self.echoes = EchoMemory(within=echoes_within) if echoes_within is not None and sonar_layout is not None \
            else None
        self.sonar_occluder = None
        if occluders == "sonar" and sonar_layout is not None:
            self.sonar_occluder = SonarOccluder(sonar_layout, intr, *camera_pose, camera_height)
        self.occluders = occluders
        self.detector = TargetDetector(intr, target_size, distortion=distortion) if target_size is not None else None
        self.camera_height = camera_height
        self.sonar_layout = sonar_layout
        self.tracker = ObstacleTracker(sonar_layout, within=track_within) if sonar_layout is not None else None
        self.stages = stages
        self._odometry = collections.deque(maxlen=ODOMETRY_KEPT)     # (t, l, heading) of recent observations
        cv_error = (self.detector.cv2.error,) if self.detector is not None else ()
        self._faults = (ArithmeticError, np.linalg.LinAlgError, ValueError) + cv_error

    @staticmethod
    def load_libraries() -> None:
        """Import what the detector needs (OpenCV, the board), which a run does before
        its driver opens a bus (``harness.run``)."""
        import cv2  # noqa: F401

        from harness import board  # noqa: F401

    @classmethod
    def for_run(cls, sc, driver, stages=None) -> "Perception":
        return cls(sc.camera, sc.target.size, sc.robot.camera_height,
                   getattr(driver, "sonar_layout", None), stages, getattr(driver, "distortion", None),
                   sc.control.d_plus,      # every obstacle the clutter barrier may need: those within d+
                   sc.control.occluders, (sc.robot.Dx, sc.robot.a, sc.robot.b),
                   sc.control.d_plus if sc.control.clutter == "barrier" else None)

    def _fired_from(self, obs: Observation) -> SonarLayout | None:
        """Where each sonar reading was taken from, in the robot frame of now, when
        they carry their firing times: the odometry at each time, interpolated between
        the observations' (the base moves little within a period, on an arc), carried
        to now (``layout_at``). None when every reading is of now."""
        hist = self._odometry
        if obs.heading is None:
            hist.clear()
            return None
        hist.append((obs.t, obs.l, obs.heading))
        if obs.sonar_t is None:
            return None
        stamps = np.where(np.isfinite(obs.sonar_t), obs.sonar_t, obs.t)
        if np.all(stamps >= obs.t):
            return None
        # the history from the last observation at or before the oldest stamp (the rest
        # of it np.interp would not read)
        first = float(stamps.min())
        k = len(hist) - 1
        while k > 0 and hist[k][0] > first:
            k -= 1
        t, l, h = (np.array(col, float) for col in zip(*itertools.islice(hist, k, None)))
        return layout_at(self.sonar_layout, np.interp(stamps, t, l), np.interp(stamps, t, h), obs.l, obs.heading)

    def _t(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        if self.stages is not None:
            self.stages.add(name, t1 - t0)
        return t1

    def __call__(self, obs: Observation) -> tuple[Percept, ControlInput]:
        """What the detectors found, and the controller's input. A detector's fault
        (OpenCV, linear algebra, arithmetic) is contained as the controller's numerical
        faults are: the period's input carries it, the robot stops for that period, and
        the run goes on."""
        try:
            seen = self._perceive(obs)
        except self._faults as exc:
            nan = np.full(4, np.nan)
            return passed_through(obs), ControlInput(obs.t, nan, nan, nan, obs.phi, obs.l,
                                           heading=obs.heading if obs.heading is not None else math.nan,
                                           fault=f"perception fault: {type(exc).__name__}: {exc}")
        return seen, control_input(obs, seen, self.intr)

    def _perceive(self, obs: Observation) -> Percept:
        by_sonar = self.occluders == "sonar"
        features, occluder = obs.features, None if by_sonar else obs.occluder
        obstacle, obstacles, sonar, echoes = obs.obstacle, tuple(obs.obstacles), None, None
        t0 = time.perf_counter()
        if obs.image is not None and features is None and self.detector is not None:
            features = self.detector.detect(obs.image)
            t0 = self._t("detect_pnp", t0)
            if features is not None and obs.depth_image is not None and self.camera_height is not None \
                    and not by_sonar:
                z_t = target_depth_from_image(obs.depth_image, features.points_px)
                if not math.isfinite(z_t):
                    z_t = float(np.nanmin(features.depths))     # a detection has a finite depth
                occluder = occluder_from_depth(obs.depth_image, self.intr, features.points_px, z_t,
                                               self.camera_height,
                                               point_depths=depths_at(obs.depth_image, features.points_px))
            t0 = self._t("occluder", t0)
        fired = self._fired_from(obs) if obs.sonar is not None and self.sonar_layout is not None else None
        if obs.sonar is not None and obstacle is None and self.sonar_layout is not None:
            sonar = self.tracker(obs.sonar, obs.l, obs.heading, fired, obs.sonar_t)
            obstacle, obstacles = sonar.model, tuple(sonar.models)
            if self.echoes is not None and self.tracker.confirmed is not None:
                echoes = self.echoes(self.tracker.confirmed, fired if fired is not None else self.sonar_layout,
                                     self.sonar_layout, obs.l, obs.heading)
            t0 = self._t("sonar_fit", t0)
        if self.sonar_occluder is not None and obs.sonar is not None:
            occluder = self.sonar_occluder(obs.sonar, obs.l, obs.heading, obs.phi, features, fired, obs.sonar_t)
            self._t("occluder", t0)
        return Percept(features, occluder, obstacle, obstacles, sonar, echoes)
