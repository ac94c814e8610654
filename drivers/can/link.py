"""The controller's side of the robot's CAN bus, shared by ``hil`` and ``robot``.

``CanLink`` opens the python-can bus, records every frame to ``can.log``, listens to
the motor node's feedback (and the sonar board's ranges), and sends the command
frames on the fixed schedule of ``PeriodicSender``. Counters follow the bus echo
of our own frames, so an update that replaces a payload not yet sent reuses its
counter (no jump), and a period without a new command repeats one (the E2E rule
refuses it). On every end it sends stop frames (mode 0), outside the schedule.

Feedback is kept per frame: a wheel-position or pan-angle frame older than the
feedback timeout (at least three of its periods, checked before the run) fails the
run with an error naming it, however many wheel-speed frames still arrive; ages are bus times on the
monotonic clock, so a receiving thread that runs behind makes feedback old.
"""

from __future__ import annotations

import collections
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


FEEDBACK_IDS = (WHEEL_SPEED, PAN_FEEDBACK, WHEEL_POSITION)
USED_FEEDBACK = (WHEEL_POSITION, PAN_FEEDBACK)      # the controller's l and heading, and φ


def expected_period(codec: Codec, fid: int, configured: float | None = None) -> float | None:
    """The period feedback ``fid`` is sent with: ``configured``, else the DBC's cycle
    time (``GenMsgCycleTime``), else None."""
    if configured is not None:
        return configured
    ms = codec.message(fid).cycle_time
    return ms / 1e3 if ms else None


class FrameFeedback:
    """One feedback identifier: its latest applied signals, their bus time on the
    monotonic clock, and the intervals between its applied frames."""

    def __init__(self, name: str):
        self.name = name
        self.signals: dict[str, float] = {}
        self.time: float | None = None
        self.frames = 0
        self.intervals: collections.deque = collections.deque(maxlen=16)
        self.tripped = False            # the node's watchdog bit in the latest frame
        self.trips = 0                  # its rises since our first frame: the watchdog stopped the motors
        self._rejected: int | None = None
        self.rejected = 0               # frames the node refused since our first frame

    def node_status(self, status: int, rejected: int) -> None:
        """The node's Status (bit 0: its watchdog stopped the motors) and its wrapping
        8-bit count of refused frames, as one applied frame carries them. The first
        frame is the baseline: a node still stopped by its watchdog after the last
        run's stop frames (it stays so until commands come back), or one that refused
        frames before this run, is not this run's doing. (A node restarting mid-run
        resets its count, which this reads as refusals.)"""
        tripped = bool(status & 0x01)
        if self._rejected is not None:
            self.trips += tripped and not self.tripped
            self.rejected += (rejected - self._rejected) % 256
        self.tripped = tripped
        self._rejected = rejected

    def period(self) -> float | None:
        """The median interval of its recent frames (None before two)."""
        if not self.intervals:
            return None
        return float(sorted(self.intervals)[len(self.intervals) // 2])


class FeedbackListener(can.Listener):
    """The motor node's feedback, each identifier on its own (signals, freshness,
    period), the sonar ranges, and our own command counters as they went out.

    E2E, the motor node's rule for commands applied to what it sends: a frame is
    applied only with DLC 8, a valid CRC and an alive counter 1 or 2 past the last
    applied one of its identifier (2: one frame lost, counted in ``counter_gaps``).
    A repeat (0) is not applied and is counted (``repeats``, ``counter_gaps``); so is
    a jump (3 to 15: ``jumps``, ``counter_gaps``), and, as on the motor node, the
    jumped-to counter is not adopted: nothing is applied after a jump until a frame's
    counter is again 1 or 2 past the last applied one, or until the identifier has
    had no frame applied for ``RESYNC_PERIODS`` of its periods (the motor node's
    watchdog, 3 command periods); then the next frame with a valid CRC and a counter
    other than the last applied one is applied and its counter adopted (a repeat is
    never applied: a sender stuck on one frame goes stale). A bad CRC or length is
    counted in ``bad`` and not applied.

    Times are bus times on the host's monotonic clock, so that a receiving thread that
    runs behind the bus makes the frames it handles old, not fresh. The frames'
    timestamps (the wall clock on SocketCAN and the virtual bus, a device clock
    elsewhere) serve only as intervals: each frame's bus time is the previous one's
    plus the difference of their timestamps, never later than its handling. An
    interval a first-in-first-out queue cannot produce (backwards, or longer than
    the time since the previous frame was on the bus) is a step of the stamping
    clock (NTP at boot): that frame keeps the previous one's lag (``clock_steps``). A
    stamping clock may run up to ``DRIFT`` slower than ours without ageing frames.

    The 24-bit wheel positions are unwrapped: each applied frame adds the change in
    counts modulo 2**24 (the shorter way round), so the odometry stays continuous
    where a controller's counter wraps."""

    STAMP_TOLERANCE_S = 0.002  # timestamps of frames queued by two senders may be this far out of order
    DRIFT = 1e-3               # s/s a frame stamping clock may lose against ours (a device clock)
    STALE_PERIODS = 3          # the feedback timeout must span at least this many expected periods
    RESYNC_PERIODS = 3         # counters re-synchronised after this many periods without an applied frame

    def __init__(self, codec: Codec, timeout_s: float = 0.6, period_s: float | None = None):
        self.codec = codec
        self.timeout_s = float(timeout_s)
        self.period_s = period_s               # the configured feedback period; None: measured
        self.lock = threading.Lock()
        self.fb = {fid: FrameFeedback(codec.message(fid).name) for fid in FEEDBACK_IDS}
        self.sonar = np.full(16, np.inf)
        self.sonar_time: dict[int, float] = {}
        self.sonar_frames = 0
        self.frames = 0
        self.bad = 0
        self.counter_gaps = 0
        self.repeats = 0
        self.jumps = 0
        self._counters: dict[int, int] = {}
        self._applied: dict[int, float] = {}    # bus time of each identifier's latest applied frame
        pos = codec.message(WHEEL_POSITION)
        sig = pos.get_signal_by_name("LeftWheelPosition")
        self._pos_lsb, self._pos_mod = float(sig.scale), 1 << sig.length
        self._pos_counts: tuple[int, int] | None = None
        self.wheel_positions: tuple[float, float] | None = None    # unwrapped (rad)
        self.watchdog_seen = False
        self.tx_counter: dict[int, int] = {}
        self.tx_last: dict[int, bytes] = {}
        self.tx_time: dict[int, float] = {}      # bus time (monotonic) of our latest frame per identifier
        self.error: Exception | None = None
        self.received = 0
        self._prev: tuple[float, float, float] | None = None     # the latest frame's (stamp, bus time, handled)
        self.clock_steps = 0
        self.lag = math.inf                      # s: the latest frame's bus time to its handling
        self.lag_max = 0.0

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
        """Seconds the receiving thread ran behind the bus at the latest frame it
        handled (inf before any)."""
        return self.lag

    def _bus_time(self, stamp: float, now: float) -> float:
        """A frame's bus time on the monotonic clock (``now``: its handling; see the
        class for the rule)."""
        if not (isinstance(stamp, (int, float)) and math.isfinite(stamp) and stamp > 0):
            self._prev = None
            return now                           # an interface without timestamps
        prev = self._prev
        if prev is None:
            t = now                              # the first frame: the thread is not behind yet
        else:
            p_stamp, p_t, p_now = prev
            ds, dm = stamp - p_stamp, now - p_now
            if ds < -self.STAMP_TOLERANCE_S or ds > (now - p_t) + self.STAMP_TOLERANCE_S:
                self.clock_steps += 1            # the stamping clock was stepped: keep the lag
                t = now - (p_now - p_t)
            else:
                t = min(p_t + max(ds, 0.0) + self.DRIFT * dm, now)
        self._prev = (stamp, t, now)
        return t

    def expected_period(self, fid: int) -> float | None:
        return expected_period(self.codec, fid, self.period_s)

    def measured_period(self, fid: int) -> float | None:
        """The median interval of ``fid``'s recent applied frames (None before two)."""
        f = self.fb.get(fid)
        return f.period() if f is not None else None

    def period(self, fid: int) -> float | None:
        """The feedback period of ``fid`` for the counters' re-synchronisation: the
        longer of the expected and the measured one (a controller slower than its DBC
        must not have its counter jumps re-synchronised at once)."""
        known = [p for p in (self.expected_period(fid), self.measured_period(fid)) if p is not None]
        return max(known) if known else None

    def stale_after(self, fid: int) -> float:
        """Seconds after which the latest applied frame of ``fid`` is stale: the
        timeout, which the link checks is at least STALE_PERIODS of the expected
        period (``CanLink``), so it is never widened behind the user's back."""
        return self.timeout_s

    def _e2e(self, fid: int, c: int, t: float) -> bool:
        """The counter rule (see the class); ``t``: the frame's bus time."""
        last = self._counters.get(fid)
        if last is not None:
            step = counter_step(last, c)
            if step != 1:
                self.counter_gaps += 1
            if step == 0:                        # never applied, even after a silence: a frozen
                self.repeats += 1                # sender repeating its last frame goes stale
                return False
            if step > 2:
                self.jumps += 1
                p = self.period(fid)
                quiet = self.timeout_s if p is None else self.RESYNC_PERIODS * p
                if t - self._applied[fid] <= quiet:
                    return False
                # nothing applied for RESYNC_PERIODS periods: re-synchronised on this frame
                # (the motor node after its watchdog)
        self._counters[fid] = c
        return True

    def on_message_received(self, msg: can.Message) -> None:
        self.received += 1
        now = time.monotonic()
        t = self._bus_time(msg.timestamp, now)
        self.lag = now - t
        if self.lag > self.lag_max:
            self.lag_max = self.lag
        fid = msg.arbitration_id
        if msg.is_extended_id:
            return
        if fid in COMMAND_IDS and len(msg.data) == 8:
            with self.lock:                       # our own frames as they went out
                self.tx_counter[fid] = msg.data[6] & 0x0F
                self.tx_last[fid] = bytes(msg.data)
                self.tx_time[fid] = t
            return
        if fid not in FEEDBACK_IDS and fid not in SONAR:
            return
        try:
            sig = self.codec.decode(fid, bytes(msg.data), msg.dlc)
        except FrameError:
            self.bad += 1
            return
        with self.lock:
            if not self._e2e(fid, int(sig["AliveCounter"]), t):
                return
            prev = self._applied.get(fid)
            self._applied[fid] = t
            if fid in SONAR:
                k = SONAR.index(fid)
                for i in range(4):
                    r = float(sig[f"Range{4 * k + i}"])
                    self.sonar[4 * k + i] = math.inf if r >= SONAR_NO_ECHO - 1e-9 else r
                self.sonar_time[fid] = t
                self.sonar_frames += 1
                return
            f = self.fb[fid]
            if prev is not None and t > prev:
                f.intervals.append(t - prev)
            f.signals, f.time = sig, t
            f.frames += 1
            self.frames += 1
            if fid == WHEEL_POSITION:
                self._unwrap(sig["LeftWheelPosition"], sig["RightWheelPosition"])
            if "Status" in sig:
                f.node_status(int(sig["Status"]), int(sig["RejectedFrames"]))
                self.watchdog_seen = self.watchdog_seen or f.trips > 0

    def _unwrap(self, left: float, right: float) -> None:
        counts = (round(left / self._pos_lsb), round(right / self._pos_lsb))
        if self._pos_counts is None:
            self.wheel_positions = (float(left), float(right))
        else:
            m, half = self._pos_mod, self._pos_mod // 2
            self.wheel_positions = tuple(
                p + (((c - c0 + half) % m) - half) * self._pos_lsb
                for p, c, c0 in zip(self.wheel_positions, counts, self._pos_counts))
        self._pos_counts = counts

    def frame(self, fid: int) -> tuple[dict, float | None]:
        """The latest applied signals of one feedback identifier and their bus time
        (monotonic; None before the first)."""
        with self.lock:
            f = self.fb[fid]
            return dict(f.signals), f.time

    def positions(self) -> tuple[float | None, float | None, float | None]:
        """The unwrapped wheel positions and the pan angle (None before their frames)."""
        with self.lock:
            wp, pan = self.wheel_positions, self.fb[PAN_FEEDBACK].signals.get("PanAngle")
        return (None, None, pan) if wp is None else (wp[0], wp[1], pan)

    def sonar_snapshot(self) -> tuple[np.ndarray, float | None]:
        """The 16 ranges (inf: no echo) and the time of the oldest of their 4 frames
        (None until each has arrived once)."""
        with self.lock:
            t = min(self.sonar_time.values()) if len(self.sonar_time) == len(SONAR) else None
            return self.sonar.copy(), t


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
        runs behind (a loaded machine: seconds in the emulated VM), a stale echo would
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
            if last < 0 or echo[fid] == (last + 1) % 16:                 # none yet, or the echo shows it out
                out[fid] = echo[fid]
            else:
                out[fid] = (last + 1) % 16 if sent else last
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
