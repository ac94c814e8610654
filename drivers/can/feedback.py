"""The controller's view of the motor node and the sonar board: their feedback frames
as they arrive on the bus, each identifier on its own (``FeedbackListener``), and the
counters of our own command frames as the bus echoed them.

A frame is applied only under the E2E rules (``drivers.can.e2e``), with this
receiver's re-synchronisation (see the listener). Feedback is kept per frame: its
signals, its bus time on the monotonic clock and its measured period, so that the
link (``drivers.can.link``) can fail a run on one stale frame however many others
still arrive.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import can
import numpy as np

from drivers.can import e2e
from drivers.can.codec import (COMMAND_IDS, PAN_FEEDBACK, SONAR, SONAR_NO_ECHO, STATUS_WATCHDOG, WHEEL_POSITION,
                               WHEEL_SPEED, Codec, FrameError)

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
        tripped = bool(status & STATUS_WATCHDOG)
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

    A frame is applied under the E2E rules the motor node applies to the commands
    (``drivers.can.e2e``: DLC 8, the CRC, a counter step of 1 or 2). Refused and
    counted: a bad CRC or length (``bad``), a repeat (``repeats``), a jump (``jumps``);
    a step of 2 is applied; every step other than 1 counts in ``counter_gaps``. The
    re-synchronisation after a jump, this receiver's: nothing is applied until a
    frame's counter is again 1 or 2 past the last applied one, or until the identifier
    has had no frame applied for ``RESYNC_PERIODS`` of its periods (as the motor node
    after its watchdog); then the next frame with a counter other than the last
    applied one is applied and its counter adopted. A repeat is never applied, even
    then: a sender stuck on one frame goes stale.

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
    STATUS_KEPT = 8192         # frames' statuses kept (about 25 s of the motor node's 300 frames a second)
    RESYNC_PERIODS = e2e.WATCHDOG_PERIODS  # periods without an applied frame before its counter re-synchronises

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
        # (bus time, identifier, E2E status) of the latest feedback and sonar frames, by the
        # counter's step alone (a jump this receiver re-synchronises on still shows as one)
        self.statuses: collections.deque = collections.deque(maxlen=self.STATUS_KEPT)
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
            return {fid: e2e.next_counter(self.tx_counter[fid]) if fid in self.tx_counter else 0
                    for fid in COMMAND_IDS}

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
            step = e2e.counter_step(last, c)
            if step != e2e.NEXT:
                self.counter_gaps += 1
            if step == e2e.REPEAT:               # never applied, even after a silence: a frozen
                self.repeats += 1                # sender repeating its last frame goes stale
                return False
            if not e2e.step_accepted(step):      # a jump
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
                self.tx_counter[fid] = e2e.counter_in(msg.data)
                self.tx_last[fid] = bytes(msg.data)
                self.tx_time[fid] = t
            return
        if fid not in FEEDBACK_IDS and fid not in SONAR:
            return
        try:
            sig = self.codec.decode(fid, bytes(msg.data), msg.dlc)
        except FrameError:
            self.bad += 1
            self.statuses.append((t, fid, e2e.ERROR))
            return
        with self.lock:
            c = int(sig["AliveCounter"])
            self.statuses.append((t, fid, e2e.frame_status(self._counters.get(fid), c)))
            if not self._e2e(fid, c, t):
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
