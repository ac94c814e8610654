"""The controller's side of the robot's CAN bus, shared by ``hil`` and ``robot``.

``CanLink`` opens the python-can bus, records every frame to ``can.log``, listens to
the motor node's feedback (and the sonar board's ranges) through a
``FeedbackListener`` (``drivers.can.feedback``), and sends the command frames on the
fixed schedule of ``PeriodicSender``. Counters follow the bus echo of our own frames,
so an update that replaces a payload not yet sent reuses its counter (no jump), and a
period without a new command repeats one (the E2E rule, ``drivers.can.e2e``, refuses
it). On every end it sends stop frames (mode 0), outside the schedule.

A wheel-position or pan-angle frame older than the feedback timeout (at least three
of its periods, checked before the run) fails the run with an error naming it,
however many wheel-speed frames still arrive; ages are bus times on the monotonic
clock, so a receiving thread that runs behind makes feedback old.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import can

from drivers.base import Command, Option, staged_path
from drivers.can import e2e
from drivers.can.bus import open_bus
from drivers.can.codec import COMMAND_IDS, MODE_STOP, Codec, CommandEncoder, FrameError, MotorLimits
from drivers.can.feedback import FEEDBACK_IDS, USED_FEEDBACK, FeedbackListener, expected_period
from drivers.can.sender import FlushingLogger, PeriodicSender
from drivers.errors import DriverConfigurationError, DriverOperationError, DriverTimeoutError

# the bus flags of every backend that talks to the motor controllers (hil, robot)
CAN_OPTIONS = (
    Option("--channel", "channel", "CAN channel (vcan0, can0; default: python-can config)"),
    Option("--interface", "interface", "python-can interface (default: python-can config, e.g. socketcan)"),
    Option("--bitrate", "bitrate", "bitrate where the interface sets it", type=int, minimum=0),
    Option("--can-lead-ms", "lead_ms", "how long before each transmission the loop's update must land "
           "(default 30)", type=float, minimum=0.0, inclusive=True),
    Option("--feedback-timeout-ms", "feedback_timeout_s", "the oldest wheel-position or pan-angle feedback a "
           "period accepts before the run stops (default 600, at least 3 feedback periods)", type=float,
           minimum=0.0, to_options=lambda ms: {"feedback_timeout_s": ms / 1e3}),
)


def motor_limits(sc) -> MotorLimits:
    """The wheel and pan velocity limits of the scenario's URDF's joints, else of the
    shipped URDF's."""
    if sc.robot.urdf:
        from harness.urdf import load_robot_description
        d = load_robot_description(sc.robot.urdf)
        return MotorLimits(d.wheel_limits.velocity, d.pan_limits.velocity)
    from drivers.can.motor_node import shipped_motor_limits
    return shipped_motor_limits()


class CanLink:
    """Bus, recording, feedback and the command schedule of one run."""

    ECHO_CURRENT_S = 0.05     # receiving thread at most this far behind: the echo says what went out

    RCVBUF = 4 << 20          # bytes: several seconds of the bus, if the receiving thread is starved
    STOP_TRIES = 10           # stop-frame attempts, 20 ms apart on failure
    DRAIN_IDLE_S = 2.0        # the receiving thread handled no frame for this long: it will not reach them
    DRAIN_S = 60.0            # at most this long for can.log to reach the stop frames

    def __init__(self, name: str, sc, channel=None, interface=None, bitrate=None, log=None,
                 lead_ms: float = 30.0, feedback_timeout_s: float = 0.6, feedback_period_s: float | None = None):
        self.name = name
        self.Ts = sc.Ts
        self.codec = Codec()
        self.r, self.s = sc.robot.wheel_radius, sc.robot.wheel_separation
        self.encoder = CommandEncoder(self.codec, self.r, self.s, motor_limits(sc))
        self.channel, self.interface, self.bitrate = channel, interface, bitrate
        self.log = log
        self.lead_s = float(lead_ms) / 1e3
        self.fb_timeout = float(feedback_timeout_s)
        # the motor controller's feedback period where it is known; else measured from the frames
        self.fb_period = None if feedback_period_s is None else float(feedback_period_s)
        # a negative lead schedules each update after its transmission: repeated counters
        if not (math.isfinite(self.lead_s) and 0.0 <= self.lead_s < self.Ts):
            raise DriverConfigurationError(f"{name}: lead_ms must be in [0, Ts = {1e3 * self.Ts:g} ms), "
                                           f"got {lead_ms}")
        if not self.fb_timeout > 0:
            raise DriverConfigurationError(f"{name}: feedback_timeout_s must be > 0, got {feedback_timeout_s}")
        if self.fb_period is not None and not (math.isfinite(self.fb_period) and self.fb_period > 0):
            raise DriverConfigurationError(f"{name}: feedback_period_s must be > 0, got {feedback_period_s}")
        self._check_feedback_timeout()
        self.bus = None
        self.channel_name = str(channel or "can0")      # refined once the bus is open
        # built before the bus opens, so that an interrupted start reports empty counts
        self.feedback = FeedbackListener(self.codec, self.fb_timeout, self.fb_period)
        self.notifier = None
        self.logger = None
        self.sender = None
        self.stop_frames_error = None
        self.t0 = None
        self._last_stop: dict[int, bytes] = {}
        self.log_complete: bool | None = None
        self.stale_echo_updates = 0               # counters the schedule decided (the echo ran late)
        self.schedule_advanced = 0                # of those, counters advanced on the schedule's word

    def open(self) -> None:
        self.bus = open_bus(self.channel, self.interface, self.bitrate, receive_own_messages=True)
        self._enlarge_receive_buffer()
        # python-can's channel attribute is not a name on every interface (virtual: queues)
        self.channel_name = str(self.channel or getattr(self.bus, "channel_info", None) or "can0")
        listeners = [self.feedback]
        if self.log:
            # the run renames it to self.log once its outputs are written (drivers.base.staged_path);
            # the feedback listener, first, has measured how far behind each frame is
            Path(self.log).parent.mkdir(parents=True, exist_ok=True)
            self.logger = FlushingLogger(staged_path(self.log), self.channel_name, behind=self.feedback.behind)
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
        pos = self.feedback.positions()
        while None in pos:
            self.raise_receive_error()
            if time.monotonic() > deadline:
                missing = [self.feedback.fb[fid].name for fid in USED_FEEDBACK if self.feedback.fb[fid].time is None]
                raise DriverTimeoutError(f"{self.name}: no {' or '.join(missing)} from a motor node on "
                                         f"{self.channel_name} within {wait_s:g} s (is `harness motor-node` or "
                                         "the robot's motor controller running?)")
            time.sleep(0.01)
            pos = self.feedback.positions()
        self.sender = PeriodicSender(self.bus, self.Ts, COMMAND_IDS, lead_s=self.lead_s)
        return pos

    def _check_feedback_timeout(self) -> None:
        """A feedback the controller uses is stale after ``feedback_timeout_s``; shorter
        than STALE_PERIODS of its period (the DBC's cycle time, or the configured
        one), a healthy bus would stop the run between two frames."""
        for fid in USED_FEEDBACK:
            p = expected_period(self.codec, fid, self.fb_period)
            need = FeedbackListener.STALE_PERIODS * p if p is not None else 0.0
            if self.fb_timeout < need - 1e-9:          # 0.3 s is 3 periods of 0.1 s
                where = "configured" if self.fb_period is not None else "the DBC's GenMsgCycleTime"
                raise DriverConfigurationError(
                    f"{self.name}: --feedback-timeout-ms {1e3 * self.fb_timeout:g} is shorter than "
                    f"{FeedbackListener.STALE_PERIODS} periods of {self.codec.message(fid).name} (every "
                    f"{1e3 * p:g} ms, {where}): use at least {1e3 * need:g}")

    def raise_receive_error(self) -> None:
        if self.feedback.error is not None:
            err, self.feedback.error = self.feedback.error, None
            raise DriverOperationError(f"{self.name}: CAN receive failed on {self.channel_name}: {err}")

    def positions(self) -> tuple[float, float, float]:
        """The latest encoder positions (left, right wheel, unwrapped; pan angle), or a
        clear error when the bus failed or a feedback frame they come from is stale:
        older (bus time, monotonic clock) than ``feedback_timeout_s`` (at least
        STALE_PERIODS of its expected period: ``_check_feedback_timeout``). Another frame
        still arriving (the wheel speeds) does not make them fresh."""
        self.raise_receive_error()
        f = self.feedback
        now = time.monotonic()
        for fid in USED_FEEDBACK:
            _, t = f.frame(fid)
            limit = f.stale_after(fid)
            age = now - (self.t0 if t is None else t)
            if t is None or age > limit:
                raise DriverTimeoutError(f"{self.name}: stale feedback on {self.channel_name}: "
                                         f"{self._age_line(fid, now)} (limit {limit:.2f} s)"
                                         f"{self._stale_hint(fid, now)}")
        return f.positions()

    def _age_line(self, fid: int, now: float) -> str:
        fr = self.feedback.fb[fid]
        if fr.time is None:
            return f"no {fr.name} (0x{fid:03X}) for {now - self.t0:.2f} s"
        return f"{fr.name} (0x{fid:03X}) is {now - fr.time:.2f} s old"

    def _stale_hint(self, fid: int, now: float) -> str:
        """What else the bus says: the other feedback frames' ages, the receiving
        thread's lag."""
        f = self.feedback
        others = [f"{f.fb[o].name} {now - f.fb[o].time:.2f} s" for o in FEEDBACK_IDS
                  if o != fid and f.fb[o].time is not None]
        out = f"; others: {', '.join(others)}" if others else ""
        if f.lag > f.stale_after(fid):
            out += f"; the receiving thread is {f.lag:.1f} s behind the bus"
        return out

    def _counters(self) -> dict[int, int]:
        """Each identifier's counter for the next payload: one past the last that went
        out, so a payload replaced before its transmission hands its counter on.

        What went out comes from the echo while the receiving thread keeps up. When it
        runs behind (a loaded machine, by as much as seconds), a stale echo would
        hand out one counter for many periods, and the motor node would refuse all
        but the first as repeats. Then the sender decides (``latest_sent``); when
        unsure, the counter again: a repeat rather than a jump.

        The echo is current while the thread handles frames at most ECHO_CURRENT_S
        after the bus carried them (``behind``: on the monotonic clock, at each frame,
        so a quiet bus, 20 Hz feedback or none, is not taken for a thread behind it)."""
        echo = self.feedback.next_counters()
        if self.sender is None or not self.feedback.behind() > self.ECHO_CURRENT_S:
            return echo
        with self.feedback.lock:
            seen = min(self.feedback.tx_time.values(), default=None) if len(self.feedback.tx_time) == len(
                COMMAND_IDS) else None
        out, sent = {}, self.sender.latest_sent(seen)
        for fid in COMMAND_IDS:
            last = self.encoder.counter[fid]
            if last < 0 or echo[fid] == e2e.next_counter(last):          # none yet, or the echo shows it out
                out[fid] = echo[fid]
            else:
                out[fid] = e2e.next_counter(last) if sent else last
                self.schedule_advanced += sent
        self.stale_echo_updates += out != echo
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
        err = self.sender.take_error()
        if err is not None:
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
              f"watchdog stops the motors {1e3 * self.codec.watchdog_s():.0f} ms after the last valid command",
              file=sys.stderr)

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
        makes progress (on a loaded machine the backlog can be seconds long), and says so when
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
        out = {"channel": self.channel_name, "interface": type(self.bus).__name__ if self.bus is not None else None,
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
                "feedback_repeats": f.repeats, "feedback_jumps": f.jumps,
                "feedback_period_ms": {fr.name: None if (p := f.measured_period(fid)) is None else round(1e3 * p, 2)
                                       for fid, fr in f.fb.items()},
                "feedback_expected_period_ms": {fr.name: None if (p := f.expected_period(fid)) is None
                                                else round(1e3 * p, 2) for fid, fr in f.fb.items()},
                "stamp_clock_steps": f.clock_steps,
                "sonar_frames": f.sonar_frames,
                "watchdog_seen": f.watchdog_seen,
                # both status frames carry the node's state: the one that saw the most of it
                "watchdog_trips": max(fr.trips for fr in f.fb.values()),
                "node_rejected_frames": max(fr.rejected for fr in f.fb.values()),
                "stop_frames_error": self.stop_frames_error,
                "tx_lead_ms": 1e3 * s.lead if s else None,
                "logged_frames": self.logger.frames if self.logger else 0,
                "log_flushes": self.logger.flushes if self.logger else 0,
                "log_complete": self.log_complete, "rx_lag_max_ms": round(1e3 * f.lag_max, 1),
                "stale_echo_updates": self.stale_echo_updates, "schedule_advanced": self.schedule_advanced}
