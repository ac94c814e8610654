"""Command frames on a fixed schedule, and the bus recording.

``PeriodicSender`` sends every identifier's current payload once per period, back
to back. On SocketCAN it uses the kernel's broadcast manager (``send_periodic``, one
task per identifier) and changes the data with ``modify_data``; elsewhere a thread
sends on absolute deadlines.

Phase lock: the first ``WARMUP`` updates go out as they come (the loop's first
ticks are slow); then the schedule is placed ``lead_s`` after the loop's updates, so each
update lands ``lead_s`` before the transmission that carries it. The loop runs on
absolute deadlines too, so the two stay in step; when an update lands less than
lead_s/4 before the next transmission, or in the half period after the one it was
meant for (the loop ran late), the schedule is moved to ``lead_s`` after that
update instead of repeating counters or adding a period of delay. A period without any update re-sends the same payload: the receiver sees
a repeated counter, which the E2E rule (``drivers.can.e2e``) refuses.

Re-phasing on the broadcast manager stops the tasks and creates new ones at the new
phase, in a thread of its own; an update that comes meanwhile is kept as the payload
and the new tasks start with the latest one (never lost, never an error). Failures
of any of the three threads that send (the loop's, the deadline thread, the task
creation) are recorded under the lock and stay recorded until the loop takes them
(``take_error``); a later success does not erase them.
"""

from __future__ import annotations

import threading
import time

import can


def is_socketcan(bus) -> bool:
    """A python-can SocketCAN bus: the kernel's broadcast manager and filters."""
    return type(bus).__name__ == "SocketcanBus"


class PeriodicSender:
    def __init__(self, bus, period: float, ids: tuple[int, ...], use_bcm: bool | None = None, lead_s: float = 0.03,
                 clock=time.monotonic):
        self.bus = bus
        self.period = period
        self.ids = ids
        self.lead = min(lead_s, period / 2)
        self.use_bcm = is_socketcan(bus) if use_bcm is None else use_bcm
        self.clock = clock
        self.payload: dict[int, bytes] = {}
        self.tasks: dict[int, object] = {}
        self.error: Exception | None = None
        self.errors = 0
        self.sent_periods = 0
        self.updates = 0
        self.rephased = 0
        self.deviations: list[float] = []        # thread mode: send time − ideal time (s)
        self._lock = threading.Lock()
        self._bcm_lock = threading.RLock()      # BCM task creation against stop
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0: float | None = None             # time of transmission 0 of the current phase
        self._t_update: float | None = None      # time of the latest update
        self._read_at: float | None = None       # when the schedule last read the payload to send
        self._bcm_gen = 0

    def _msg(self, fid: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def _next_fire(self, now: float, t0: float | None = None) -> float:
        """The schedule's first transmission at or after ``now``, its phase at ``t0``
        (the current phase's start unless given)."""
        t0 = self.t0 if t0 is None else t0
        k = max(0, -int(-(now - t0) // self.period))          # ceil
        return t0 + k * self.period

    def latest_sent(self, seen: float | None = None) -> bool:
        """Whether the latest update's payload has gone out, without a current bus echo
        (unsure: False, so the caller repeats a counter rather than skip one).

        Warm-up updates went out at once. The schedule's own reading of the payload
        sends it: the thread's at each deadline, the broadcast manager's when its tasks
        are created (the kernel sends at once, STARTTIMER implying TX_ANNOUNCE). While
        the tasks are being created nothing of the new phase is out. Otherwise data
        handed to the kernel (``modify_data``) goes out at the schedule's next
        transmission, which must lie between the hand-over and now, half a lead clear
        of both. The kernel re-arms each period from when it fired, so a late timer
        shifts every later transmission: the phase is anchored on ``seen``, the bus
        time of the latest frame of the schedule the echo showed, when that is later
        than the tasks' start. A timer late since then can still make this wrong; the
        receiver then sees a step of 2 (one frame lost, inside the E2E window)."""
        t = self._t_update
        if t is None or self.t0 is None:
            return True
        if self._read_at is not None and self._read_at > t:
            return True
        if not self.use_bcm or not self.tasks:
            return False
        anchor = self.t0 if seen is None else max(self.t0, seen)
        margin = 0.5 * self.lead
        return self._next_fire(t + margin, anchor) < self.clock() - margin

    def take_error(self) -> Exception | None:
        """The first failure recorded since the last call (by any thread), cleared."""
        with self._lock:
            err, self.error = self.error, None
            return err

    WARMUP = 2    # the loop's first ticks are slow (first frames, first detections): sent as they come

    def update(self, payload: dict[int, bytes]) -> None:
        now = self.clock()
        if self.t0 is None and self.updates < self.WARMUP:
            with self._lock:
                self.payload = dict(payload)
                self._t_update = self.clock()
                self.updates += 1
            try:
                self.send_now(payload, timeout=0.02)
            except (can.CanError, OSError) as exc:
                self._fail(exc)
                return
            with self._lock:
                self.sent_periods += 1
            return
        with self._lock:
            # the time of the hand-over, under the lock the schedule reads the payload
            # with: a read stamped later read this payload
            self.payload = dict(payload)
            self._t_update = self.clock()
            self.updates += 1
            first = self.t0 is None
            ahead = None if first else self._next_fire(now) - now
            # too close to its transmission (it could miss it), or just after the one it
            # was meant for (missed: that frame was a repeat)
            late = not first and (ahead < 0.25 * self.lead or ahead > 0.5 * self.period + self.lead)
            if first or late:
                self.t0 = now + self.lead
                self.rephased += late
        if self.use_bcm:
            if first or late:
                self._restart_bcm()
            else:
                # python-can's modify_data sets the kernel task up again: never after stop()
                with self._bcm_lock:
                    if self._stop.is_set():
                        return
                    if not self.tasks:
                        # the tasks are being created again (a re-phase): they start with the
                        # latest payload, this one (read under this lock, after it was set)
                        return
                    for fid, data in payload.items():
                        try:
                            self.tasks[fid].modify_data(self._msg(fid, data))
                        except Exception as exc:          # any: recorded for the loop, never raised here
                            self._fail(exc)
                    with self._lock:
                        self._t_update = self.clock()     # in the kernel from now on
        elif first:
            self._thread = threading.Thread(target=self._run, daemon=True, name="can-tx")
            self._thread.start()
        elif late:
            self._wake.set()

    def _fail(self, exc: Exception) -> None:
        """Record a failure (any thread; never while holding ``_lock``). The first one
        not yet taken is kept: a later failure or success does not replace it."""
        with self._lock:
            if self.error is None:
                self.error = exc
            self.errors += 1

    # -- kernel broadcast manager --------------------------------------------------------
    def _stop_tasks(self) -> None:
        with self._bcm_lock:
            for t in self.tasks.values():
                try:
                    t.stop()
                except (can.CanError, OSError):
                    pass
            self.tasks = {}

    def _restart_bcm(self) -> None:
        with self._bcm_lock:
            self._stop_tasks()
            self._bcm_gen += 1
        threading.Thread(target=self._start_bcm, args=(self._bcm_gen,), daemon=True, name="can-bcm-start").start()

    def _start_bcm(self, gen: int) -> None:
        try:
            self._create_tasks(gen)
        except Exception as exc:                  # this thread's end is recorded, never silent
            self._fail(exc)

    def _create_tasks(self, gen: int) -> None:
        delay = self.t0 - self.clock()
        if delay > 0:
            time.sleep(delay)
        # created under the lock that stop() takes: a stop that comes while the tasks are
        # being created finds them and ends them, one that came before is seen here;
        # without it the kernel could go on sending run frames after the stop frames
        with self._bcm_lock:
            if gen != self._bcm_gen or self._stop.is_set():
                return
            with self._lock:
                payload = dict(self.payload)
                start = self.clock()
            tasks = {}
            try:
                for fid in self.ids:
                    tasks[fid] = self.bus.send_periodic(self._msg(fid, payload[fid]), self.period)
            except Exception as exc:
                for t in tasks.values():          # none half-started
                    try:
                        t.stop()
                    except Exception:
                        pass
                self._fail(exc)
                return
            with self._lock:
                # the phase is where the kernel put it (each task sends as it starts), not
                # where it was asked for: the thread can wake late
                self.t0 = max(self.t0, start)
                self._read_at = start             # the payload read above went out at once
                latest = dict(self.payload)       # an update that came while they were created
            if latest != payload:
                for fid, data in latest.items():
                    try:
                        tasks[fid].modify_data(self._msg(fid, data))
                    except Exception as exc:
                        self._fail(exc)
                with self._lock:
                    self._t_update = self.clock()
            self.tasks = tasks

    # -- absolute deadlines ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._deadlines()
        except Exception as exc:                  # this thread's end is recorded, never silent
            self._fail(exc)

    def _deadlines(self) -> None:
        k = 0
        t0 = self.t0
        while not self._stop.is_set():
            if self.t0 != t0:                     # re-phased by a late update
                t0, k = self.t0, 0
            ideal = t0 + k * self.period
            delay = ideal - self.clock()
            if delay > 0:
                self._wake.clear()
                if self._wake.wait(delay):
                    continue                      # new phase: recompute
            if self._stop.is_set():
                break
            with self._lock:
                payload = dict(self.payload)
                self._read_at = self.clock()
            sent_at = self.clock()
            try:
                for fid in self.ids:
                    self.bus.send(self._msg(fid, payload[fid]), timeout=0.02)
            except (can.CanError, OSError) as exc:
                self._fail(exc)              # kept until the loop takes it: a later success does not erase it
            self.deviations.append(sent_at - ideal)
            self.sent_periods += 1
            k += 1
            behind = int((self.clock() - t0) / self.period) + 1
            if behind > k + 1:              # fell more than a period behind: skip, never burst
                k = behind

    def send_now(self, payload: dict[int, bytes], timeout: float = 0.05) -> None:
        """Immediate, outside the schedule (stop frames)."""
        for fid, data in payload.items():
            self.bus.send(self._msg(fid, data), timeout=timeout)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        with self._bcm_lock:
            self._bcm_gen += 1
            self._stop_tasks()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


class FlushingLogger(can.Listener):
    """python-can's candump ``-L`` writer (``can.CanutilsLogWriter``). While the
    receiving thread keeps up with the bus (``behind()``, the seconds it ran behind at
    this frame, at most ``CURRENT_S``) every frame is flushed as it is written, so that
    a run killed outright leaves every frame it had handled on disk; an interrupted
    run's close() flushes the rest. A thread that has fallen behind flushes at most
    every ``FLUSH_S``: a flush is a write(2), which on a slow machine costs more than the
    rest of a frame's handling, so flushing each frame would keep that thread from ever
    catching up; and a kill then loses the frames still queued in the socket anyway.
    ``behind``: the link's feedback listener's measure (monotonic, robust to a stepped
    or foreign stamping clock); without it every frame is flushed."""

    CURRENT_S = 0.02
    FLUSH_S = 0.05

    def __init__(self, path, channel: str, behind=None, clock=time.monotonic):
        self.writer = can.CanutilsLogWriter(str(path), channel=channel)
        self.frames = 0
        self.flushes = 0
        self.behind = behind
        self.clock = clock
        self._flushed = -float("inf")

    def on_message_received(self, msg: can.Message) -> None:
        self.writer.on_message_received(msg)
        self.frames += 1
        now = self.clock()
        if self.behind is None or self.behind() <= self.CURRENT_S or now - self._flushed >= self.FLUSH_S:
            self.writer.file.flush()
            self.flushes += 1
            self._flushed = now

    def stop(self) -> None:
        self.writer.stop()
