"""The robot's motor controllers, played on a CAN bus (``harness motor-node``).

The node applies only WheelCommand/PanCommand frames that pass the E2E rules
(``drivers.can.e2e``: DLC 8, the CRC, the alive counter) and carry a known mode and
values within the motors' limits; every other frame (foreign identifiers too) is
refused and counted, never applied. Each motor follows its reference through
harness.motor's velocity loop (a first-order response with an acceleration limit),
the one the impaired simulated backends run. The watchdog (``watchdog_s``, by
default the DBC's: ``Codec.watchdog_s``) brings every motor to zero at the emergency
deceleration when a command identifier has had no valid frame for that long, reports
it in the feedback status and on stderr, and re-synchronises the counters on the next
valid frame. Feedback (wheel speeds, wheel positions, pan angle and speed) goes out
every ``feedback_period_s``.
"""

from __future__ import annotations

import collections
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field

from drivers.can import e2e
from drivers.can.codec import (COMMAND_IDS, MODE_RUN, MODE_STOP, PAN_FEEDBACK, STATUS_STOPPED,
                               STATUS_WATCHDOG, WHEEL_COMMAND, WHEEL_POSITION, WHEEL_SPEED, Codec, FrameError,
                               MotorLimits)
from harness import resources
from harness.motor import velocity_step

# the robot description that ships with the harness: the motors' limits where no scenario is at hand
SHIPPED_URDF = resources.path("urdf/scout.urdf")
STATUS_KEPT = 4096        # command frames' statuses kept (about 5 minutes of the robot's two commands)


def shipped_motor_limits() -> MotorLimits:
    """The wheel and pan velocity limits of the shipped URDF's joints, the one place
    these numbers are written (``harness.urdf`` caches the parsed file)."""
    from harness.urdf import load_robot_description

    d = load_robot_description(SHIPPED_URDF)
    return MotorLimits(d.wheel_limits.velocity, d.pan_limits.velocity)


def shipped_watchdog_s() -> float:
    """The watchdog timeout of the shipped DBC (``Codec.watchdog_s``)."""
    return Codec().watchdog_s()


@dataclass(frozen=True)
class MotorNodeCfg:
    time_constant_s: float = 0.01
    wheel_accel_max: float = 25.0        # rad/s²
    pan_accel_max: float = 12.0          # rad/s²
    emergency_decel: float = 80.0        # rad/s², watchdog stop
    # rad/s: a command beyond is refused (range); default: the shipped URDF's joint limits
    wheel_speed_max: float = field(default_factory=lambda: shipped_motor_limits().wheel)
    pan_speed_max: float = field(default_factory=lambda: shipped_motor_limits().pan)
    feedback_period_s: float = 0.01
    watchdog_s: float = field(default_factory=shipped_watchdog_s)

    def validate(self) -> None:
        from harness.config import ConfigError
        for k, v in vars(self).items():
            if not v > 0:
                raise ConfigError(None, k, "must be > 0")


@dataclass
class NodeStats:
    accepted: int = 0
    rejected: dict = field(default_factory=lambda: {k: 0 for k in ("id", "dlc", "crc", "counter", "mode", "range")})
    watchdog_trips: int = 0
    watchdog_times: list = field(default_factory=list)       # monotonic time of each trip
    feedback_frames: int = 0

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


class MotorNode:
    """Three motors (left wheel, right wheel, pan) behind the E2E check."""

    def __init__(self, bus, codec: Codec | None = None, cfg: MotorNodeCfg | None = None, verbose: bool = False,
                 clock=time.monotonic, announce: bool = True):
        self.bus = bus
        self.codec = codec or Codec()
        self.cfg = cfg if cfg is not None else MotorNodeCfg()      # built here: the URDF is read when needed
        self.verbose = verbose
        self.announce = announce            # a watchdog trip said on stderr (a bench that reports it itself: off)
        self.clock = clock
        self.ref = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.pos = [0.0, 0.0, 0.0]
        self.last_counter: dict[int, int | None] = {k: None for k in COMMAND_IDS}
        self.last_valid: dict[int, float | None] = {k: None for k in COMMAND_IDS}
        self.first_valid: float | None = None
        self.watchdog = False
        self.stopped = True
        self.stats = NodeStats()
        self.counters = {WHEEL_SPEED: 0, PAN_FEEDBACK: 0, WHEEL_POSITION: 0}
        # each feedback signal's range in the DBC, which the node holds its reports to
        self._ranges = {fid: {sg.name: (sg.minimum, sg.maximum) for sg in self.codec.message(fid).signals}
                        for fid in self.counters}
        # (time, identifier, E2E status) of the latest command frames, as the rules judged them
        self.statuses: collections.deque = collections.deque(maxlen=STATUS_KEPT)
        self.refusals: collections.deque = collections.deque(maxlen=STATUS_KEPT)    # (time, kind) of each
        self._lock = threading.Lock()
        self._others = {m.frame_id for m in self.codec.db.messages} - set(COMMAND_IDS)

    # -- commands -------------------------------------------------------------------
    def _reject(self, kind: str, detail: str) -> None:
        self.stats.rejected[kind] += 1
        self.refusals.append((self.clock(), kind))
        if self.verbose:
            print(f"motor-node: rejected ({kind}) {detail}", file=sys.stderr, flush=True)

    def handle(self, msg) -> bool:
        """Check one received frame; apply it if valid. Returns whether it was applied."""
        fid = msg.arbitration_id
        if msg.is_extended_id or fid not in COMMAND_IDS:
            if not msg.is_extended_id and fid in self._others:
                return False                      # other nodes' traffic of the DBC (feedback, sonar)
            self._reject("id", f"0x{fid:X}")
            return False
        try:
            sig = self.codec.decode(fid, bytes(msg.data), msg.dlc)
        except FrameError as e:
            self.statuses.append((self.clock(), fid, e2e.ERROR))
            self._reject(e.kind, str(e))
            return False
        status = e2e.frame_status(self.last_counter[fid], int(sig["AliveCounter"]))
        self.statuses.append((self.clock(), fid, status))
        if status not in (e2e.OK, e2e.OKSOMELOST):
            self._reject("counter", f"0x{fid:X} counter {sig['AliveCounter']} after {self.last_counter[fid]}")
            return False
        mode = int(sig["Mode"])
        if mode not in (MODE_STOP, MODE_RUN):
            self._reject("mode", f"0x{fid:X} mode {mode}")
            return False
        if fid == WHEEL_COMMAND:
            vals = (sig["LeftWheelVelocity"], sig["RightWheelVelocity"])
            lim = self.cfg.wheel_speed_max
        else:
            vals = (sig["PanVelocity"],)
            lim = self.cfg.pan_speed_max
        if any(abs(v) > lim + 1e-9 for v in vals):
            self._reject("range", f"0x{fid:X} {vals} beyond ±{lim}")
            return False
        with self._lock:
            self.last_counter[fid] = int(sig["AliveCounter"])
            self.last_valid[fid] = self.clock()
            if self.first_valid is None:
                self.first_valid = self.last_valid[fid]
            self.stats.accepted += 1
            run = mode == MODE_RUN
            if fid == WHEEL_COMMAND:
                self.ref[0], self.ref[1] = (vals if run else (0.0, 0.0))
            else:
                self.ref[2] = vals[0] if run else 0.0
            self.stopped = not run
            if self.watchdog and all(t is not None and self.clock() - t < self.cfg.watchdog_s
                                     for t in self.last_valid.values()):
                self.watchdog = False
                if self.verbose:
                    print("motor-node: commands back, watchdog cleared", file=sys.stderr, flush=True)
        return True

    # -- dynamics and feedback --------------------------------------------------------------
    def _check_watchdog(self, now: float) -> None:
        if self.watchdog:
            return
        if self.first_valid is None:
            return                                 # nothing commanded yet: motors at rest
        # an identifier not heard from yet counts from the first valid command of any (the
        # two frames of a period arrive microseconds apart: no trip between them)
        first = self.first_valid
        if any(now - (first if t is None else t) >= self.cfg.watchdog_s for t in self.last_valid.values()):
            self.watchdog = True
            self.stats.watchdog_trips += 1
            self.stats.watchdog_times.append(now)
            self.ref = [0.0, 0.0, 0.0]
            self.last_counter = {k: None for k in COMMAND_IDS}     # re-synchronise on the next valid frame
            if self.announce:
                print(f"motor-node: watchdog: no valid command for {self.cfg.watchdog_s * 1e3:.0f} ms, "
                      "motors stopped", file=sys.stderr, flush=True)

    def step(self, dt: float, now: float | None = None) -> None:
        now = self.clock() if now is None else now
        with self._lock:
            self._check_watchdog(now)
            c = self.cfg
            for i, amax in enumerate((c.wheel_accel_max, c.wheel_accel_max, c.pan_accel_max)):
                if self.watchdog:                   # brake at the emergency rate, down to standstill
                    a = -math.copysign(c.emergency_decel, self.vel[i]) if self.vel[i] else 0.0
                    new = self.vel[i] + a * dt
                    if self.vel[i] * new < 0:
                        new = 0.0                   # no overshoot within a step
                else:
                    new = velocity_step(self.vel[i], self.ref[i], dt, c.time_constant_s, amax)
                self.pos[i] += 0.5 * (self.vel[i] + new) * dt
                self.vel[i] = new

    def feedback(self) -> list:
        import can

        with self._lock:
            status = (STATUS_WATCHDOG if self.watchdog else 0) | (STATUS_STOPPED if self.stopped else 0)
            rej = self.stats.rejected_total % 256
            mode = MODE_STOP if (self.watchdog or self.stopped) else MODE_RUN
            vel, pos = list(self.vel), list(self.pos)
        out = []
        for fid, sig in ((WHEEL_SPEED, {"LeftWheelSpeed": vel[0], "RightWheelSpeed": vel[1], "Status": status,
                                        "RejectedFrames": rej, "Mode": mode}),
                         (PAN_FEEDBACK, {"PanAngle": pos[2], "PanSpeed": vel[2], "Status": status,
                                         "RejectedFrames": rej, "Mode": mode}),
                         (WHEEL_POSITION, {"LeftWheelPosition": pos[0], "RightWheelPosition": pos[1]})):
            # every value within its DBC range already, so cantools' range check is skipped:
            # it is a large share of the node's work, enough on a slow machine to make the
            # node miss its feedback period
            data = self.codec.encode(fid, self.saturated(fid, sig), self.counters[fid], strict=False)
            self.counters[fid] = e2e.next_counter(self.counters[fid])
            out.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        return out

    def saturated(self, fid: int, signals: dict) -> dict:
        """The values a board reports: each held to its signal's range in the DBC (its
        limit, never a wrapped value), floats rounded to 1e-6."""
        rng = self._ranges[fid]
        out = {}
        for name, v in signals.items():
            if not math.isfinite(v):              # never a limit in its place: cantools' strict check said so too
                raise FrameError("range", f"{name} = {v} in frame 0x{fid:03X}")
            lo, hi = rng[name]
            v = v if hi is None else min(hi, v)
            out[name] = _q(v if lo is None else max(lo, v))
        return out

    def run(self, stop: threading.Event, on_tick=None) -> None:
        """Receive and apply commands; every feedback period, integrate and report."""
        period = self.cfg.feedback_period_s
        t_last = self.clock()
        t_next = t_last + period
        while not stop.is_set():
            timeout = max(0.0, t_next - self.clock())
            try:
                msg = self.bus.recv(timeout=timeout)
            except Exception as exc:              # interface down: the watchdog still runs
                if self.verbose:
                    print(f"motor-node: receive failed: {exc}", file=sys.stderr, flush=True)
                time.sleep(min(timeout, period))
                msg = None
            if msg is not None:
                self.handle(msg)
            now = self.clock()
            if now >= t_next:
                self.step(now - t_last, now)
                t_last = now
                for m in self.feedback():
                    try:
                        self.bus.send(m)
                        self.stats.feedback_frames += 1
                    except Exception as exc:      # interface down: keep the motors' own safety logic running
                        if self.verbose:
                            print(f"motor-node: feedback not sent: {exc}", file=sys.stderr, flush=True)
                if on_tick is not None:
                    on_tick(self)
                t_next += period
                if t_next < now:
                    t_next = now + period

    def report(self) -> dict:
        s = self.stats
        return {"accepted": s.accepted, "rejected": dict(s.rejected), "rejected_total": s.rejected_total,
                "watchdog_trips": s.watchdog_trips, "feedback_frames": s.feedback_frames,
                "wheel_speed": self.vel[:2], "pan_speed": self.vel[2]}


def _q(v):
    return round(v, 6) if isinstance(v, float) else v


def open_node_bus(prog: str, channel: str, interface: str | None):
    """A board's own handle on the bus, or None after saying why on stderr (the
    interface by drivers.can.bus's rule)."""
    from drivers.can.bus import open_bus
    from drivers.errors import DriverConfigurationError

    try:
        return open_bus(channel, interface, receive_own_messages=False)
    except DriverConfigurationError as exc:
        print(f"harness {prog}: {exc}", file=sys.stderr)
        return None


def run_until_signalled(node, bus, banner: str) -> None:
    """Run a board (``node.run(stop)``) until SIGINT/SIGTERM, then release the bus."""
    import signal

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(banner, file=sys.stderr, flush=True)
    try:
        node.run(stop)
    finally:
        bus.shutdown()


def main(channel: str, interface: str, cfg: MotorNodeCfg, verbose: bool = False, report: str | None = None) -> int:
    """``harness motor-node``: run until SIGINT/SIGTERM; print the counts as JSON."""
    bus = open_node_bus("motor-node", channel, interface)
    if bus is None:
        return 3
    node = MotorNode(bus, cfg=cfg, verbose=verbose)
    run_until_signalled(node, bus, f"motor-node: on {type(bus).__name__} {channel}, feedback every "
                        f"{cfg.feedback_period_s * 1e3:.0f} ms, watchdog {cfg.watchdog_s * 1e3:.0f} ms")
    text = json.dumps(node.report())
    print(text, flush=True)
    if report:
        from pathlib import Path
        Path(report).write_text(text)
    return 0
