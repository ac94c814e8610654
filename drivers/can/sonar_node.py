"""A stand-in for the robot's ultrasonic board (``harness sonar-node``): the 16
ranges of fixed obstacles (circles in the robot frame) on the URDF's sonar ring, as
the four SonarRanges frames of ``configs/robot.dbc``, with counters and CRCs, at a
fixed rate. It is the sonar half of the ``robot`` backend's test fakes."""

from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np

from drivers.can.codec import SONAR, SONAR_NO_ECHO, Codec


class SonarNode:
    def __init__(self, bus, layout, circles=(), period_s: float = 0.1, codec: Codec | None = None):
        from harness.perception import beam_ranges

        self.bus = bus
        self.codec = codec or Codec()
        self.period = period_s
        r = beam_ranges(layout, circles)
        self.ranges = np.where(np.isfinite(r), np.minimum(r, SONAR_NO_ECHO - 0.001), SONAR_NO_ECHO)
        self.counters = {fid: 0 for fid in SONAR}
        self.frames = 0
        self.errors = 0

    def messages(self) -> list:
        import can

        out = []
        for k, fid in enumerate(SONAR):
            sig = {f"Range{4 * k + i}": round(float(self.ranges[4 * k + i]), 3) for i in range(4)}
            data = self.codec.encode(fid, sig, self.counters[fid])
            self.counters[fid] = (self.counters[fid] + 1) % 16
            out.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        return out

    def run(self, stop: threading.Event) -> None:
        t_next = time.monotonic()
        while not stop.is_set():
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


def main(channel: str, interface: str, urdf: str, circles, period_s: float) -> int:
    """Run until SIGINT/SIGTERM."""
    from drivers.can.motor_node import open_node_bus, run_until_signalled
    from harness.config import ConfigError
    from harness.perception import SonarLayout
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
    node = SonarNode(bus, layout, circles, period_s)
    run_until_signalled(node, bus, f"sonar-node: {len(layout.x)} sensors on {interface} {channel}, every "
                        f"{period_s * 1e3:.0f} ms, ranges {np.round(node.ranges, 3).tolist()}")
    print(f"sonar-node: {node.frames} frames sent, {node.errors} send errors", file=sys.stderr)
    return 0
