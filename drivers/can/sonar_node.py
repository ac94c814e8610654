"""A stand-in for the robot's ultrasonic board (``harness sonar-node``): the 16
ranges of fixed obstacles on the URDF's sonar ring, as the four SonarRanges frames
of ``configs/robot.dbc``, with counters and CRCs, at a fixed rate. It is the sonar
half of the ``robot`` backend's test fakes.

The obstacles are circles given in the robot frame at the start. Given the wheel
geometry, the node follows the motor node's WheelPositionFeedback frames on the same
bus (wheel odometry), so the circles stay fixed in the world as the robot drives, as
real obstacles do; without it they stay fixed in the robot frame. ``truth`` records
the exact d_av of every period it sent (monotonic time, m)."""

from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np

from drivers.can import e2e
from drivers.can.codec import SONAR, SONAR_NO_ECHO, WHEEL_POSITION, Codec, FrameError, body_velocity
from drivers.can.sender import is_socketcan


class SonarNode:
    def __init__(self, bus, layout, circles=(), period_s: float = 0.1, codec: Codec | None = None,
                 wheels: tuple[float, float] | None = None, beam=None, z: float = 0.0):
        """``wheels``: (radius, separation) to keep the circles fixed in the world by
        wheel odometry; None keeps them fixed in the robot frame. ``beam``
        (``harness.sonar_ring.Beam``), with the sensors at height ``z``: each range by
        the ring's rules (the nearest point in the cone facing the sensor within the
        cut-off, the blanking range); None: the sonar fit's own beam model, at any
        incidence (``harness.sensors.beam_ranges``)."""
        self.bus = bus
        self.beam, self.z = beam, float(z)
        self.codec = codec or Codec()
        self.period = period_s
        self.layout = layout
        self.circles = [tuple(map(float, c)) for c in circles]
        self.wheels = wheels
        self.pose = np.zeros(3)                 # (x, y, θ) of the robot in its start frame
        self._wheel_pos: tuple[float, float] | None = None
        self.truth: list[tuple[float, float]] = []
        self.counters = {fid: 0 for fid in SONAR}
        self.frames = 0
        self.errors = 0
        self.ranges = self._ranges(self.local_circles())
        if wheels is not None and is_socketcan(bus):
            # in the kernel: the socket then queues only these frames, not the whole bus
            # (~330 frames/s). Not on other interfaces: python-can filters there inside
            # recv, and recv(timeout=0) returns None at the first frame that does not match.
            bus.set_filters([{"can_id": WHEEL_POSITION, "can_mask": 0x7FF, "extended": False}])

    def local_circles(self) -> list[tuple[float, float, float]]:
        """The circles in the current robot frame."""
        x, y, th = self.pose
        c, s = math.cos(th), math.sin(th)
        return [(c * (cx - x) + s * (cy - y), -s * (cx - x) + c * (cy - y), rho) for cx, cy, rho in self.circles]

    def _ranges(self, local) -> np.ndarray:
        if self.beam is None:
            from harness.sensors import beam_ranges

            r = beam_ranges(self.layout, local)
        else:
            from harness.sonar_ring import Circle, ring_ranges

            lay = self.layout
            r = ring_ranges(lay.x, lay.y, lay.yaw, self.z, self.beam, [Circle(cx, cy, rho) for cx, cy, rho in local])
        return np.where(np.isfinite(r), np.minimum(r, SONAR_NO_ECHO - 0.001), SONAR_NO_ECHO)

    def on_wheel_positions(self, left: float, right: float) -> None:
        """Odometry from the wheel encoders (an arc per frame)."""
        if self._wheel_pos is not None and self.wheels is not None:
            ds, dth = body_velocity(left - self._wheel_pos[0], right - self._wheel_pos[1], *self.wheels)
            mid = self.pose[2] + 0.5 * dth
            self.pose += (ds * math.cos(mid), ds * math.sin(mid), dth)
        self._wheel_pos = (left, right)

    def _poll(self) -> None:
        while True:
            m = self.bus.recv(timeout=0.0)
            if m is None:
                return
            if m.arbitration_id == WHEEL_POSITION and not m.is_extended_id:
                try:
                    sig = self.codec.decode(WHEEL_POSITION, bytes(m.data), m.dlc)
                except FrameError:
                    continue
                self.on_wheel_positions(sig["LeftWheelPosition"], sig["RightWheelPosition"])

    def messages(self) -> list:
        import can

        out = []
        for k, fid in enumerate(SONAR):
            sig = {f"Range{4 * k + i}": round(float(self.ranges[4 * k + i]), 3) for i in range(4)}
            data = self.codec.encode(fid, sig, self.counters[fid])
            self.counters[fid] = e2e.next_counter(self.counters[fid])
            out.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        return out

    def run(self, stop: threading.Event) -> None:
        t_next = time.monotonic()
        while not stop.is_set():
            if self.wheels is not None:
                try:
                    self._poll()
                except Exception:                 # interface down: keep the last pose
                    self.errors += 1
            local = self.local_circles()
            if self.wheels is not None:
                self.ranges = self._ranges(local)
            if local:
                self.truth.append((time.monotonic(), min(math.hypot(x, y) - rho for x, y, rho in local)))
            for m in self.messages():
                try:
                    self.bus.send(m, timeout=0.02)
                    self.frames += 1
                except Exception:                 # interface down: keep trying, as a sensor board does
                    self.errors += 1
            t_next += self.period
            delay = t_next - time.monotonic()
            if delay < 0:
                t_next, delay = time.monotonic(), 0.0
            stop.wait(delay)


def parse_circle(text: str) -> tuple[float, float, float]:
    """``x,y,radius`` (m, robot frame: x forward, y left)."""
    try:
        x, y, rho = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--obstacle {text!r}: expected x,y,radius in metres") from None
    if not (rho > 0 and math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"--obstacle {text!r}: radius must be > 0 and x, y finite")
    return x, y, rho


def main(channel: str, interface: str, urdf: str, circles, period_s: float, report: str | None = None) -> int:
    """Run until SIGINT/SIGTERM; ``report``: write ``truth`` there (JSON) at the end."""
    from drivers.can.motor_node import open_node_bus, run_until_signalled
    from harness.config import ConfigError
    from harness.sensors import SonarLayout
    from harness.scenario import SonarCfg
    from harness.urdf import load_robot_description

    try:
        desc = load_robot_description(urdf)
    except (ConfigError, OSError) as exc:
        print(f"harness sonar-node: {exc}", file=sys.stderr)
        return 2
    layout = SonarLayout.from_frames(desc.sonar_frames, SonarCfg())
    bus = open_node_bus("sonar-node", channel, interface)
    if bus is None:
        return 3
    node = SonarNode(bus, layout, circles, period_s, wheels=(desc.wheel_radius, desc.wheel_separation))
    run_until_signalled(node, bus, f"sonar-node: {len(layout.x)} sensors on {type(bus).__name__} {channel}, every "
                        f"{period_s * 1e3:.0f} ms, obstacles fixed in the world by wheel odometry, ranges at the "
                        f"start {np.round(node.ranges, 3).tolist()}")
    print(f"sonar-node: {node.frames} frames sent, {node.errors} send errors", file=sys.stderr)
    if report:
        import json
        from pathlib import Path

        from harness.trace import atomic_write
        atomic_write(Path(report), lambda fh: json.dump({"truth": node.truth, "pose": node.pose.tolist()}, fh))
    return 0
