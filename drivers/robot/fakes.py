"""Stand-ins for the robot's hardware, for testing ``--driver robot`` off the robot:

- ``record_camera_video``: a video file of the target as the robot's camera sees it
  from the scenario's start pose (rendered by the PyBullet backend), and the matching
  calibration file; ``VideoCapture`` plays it as the camera.
- ``FakeNodes``: the motor node and a sonar node on the same bus (vcan0, or the
  in-process virtual bus), each with its own handle, as separate boards would be.
- ``RenderedCamera``: a camera that closes the loop, rendering the scenario's world
  from the pose the fake motor node has driven to.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np


def record_camera_video(sc, path: str | Path, frames: int = 60, fps: float = 30.0,
                        renderer: str = "auto") -> Path:
    """Render the start view once (PyBullet's ``renderer``) and write it ``frames``
    times (MJPG in AVI: every frame decodes to the same image, so runs on it are
    repeatable). Also writes ``<path>.calib.yaml`` with the scenario's intrinsics.
    Returns the video path."""
    import cv2

    import drivers
    from drivers.robot.camera import write_calibration
    from harness.sensors import camera_matrix

    path = Path(path)
    with drivers.create("pybullet", sc, sensors="rendered", renderer=renderer) as d:
        rgb = d.read().image
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    h, w = bgr.shape[:2]
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    if not vw.isOpened():
        raise RuntimeError(f"{tmp}: OpenCV cannot write MJPG video")
    for _ in range(frames):
        vw.write(bgr)
    vw.release()
    tmp.replace(path)
    write_calibration(calibration_path(path), camera_matrix(sc.camera), np.zeros(5), w, h)
    return path


class RenderedCamera:
    """A camera for ``--driver robot`` off the robot that closes the loop: each frame
    is rendered by the PyBullet backend's camera from the pose the fake motor node's
    wheels and pan have reached (its wheel positions integrated from the scenario's
    start, the pan at the node's pan position), so the robot backend drives through
    the scenario's world. Pass it as the ``camera`` driver option, from Python, with
    ``write_scenario_calibration``'s file as ``calibration``. A frame is rendered
    when the loop asks for one (the loop's period, not a camera's 30 Hz)."""

    def __init__(self, sc, motor, renderer: str = "auto"):
        self.sc, self.motor, self.renderer = sc, motor, renderer
        self.spec = f"rendered from the fake motor node's odometry ({sc.name})"
        self.fps, self.cap, self.frames = 1.0 / sc.Ts, None, 0
        self.poses: list[tuple] = []        # each frame's (x, y, θ, pan), in the order rendered
        self._sim = None

    def open(self) -> None:
        import drivers
        from harness import world

        self._sim = drivers.create("pybullet", self.sc, sensors="rendered", renderer=self.renderer).__enter__()
        st = self.sc.start_state()
        self._pose = [st.x, st.y, st.theta]
        self._wheels = None
        self._world = world

    def start(self) -> None:
        pass

    def _odometry(self) -> tuple[float, float, float, float]:
        """The base pose (world) and the pan angle from the node's encoders."""
        from drivers.can.codec import body_velocity

        with self.motor._lock:
            left, right, pan = self.motor.pos
        if self._wheels is not None:
            g = self.sc.robot
            ds, dth = body_velocity(left - self._wheels[0], right - self._wheels[1], g.wheel_radius,
                                    g.wheel_separation)
            mid = self._pose[2] + 0.5 * dth
            self._pose = [self._pose[0] + ds * math.cos(mid), self._pose[1] + ds * math.sin(mid),
                          self._pose[2] + dth]
        self._wheels = (left, right)
        return (*self._pose, pan)

    def latest(self, timeout_s: float) -> tuple[np.ndarray, float]:
        x, y, theta, pan = self._odometry()
        rgb = self._sim.render_at(self._world.RobotState(x, y, theta, pan))
        self.frames += 1
        self.poses.append((x, y, theta, pan))
        return np.ascontiguousarray(rgb), time.monotonic()

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None


def write_scenario_calibration(sc, path: str | Path) -> Path:
    """The scenario's intrinsics (no distortion) as the robot backend's calibration file."""
    from drivers.robot.camera import write_calibration
    from harness.sensors import camera_matrix

    write_calibration(path, camera_matrix(sc.camera), np.zeros(5), sc.camera.width, sc.camera.height)
    return Path(path)


def start_frame_circles(sc) -> list[tuple[float, float, float]]:
    """The scenario's cylinders in the robot frame of its start (the fake sonar board's
    world, which it keeps fixed by the wheels' odometry)."""
    st = sc.start_state()
    c, s = math.cos(st.theta), math.sin(st.theta)
    return [(c * (o.x - st.x) + s * (o.y - st.y), -s * (o.x - st.x) + c * (o.y - st.y), o.radius)
            for o in sc.obstacles]


def calibration_path(video: str | Path) -> Path:
    video = Path(video)
    return video.with_name(video.name + ".calib.yaml")


class FakeNodes:
    """Motor node + sonar node threads on ``channel``; a context manager."""

    def __init__(self, channel: str, interface: str, urdf: str, circles=(), sonar: bool = True):
        self.channel, self.interface = channel, interface
        self.urdf, self.circles, self.sonar = urdf, circles, sonar
        self.buses = []
        self.threads = []
        self.stop = threading.Event()

    def __enter__(self) -> "FakeNodes":
        import can

        from drivers.can.motor_node import MotorNode
        from drivers.can.sonar_node import SonarNode
        from drivers.geometric import ring_height
        from harness.sensors import SonarLayout
        from harness.scenario import SonarCfg
        from harness.urdf import load_robot_description

        def bus():
            b = can.Bus(channel=self.channel, interface=self.interface)
            self.buses.append(b)
            return b

        self.motor = MotorNode(bus())
        runners = [self.motor.run]
        if self.sonar:
            desc = load_robot_description(self.urdf)
            cfg = SonarCfg()                # the ring's defaults (harness.scenario.SonarCfg's sources)
            layout = SonarLayout.from_frames(desc.sonar_frames, cfg)
            self.sonar_node = SonarNode(bus(), layout, self.circles,
                                        wheels=(desc.wheel_radius, desc.wheel_separation), beam=cfg.beam,
                                        z=ring_height(desc))
            runners.append(self.sonar_node.run)
        for run in runners:
            t = threading.Thread(target=run, args=(self.stop,), daemon=True, name="fake-node")
            t.start()
            self.threads.append(t)
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=1.0)
        for b in self.buses:
            b.shutdown()
