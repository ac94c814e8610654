"""The controller's side of the robot's CAN bus, shared by ``hil`` and ``robot``.

``CanLink`` opens the python-can bus, records every frame to ``can.log``, listens to
the motor node's feedback (and the sonar board's ranges), and sends the command
frames on the fixed schedule of ``PeriodicSender``. Counters follow the bus echo
of our own frames, so an update that replaces a payload not yet sent reuses its
counter (no jump), and a period without a new command repeats one (the E2E rule
refuses it). On every end it sends stop frames (mode 0), outside the schedule.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from drivers.base import Command, Option, staged_path
from drivers.can.bus import open_bus
from drivers.can.codec import (COMMAND_IDS, MODE_STOP, PAN_FEEDBACK, SONAR, SONAR_NO_ECHO, WHEEL_POSITION,
                               WHEEL_SPEED, Codec, CommandEncoder, FrameError, MotorLimits, counter_step)
from drivers.can.sender import FlushingLogger, PeriodicSender
from drivers.errors import DriverConfigurationError, DriverOperationError, DriverTimeoutError

FEEDBACK_IDS = (WHEEL_SPEED, PAN_FEEDBACK, WHEEL_POSITION)


def _wall_delay(stamp: float) -> float:
    """Seconds from a frame's bus timestamp to now; NaN where the interface's
    timestamps are not the host's wall clock (a device clock)."""
    d = time.time() - stamp
    return d if -1.0 < d < 3600.0 else math.nan


# the bus flags of every backend that talks to the motor controllers (hil, robot)
CAN_OPTIONS = (
    Option("--channel", "channel", "CAN channel (vcan0, can0; default: python-can config)"),
    Option("--interface", "interface", "python-can interface (default: python-can config, e.g. socketcan)"),
    Option("--bitrate", "bitrate", "bitrate where the interface sets it", type=int, minimum=0),
    Option("--can-lead-ms", "lead_ms", "how long before each transmission the loop's update must land "
           "(default 30)", type=float, minimum=0.0, inclusive=True),
)


class FeedbackListener(can.Listener):
    """The latest feedback and sonar ranges, CRC-checked, with counter continuity
    counted per identifier, and our own command counters as they went out."""

    def __init__(self, codec: Codec):
        self.codec = codec
        self.lock = threading.Lock()
        self.values: dict[str, float] = {}
        self.last_time: float | None = None
        self.sonar = np.full(16, np.inf)
        self.sonar_time: dict[int, float] = {}
        self.sonar_frames = 0
        self.frames = 0
        self.bad = 0
        self.counter_gaps = 0
        self._counters: dict[int, int] = {}
        self.watchdog_seen = False
        self.tx_counter: dict[int, int] = {}
        self.tx_last: dict[int, bytes] = {}
        self.error: Exception | None = None
        self.received = 0
        self.last_stamp: float | None = None       # bus timestamp of the latest frame handled
        self.lag_max = 0.0                        # s: bus timestamp to handling, worst frame

    def on_error(self, exc: Exception) -> bool:
        """A receive error (interface down): kept for the driver to report; the
        Notifier's thread carries on instead of dying with a traceback."""
        self.error = exc
        time.sleep(0.01)
        return True

    def next_counters(self) -> dict[int, int]:
        """One past the counter last seen on the bus per command identifier."""
        with self.lock:
            return {fid: (self.tx_counter[fid] + 1) % 16 if fid in self.tx_counter else 0 for fid in COMMAND_IDS}

    def behind(self) -> float:
        """Seconds between now and the bus time of the latest frame handled: on a bus
        this busy (a frame every few ms) how far this thread runs behind it. NaN where
        the interface's timestamps are not the wall clock."""
        return math.inf if self.last_stamp is None else _wall_delay(self.last_stamp)

    def on_message_received(self, msg: can.Message) -> None:
        self.received += 1
        self.last_stamp = msg.timestamp
        lag = _wall_delay(msg.timestamp)
        if lag > self.lag_max:                    # NaN (not comparable) never is
            self.lag_max = lag
        fid = msg.arbitration_id
        if msg.is_extended_id:
            return
        if fid in COMMAND_IDS and len(msg.data) == 8:
            with self.lock:                       # our own frames as they went out
                self.tx_counter[fid] = msg.data[6] & 0x0F
                self.tx_last[fid] = bytes(msg.data)
            return
        if fid not in FEEDBACK_IDS and fid not in SONAR:
            return
        try:
            sig = self.codec.decode(fid, bytes(msg.data), msg.dlc)
        except FrameError:
            self.bad += 1
            return
        c = int(sig["AliveCounter"])
        if fid in self._counters and counter_step(self._counters[fid], c) != 1:
            self.counter_gaps += 1
        self._counters[fid] = c
        now = time.monotonic()
        with self.lock:
            if fid in SONAR:
                k = SONAR.index(fid)
                for i in range(4):
                    r = float(sig[f"Range{4 * k + i}"])
                    self.sonar[4 * k + i] = math.inf if r >= SONAR_NO_ECHO - 1e-9 else r
                self.sonar_time[fid] = now
                self.sonar_frames += 1
                return
            self.values.update(sig)
            self.last_time = now
            self.frames += 1
            if "Status" in sig and int(sig["Status"]) & 0x01:
                self.watchdog_seen = True

    def snapshot(self) -> tuple[dict, float | None]:
        with self.lock:
            return dict(self.values), self.last_time

    def sonar_snapshot(self) -> tuple[np.ndarray, float | None]:
        """The 16 ranges (inf: no echo) and the time of the oldest of their 4 frames
        (None until each has arrived once)."""
        with self.lock:
            t = min(self.sonar_time.values()) if len(self.sonar_time) == len(SONAR) else None
            return self.sonar.copy(), t


def motor_limits(sc) -> MotorLimits:
    """The wheel and pan velocity limits of the URDF's joints."""
    if sc.robot.urdf:
        from harness.urdf import load_robot_description
        d = load_robot_description(sc.robot.urdf)
        return MotorLimits(d.wheel_limits.velocity, d.pan_limits.velocity)
    return MotorLimits(wheel=12.0, pan=3.0)


class CanLink:
    """Bus, recording, feedback and the command schedule of one run."""

    ECHO_CURRENT_S = 0.05     # receiving thread at most this far behind: the echo says what went out
    RCVBUF = 4 << 20          # bytes: several seconds of the bus, if the receiving thread is starved
    STOP_TRIES = 10           # stop-frame attempts, 20 ms apart on failure
    DRAIN_IDLE_S = 2.0        # the receiving thread handled no frame for this long: it will not reach them
    DRAIN_S = 60.0            # at most this long for can.log to reach the stop frames

    def __init__(self, name: str, sc, channel=None, interface=None, bitrate=None, log=None,
                 lead_ms: float = 30.0, feedback_timeout_s: float = 0.6):
        self.name = name
        self.Ts = sc.Ts
        self.codec = Codec()
        self.r, self.s = sc.robot.wheel_radius, sc.robot.wheel_separation
        self.encoder = CommandEncoder(self.codec, self.r, self.s, motor_limits(sc))
        self.channel, self.interface, self.bitrate = channel, interface, bitrate
        self.log = log
        self.lead_s = float(lead_ms) / 1e3
        self.fb_timeout = float(feedback_timeout_s)
        # a negative lead schedules each update after its transmission: repeated counters
        if not (math.isfinite(self.lead_s) and 0.0 <= self.lead_s < self.Ts):
            raise DriverConfigurationError(f"{name}: lead_ms must be in [0, Ts = {1e3 * self.Ts:g} ms), "
                                           f"got {lead_ms}")
        if not self.fb_timeout > 0:
            raise DriverConfigurationError(f"{name}: feedback_timeout_s must be > 0, got {feedback_timeout_s}")
        self.bus = None
        self.notifier = None
        self.logger = None
        self.sender = None
        self.stop_frames_error = None
        self.t0 = None
        self._last_stop: dict[int, bytes] = {}
        self.log_complete: bool | None = None
        self.stale_echo_updates = 0               # counters the schedule decided (the echo ran late)

    def open(self) -> None:
        self.bus = open_bus(self.channel, self.interface, self.bitrate, receive_own_messages=True)
        self._enlarge_receive_buffer()
        # python-can's channel attribute is not a name on every interface (virtual: queues)
        self.channel_name = str(self.channel or getattr(self.bus, "channel_info", None) or "can0")
        self.feedback = FeedbackListener(self.codec)
        listeners = [self.feedback]
        if self.log:
            # the run renames it to self.log once its outputs are written (drivers.base.staged_path)
            Path(self.log).parent.mkdir(parents=True, exist_ok=True)
            self.logger = FlushingLogger(staged_path(self.log), self.channel_name)
            listeners.append(self.logger)
        self.notifier = can.Notifier(self.bus, listeners, timeout=0.05)

    def _enlarge_receive_buffer(self) -> None:
        """A SocketCAN socket's default buffer (~200 KB) holds about a second of the
        robot's traffic; a starved notifier thread would then drop frames from the
        log. SO_RCVBUFFORCE needs CAP_NET_ADMIN; SO_RCVBUF is capped by rmem_max."""
        import socket

        sock = getattr(self.bus, "socket", None)
        if not isinstance(sock, socket.socket):
            return
        for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, self.RCVBUF)
                return
            except OSError:
                continue

    def start(self, wait_s: float = 2.0) -> tuple[float, float, float]:
        """Wait for the motor node's first feedback; start the schedule. Returns the
        encoder positions (left, right, pan) at the start."""
        self.t0 = time.monotonic()
        deadline = self.t0 + wait_s
        fb, _ = self.feedback.snapshot()
        while "LeftWheelPosition" not in fb or "PanAngle" not in fb:
            self.raise_receive_error()
            if time.monotonic() > deadline:
                raise DriverTimeoutError(f"{self.name}: no feedback from a motor node on {self.channel_name} "
                                         f"within {wait_s:g} s (is `harness motor-node` or the robot's motor "
                                         "controller running?)")
            time.sleep(0.01)
            fb, _ = self.feedback.snapshot()
        self.sender = PeriodicSender(self.bus, self.Ts, COMMAND_IDS, lead_s=self.lead_s)
        return fb["LeftWheelPosition"], fb["RightWheelPosition"], fb["PanAngle"]

    def raise_receive_error(self) -> None:
        if self.feedback.error is not None:
            err, self.feedback.error = self.feedback.error, None
            raise DriverOperationError(f"{self.name}: CAN receive failed on {self.channel_name}: {err}")

    def positions(self) -> tuple[float, float, float]:
        """The latest encoder positions (left, right wheel; pan angle), or a clear
        error when the bus failed or the motor node went quiet."""
        self.raise_receive_error()
        now = time.monotonic()
        fb, t_fb = self.feedback.snapshot()
        if t_fb is None or now - t_fb > self.fb_timeout:
            raise DriverTimeoutError(f"{self.name}: no feedback from the motor node on {self.channel_name} for "
                                     f"{now - (t_fb or self.t0):.2f} s")
        return fb["LeftWheelPosition"], fb["RightWheelPosition"], fb["PanAngle"]

    def _counters(self) -> dict[int, int]:
        """Each identifier's counter for the next payload: one past the last that went
        out, so a payload replaced before its transmission hands its counter on.

        What went out comes from the echo while the receiving thread keeps up. When it
        runs behind (a loaded machine: seconds in the emulated VM), a stale echo would
        hand out one counter for many periods, and the motor node would refuse all
        but the first as repeats. Then the sender decides (``latest_sent``); when
        unsure, the counter again: a repeat rather than a jump."""
        echo = self.feedback.next_counters()
        behind = self.feedback.behind()
        if self.sender is None or not behind > self.ECHO_CURRENT_S:     # NaN: not comparable, keep the echo
            return echo
        out, sent = {}, self.sender.latest_sent()
        for fid in COMMAND_IDS:
            last = self.encoder.counter[fid]
            if last < 0 or echo[fid] == (last + 1) % 16:                 # none yet, or the echo shows it out
                out[fid] = echo[fid]
            else:
                out[fid] = (last + 1) % 16 if sent else last
        self.stale_echo_updates += 1
        return out

    def command(self, cmd: Command) -> Command:
        """Encode (clamped to the motor limits) and hand to the schedule; returns what
        the frames carry, before quantization."""
        try:
            wheel, pan, sent = self.encoder.encode(cmd.v, cmd.omega, cmd.varpi, counters=self._counters())
        except FrameError as exc:
            raise DriverOperationError(f"{self.name}: {exc}") from None
        if self.sender is None:
            return Command(*sent)
        if self.sender.error is not None and self.sender.errors > 0:
            err, self.sender.error = self.sender.error, None
            raise DriverOperationError(f"{self.name}: CAN send failed on {self.channel_name}: {err}")
        self.sender.update({COMMAND_IDS[0]: wheel, COMMAND_IDS[1]: pan})
        return Command(*sent)

    def stop_motors(self) -> None:
        """End the schedule, then stop frames (mode 0) outside it; a failure is a
        warning (the run's own error stays the reported one; the motor node's
        watchdog stops the motors)."""
        if self.sender is None:
            return
        self.sender.stop()
        sent, error, frames = 0, None, None
        for _ in range(self.STOP_TRIES):
            if frames is None:
                # one past the last encoded: never a repeat (at most +2, inside the E2E window)
                wheel, pan, _ = self.encoder.encode(0.0, 0.0, 0.0, mode=MODE_STOP)
                frames = {COMMAND_IDS[0]: wheel, COMMAND_IDS[1]: pan}
            try:
                self.sender.send_now(frames)
            except (can.CanError, OSError) as exc:
                error = exc                       # a full transmit queue drains: the same frames again
                time.sleep(0.02)
                continue
            self._last_stop, frames = frames, None
            sent += 1
            if sent == 2:
                return
            time.sleep(0.005)
        self.stop_frames_error = str(error)
        print(f"{self.name}: warning: stop frames not sent on {self.channel_name} ({error}); the motor node's "
              "watchdog stops the motors 450 ms after the last valid command", file=sys.stderr)

    def close(self) -> None:
        if self.sender is not None:
            self.sender.stop()
        if self.notifier is not None:
            self._drain()
            self.notifier.stop()
        if self.logger is not None:
            self.logger.stop()
        if self.bus is not None:
            self.bus.shutdown()

    def _drain(self) -> None:
        """Let the receiving thread reach the stop frames' echoes before the log closes:
        when it lags (a loaded machine) the frames still queued in the socket would
        otherwise be missing from the end of can.log. It waits as long as that thread
        makes progress (a backlog of seconds in an emulated guest), and says so when
        the log stops short."""
        if not self._last_stop:
            time.sleep(0.1)
            return
        f = self.feedback
        now = time.monotonic()
        deadline, seen, progress = now + self.DRAIN_S, f.received, now
        while True:
            with f.lock:
                if all(f.tx_last.get(fid) == data for fid, data in self._last_stop.items()):
                    self.log_complete = True
                    break
            now = time.monotonic()
            if f.received != seen:
                seen, progress = f.received, now
            if now > deadline or now - progress > self.DRAIN_IDLE_S:
                self.log_complete = False
                if self.logger is not None:
                    print(f"{self.name}: warning: {self.log} stops short of the stop frames: the receiving thread "
                          f"is {f.behind():.1f} s behind the bus", file=sys.stderr)
                break
            time.sleep(0.01)
        time.sleep(0.02)                          # what the bus echoes with them (the node's last feedback)

    def info(self) -> dict:
        out = {"channel": self.channel_name, "interface": type(self.bus).__name__,
               "schedule": "kernel broadcast manager" if self.sender and self.sender.use_bcm else "absolute deadlines",
               "t0_monotonic": self.t0}    # trace.csv's t = 0 on the host's monotonic clock
        if self.logger is not None:
            out["can_log"] = str(self.log)
        return out

    def summary_sections(self) -> dict:
        """The run summary's ``can`` section and the name of its log."""
        return {"can": self.report(), "can_log": Path(self.log).name if self.log else None}

    def report(self) -> dict:
        s, f = self.sender, self.feedback
        return {"tx_periods": s.sent_periods if s else 0, "tx_updates": s.updates if s else 0,
                "tx_errors": s.errors if s else 0, "feedback_frames": f.frames,
                "feedback_bad": f.bad, "feedback_counter_gaps": f.counter_gaps,
                "sonar_frames": f.sonar_frames,
                "watchdog_seen": f.watchdog_seen, "stop_frames_error": self.stop_frames_error,
                "tx_lead_ms": 1e3 * s.lead if s else None,
                "logged_frames": self.logger.frames if self.logger else 0,
                "log_complete": self.log_complete, "rx_lag_max_ms": round(1e3 * f.lag_max, 1),
                "stale_echo_updates": self.stale_echo_updates}
