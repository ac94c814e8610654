"""Stand-ins for the robot's hardware, for testing ``--driver robot`` off the robot:

- ``record_camera_video``: a video file of the target as the robot's camera sees it
  from the scenario's start pose (rendered by the PyBullet backend), and the matching
  calibration file; ``VideoCapture`` plays it as the camera.
- ``FakeNodes``: the motor node and a sonar node on the same bus (vcan0, or the
  in-process virtual bus), each with its own handle, as separate boards would be.
"""

from __future__ import annotations

import threading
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
            layout = SonarLayout.from_frames(desc.sonar_frames, SonarCfg())
            self.sonar_node = SonarNode(bus(), layout, self.circles,
                                        wheels=(desc.wheel_radius, desc.wheel_separation))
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
