"""The physical robot (``--driver robot``), run on its embedded PC.

- Motors: the command frames of ``configs/robot.dbc`` on a python-can bus (can0 on
  SocketCAN by default), on the fixed schedule of ``drivers.can.link``; odometry l
  and the pan angle θ_pl − θ from the motor controllers' encoder feedback frames.
- Sonar: the 16 ranges of the SonarRanges frames; the loop's perception fits the
  obstacle model (section III-C) on the URDF's sonar layout.
- Camera: OpenCV ``VideoCapture`` (device, path or URL), intrinsics and distortion
  from an OpenCV calibration file, which is the camera's single source of truth:
  the run's intrinsics (and so s*) come from it, not from the scenario.

The camera gives no depth: with ``occluders: sonar`` (``--control occluders=sonar``,
as the robot's service runs it) the occluder's borders of eq. 8–13 come from the
sonar ring's tracked obstacles projected into the image
(``harness.perception.sonar_occluder``) and occlusion avoidance runs; with
``occluders: depth`` there are none and it stays inactive. Tested here against fakes (a recorded
video file as the camera, a motor node and a sonar node on vcan or the virtual
bus): see ``drivers/robot/fakes.py``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from drivers.base import Command, Driver, GroundTruth, Observation, Option
from drivers.can.codec import body_velocity
from drivers.can.diagnostics import bus_findings
from drivers.can.link import CAN_OPTIONS, CanLink
from drivers.errors import DriverConfigurationError, DriverTimeoutError
from drivers.robot.camera import CameraStream, load_calibration
from harness import resources
from harness.sensors import Intrinsics
from harness.sensors import SonarLayout
from harness.urdf import load_robot_description

DEFAULT_CALIBRATION = resources.path("configs/camera.yaml")
OPTIONS = {"channel", "interface", "bitrate", "camera", "calibration", "log", "lead_ms", "feedback_timeout_s",
           "camera_timeout_s", "sonar", "sonar_timeout_s"}


class RobotDriver(Driver):
    name = "robot"
    simulated = False
    seeded = False                     # physical sensors: nothing for a seed to draw
    known_options = frozenset(OPTIONS)
    cli_options = CAN_OPTIONS + (
        Option("--camera", "camera", "OpenCV VideoCapture source: device index, /dev/videoN, URL or video file "
               "(default 0)"),
        Option("--calibration", "calibration", "OpenCV camera calibration file (default configs/camera.yaml)"),
        Option("--no-sonar", "sonar", "run without the ultrasonic ring's frames", store=False),
        Option("--sensor-timeout-ms", "camera_timeout_s", "the oldest camera frame or sonar reading a period "
               "accepts (default 500)", type=float, minimum=0.0,
               to_options=lambda ms: {"camera_timeout_s": ms / 1e3, "sonar_timeout_s": ms / 1e3}),
    )
    output_files = {"log": "can.log"}
    findings = staticmethod(bus_findings)       # the bus's troubles, from the summary's can section

    def __init__(self, scenario, **options):
        super().__init__(scenario, **options)
        self.link = None
        self.camera = None

    @classmethod
    def scenario_for(cls, sc, **options):
        """The scenario with its camera section replaced by the calibration's
        intrinsics (s* follows from them)."""

        cal = load_calibration(options.get("calibration") or DEFAULT_CALIBRATION)
        return replace(sc, camera=Intrinsics(cal.fx, cal.fy, cal.cx, cal.cy, cal.width, cal.height))

    # -- lifecycle ---------------------------------------------------------------
    def _on_configure(self) -> None:
        o, sc = self.options, self.scenario
        self.cal = load_calibration(o.get("calibration") or DEFAULT_CALIBRATION)
        cam = sc.camera
        mine = (self.cal.fx, self.cal.fy, self.cal.cx, self.cal.cy, self.cal.width, self.cal.height)
        theirs = (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
        if not np.allclose(mine, theirs, rtol=0, atol=1e-6):
            raise DriverConfigurationError(
                f"{self.cal.path}: the calibration (fx, fy, cx, cy, width, height) = {mine} differs from the "
                f"scenario's camera {theirs}; build the scenario with RobotDriver.scenario_for (harness run does)")
        if not sc.robot.urdf:
            raise DriverConfigurationError(f"{sc.path}: robot.urdf: the robot backend needs the URDF (sonar frames)")
        desc = load_robot_description(sc.robot.urdf)
        self.use_sonar = bool(o.get("sonar", True))
        self.sonar_layout = SonarLayout.from_frames(desc.sonar_frames, sc.sensors.sonar) \
            if self.use_sonar and len(desc.sonar_frames) else None
        if self.use_sonar and self.sonar_layout is None:
            raise DriverConfigurationError(f"{sc.robot.urdf}: no sonar_<i> frames (run with sonar: false)")
        if self.sonar_layout is not None and len(self.sonar_layout.x) != 16:
            raise DriverConfigurationError(f"{sc.robot.urdf}: {len(self.sonar_layout.x)} sonar frames, the "
                                           "SonarRanges frames carry 16")
        self.distortion = self.cal.dist
        self.r, self.s = sc.robot.wheel_radius, sc.robot.wheel_separation
        self.camera_timeout = float(o.get("camera_timeout_s", 0.5))
        self.sonar_timeout = float(o.get("sonar_timeout_s", 0.5))
        if not (self.camera_timeout > 0 and self.sonar_timeout > 0):
            raise DriverConfigurationError(f"robot: the sensor timeouts must be > 0, got camera "
                                           f"{self.camera_timeout} s, sonar {self.sonar_timeout} s")
        cam = o.get("camera", 0)
        # a stand-in with CameraStream's interface (open, start, latest, close), from
        # Python only: drivers.robot.fakes.RenderedCamera
        self.camera = cam if hasattr(cam, "latest") else CameraStream(cam, self.cal.width, self.cal.height)
        self.camera.open()
        self.link = CanLink("robot", sc, o.get("channel", "can0"), o.get("interface"),
                            o.get("bitrate"), o.get("log"), float(o.get("lead_ms", 30.0)),
                            float(o.get("feedback_timeout_s", 0.6)))
        self.link.open()

    def _on_activate(self) -> None:
        self.camera.start()
        self.camera.latest(max(self.camera_timeout, 2.0))   # the first frame, or a clear error
        self.pos0 = self.link.start()
        if self.use_sonar:
            deadline = time.monotonic() + 2.0
            while self.link.feedback.sonar_snapshot()[1] is None:
                if time.monotonic() > deadline:
                    raise DriverTimeoutError(f"robot: no SonarRanges frames on {self.link.channel_name} within "
                                             "2 s (is the sonar board powered? run with sonar: false without one)")
                time.sleep(0.01)

    def _on_deactivate(self) -> None:
        self.link.stop_motors()

    def _on_close(self) -> None:
        if self.link is not None:
            self.link.close()
        if self.camera is not None:
            self.camera.close()

    # -- I/O ----------------------------------------------------------------------
    def _read(self) -> Observation:
        pos = self.link.positions()
        image, _ = self.camera.latest(self.camera_timeout)
        now = time.monotonic()
        sonar = None
        if self.use_sonar:
            sonar, t_s = self.link.feedback.sonar_snapshot()
            if t_s is None or now - t_s > self.sonar_timeout:
                raise DriverTimeoutError(f"robot: no SonarRanges frames on {self.link.channel_name} for "
                                         f"{now - (t_s or self.link.t0):.2f} s")
        l, heading = body_velocity(pos[0] - self.pos0[0], pos[1] - self.pos0[1], self.r, self.s)
        # the pan controller's encoder is absolute: zero with the camera straight ahead
        return Observation(now - self.link.t0, float(pos[2]), l, image=image, sonar=sonar, heading=heading)

    def _write(self, cmd: Command) -> Command:
        return self.link.command(cmd)

    def ground_truth(self) -> GroundTruth | None:
        return None                              # the physical robot: no simulator truth

    def info(self) -> dict:
        cam = self.camera
        occ = "occluders from the sonar" if self.use_sonar and self.scenario.control.occluders == "sonar" \
            else "no depth: no occluder borders"
        return {"plant": "the physical robot over CAN", **(self.link.info() if self.link else {}),
                "camera": str(cam.spec) if cam else None,
                "camera_fps": round(cam.fps, 3) if cam and cam.cap is not None else None,
                "calibration": self.cal.path, "distortion": [float(v) for v in self.cal.dist],
                "sensors": f"camera ({occ}), sonar ring" if self.use_sonar else f"camera ({occ})"}

    def report(self) -> dict:
        if self.link is None:
            return {}
        out = self.link.summary_sections()
        if self.camera is not None:
            out["can"]["camera_frames"] = self.camera.frames
        return out
