"""Kinematic backend: exact eq. 1 kinematics and exact pinhole sensors, pure numpy.

It is the reference every other backend is compared with: features are the
projections of the 4 target points (hidden, as the rendered detector loses them,
while any part of the point's marker is occluded or outside the image),
the occluder is the exact silhouette of the closest cylinder or box in front of
the target, and the obstacles are heard by the ultrasonic ring (harness.sonar_ring:
its readings go through the sonar fit and tracker, as the robot's do), or with
``sensors.sonar.model: exact`` handed over as the exact (d_av, normal, radius) of
each one. Clearance and collision are measured from the URDF's collision geometry,
as PyBullet measures them. Optional Gaussian pixel noise comes from the scenario's seed.
"""

from __future__ import annotations

import numpy as np

from drivers.base import SENSORS_OPTION, Command, Driver, GroundTruth, Observation
from drivers.errors import DriverConfigurationError
from drivers.geometric import exact_obstacles, exact_sensors, ring_info, simulated_ring
from harness import board, world
from harness.scenario import min_target_height
from harness.urdf import load_robot_description, robot_footprint


class KinematicDriver(Driver):
    name = "kinematic"
    simulated = True
    known_options = frozenset({"sensors"})
    cli_options = (SENSORS_OPTION,)
    sensor_modes = ("geometric",)

    def _on_configure(self) -> None:
        sc = self.scenario
        try:
            self.intr = sc.camera
            self.geom = sc.geometry
        except Exception as exc:   # a scenario object that bypassed the loader
            raise DriverConfigurationError(f"kinematic: bad scenario: {exc}") from exc
        if self.options.get("sensors", "geometric") != "geometric":
            raise DriverConfigurationError("kinematic: sensors rendered: the kinematic backend has no renderer "
                                           "(use geometric, or --driver pybullet)")
        if sc.sensors.mode == "rendered" and "sensors" not in self.options:
            raise DriverConfigurationError(f"{sc.path}: sensors.mode: the kinematic backend has no renderer "
                                           "(use geometric, or --driver pybullet)")
        self.cyl = sc.cylinders
        self.boxes = sc.boxes_world
        self.points = sc.points
        # a point is seen only with its whole marker in view and unhidden, as the
        # rendered detector sees it (the same definition on every backend)
        t = sc.target
        self.markers = board.markers(t.position, t.yaw, t.size)
        self.min_height = min_target_height(sc)
        # a sight line is nowhere below its lower end (the camera, or a marker's lowest
        # edge): a lower cylinder or box hides nothing, and is left out of the test
        low = min(sc.robot.camera_height, float(self.markers.corners[..., 2].min()))
        self.table = world.cylinder_table([c for c in self.cyl if c.height >= low])
        self.box_table = world.box_table([b for b in self.boxes if b.height >= low])
        self.footprint = robot_footprint(sc.robot)
        self.noise = float(sc.sensors.pixel_noise_px)
        self.ring = self.sonar_layout = None
        if sc.sensors.sonar.model == "ring":
            if not sc.robot.urdf:
                raise DriverConfigurationError(f"{sc.path}: sensors.sonar.model: the ring needs the sonar frames "
                                               "of robot.urdf (give the URDF, or model: exact)")
            self.ring, self.sonar_layout = simulated_ring(sc, load_robot_description(sc.robot.urdf))
        self._reset()

    def _reset(self) -> None:
        self.rng = np.random.default_rng(self.scenario.seed)
        self.st = self.scenario.start_state()
        self.t = 0.0
        self.cmd = Command.zero()
        self._view_cache = None
        if self.ring is not None:
            self.ring.start(self.st.x, self.st.y, self.st.theta)

    def _on_activate(self) -> None:
        self._reset()

    def _view(self):
        """Camera pose and exact view of the current state, computed once per state
        (``read`` and ``ground_truth`` of one period share it)."""
        if self._view_cache is None or self._view_cache[0] is not self.st:
            r = self.scenario.robot
            C, R = world.camera_pose(self.st, self.geom.Dx, self.geom.a, self.geom.b, r.camera_height)
            self._view_cache = (self.st, C, R, world.observe_target(self.points, C, R, self.table, self.intr,
                                                                  self.markers, self.box_table))
        return self._view_cache[1:]

    def _read(self) -> Observation:
        C, R, view = self._view()
        feats, occ, obstacle = exact_sensors(self.intr, self.cyl, self.st, C, R, view, self.rng, self.noise,
                                             self.min_height, self.boxes)
        heading = self.st.theta - self.scenario.start.theta
        if self.ring is not None:
            ranges, stamps = self.ring.reading()
            return Observation(self.t, self.st.phi, self.st.l, feats, occ, sonar=ranges, sonar_t=stamps,
                               heading=heading)
        return Observation(self.t, self.st.phi, self.st.l, feats, occ, obstacle, heading=heading,
                           obstacles=exact_obstacles(self.st, self.cyl, self.scenario.control.d_plus, self.boxes))

    def _write(self, cmd: Command) -> None:
        self.cmd = cmd

    def _advance(self, dt: float) -> None:
        c = self.cmd
        if self.ring is not None:       # each group fires from the pose of its own time
            firings = []
            for n, tau in self.ring.due(self.t + dt):
                at = world.integrate(self.st, c.v, c.omega, c.varpi, tau - self.t)
                firings.append((n, at.x, at.y, at.theta))
            self.ring.fire_all(firings)
        self.st = world.integrate(self.st, c.v, c.omega, c.varpi, dt)
        self.t += dt

    def plant_state(self) -> world.RobotState:
        """The plant's true pose (x, y, θ, φ) now: ground truth's pose alone."""
        return self.st

    def ground_truth(self) -> GroundTruth:
        _, _, view = self._view()
        clearance = world.footprint_clearance(self.st, self.cyl, self.footprint, self.boxes)
        return GroundTruth(self.st.x, self.st.y, self.st.theta, self.st.theta_pl, clearance, clearance < 0,
                           int(np.count_nonzero(view.occluded & view.in_image)),
                           int(np.count_nonzero(~view.in_image)), world.columns(view.u, view.v))

    def info(self) -> dict:
        out = {"plant": "exact unicycle + pan kinematics (eq. 1)", "sensors": "exact geometric"}
        if getattr(self, "ring", None) is not None:       # configured
            out["sonar"] = ring_info(self.scenario.sensors.sonar, len(self.sonar_layout.x))
        return out
