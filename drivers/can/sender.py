"""Command frames on a fixed schedule, and the bus recording.

``PeriodicSender`` sends every identifier's current payload once per period, back
to back. On SocketCAN it uses the kernel's broadcast manager (``send_periodic``, one
task per identifier) and changes the data with ``modify_data``; elsewhere a thread
sends on absolute deadlines. The schedule starts ``lead_s`` after the first update
and the loop's later updates arrive with the same phase, so each update lands
``lead_s`` before the next transmission. A period without an update re-sends the
same payload: the receiver sees a repeated counter, which is what the E2E rule is for.
"""

from __future__ import annotations

import threading
import time

import can


class PeriodicSender:
    def __init__(self, bus, period: float, ids: tuple[int, ...], use_bcm: bool | None = None, lead_s: float = 0.01,
                 clock=time.monotonic):
        self.bus = bus
        self.period = period
        self.ids = ids
        self.lead = min(lead_s, period / 3)
        self.use_bcm = (getattr(bus, "channel_info", "").startswith("socketcan") or
                        type(bus).__name__ == "SocketcanBus") if use_bcm is None else use_bcm
        self.clock = clock
        self.payload: dict[int, bytes] = {}
        self.tasks: dict[int, object] = {}
        self.error: Exception | None = None
        self.errors = 0
        self.sent_periods = 0
        self.updates = 0
        self.deviations: list[float] = []        # thread mode: send time − ideal time (s)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0: float | None = None

    def _msg(self, fid: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def update(self, payload: dict[int, bytes]) -> None:
        with self._lock:
            self.payload = dict(payload)
            self.updates += 1
        if self.t0 is None:
            self.t0 = self.clock() + self.lead
            if self.use_bcm:
                threading.Thread(target=self._start_bcm, daemon=True, name="can-bcm-start").start()
            else:
                self._thread = threading.Thread(target=self._run, daemon=True, name="can-tx")
                self._thread.start()
        elif self.use_bcm and self.tasks:
            for fid, data in payload.items():
                try:
                    self.tasks[fid].modify_data(self._msg(fid, data))
                except (can.CanError, OSError) as exc:
                    self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        self.error = exc
        self.errors += 1

    def _start_bcm(self) -> None:
        delay = self.t0 - self.clock()
        if delay > 0:
            time.sleep(delay)
        with self._lock:
            payload = dict(self.payload)
        try:
            for fid in self.ids:
                self.tasks[fid] = self.bus.send_periodic(self._msg(fid, payload[fid]), self.period)
        except (can.CanError, OSError) as exc:
            self._fail(exc)

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            ideal = self.t0 + k * self.period
            delay = ideal - self.clock()
            if delay > 0 and self._stop.wait(delay):
                break
            with self._lock:
                payload = dict(self.payload)
            sent_at = self.clock()
            try:
                for fid in self.ids:
                    self.bus.send(self._msg(fid, payload[fid]), timeout=0.02)
                self.error = None
            except (can.CanError, OSError) as exc:
                self._fail(exc)
            self.deviations.append(sent_at - ideal)
            self.sent_periods += 1
            k += 1
            behind = int((self.clock() - self.t0) / self.period) + 1
            if behind > k + 1:              # fell more than a period behind: skip, never burst
                k = behind

    def send_now(self, payload: dict[int, bytes], timeout: float = 0.05) -> None:
        """Immediate, outside the schedule (stop frames)."""
        for fid, data in payload.items():
            self.bus.send(self._msg(fid, data), timeout=timeout)

    def stop(self) -> None:
        self._stop.set()
        for t in self.tasks.values():
            try:
                t.stop()
            except (can.CanError, OSError):
                pass
        self.tasks = {}
        if self._thread is not None:
            self._thread.join(timeout=1.0)


class FlushingLogger(can.Listener):
    """python-can's candump ``-L`` writer (``can.CanutilsLogWriter``), flushed after
    every frame so that an interrupted run leaves a complete log."""

    def __init__(self, path, channel: str):
        self.writer = can.CanutilsLogWriter(str(path), channel=channel)
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.writer.on_message_received(msg)
        self.writer.file.flush()
        self.frames += 1

    def stop(self) -> None:
        self.writer.stop()
