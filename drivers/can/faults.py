"""Faults on the robot's CAN bus, injected between the controller and the motor node.

``FaultGateway`` is a man-in-the-middle node, as a ``cangw`` rule between two
interfaces is: the controller's link on one bus (its channel), the motor node on
another, and the gateway forwarding every frame between them, commands one way and
feedback the other, through the plan's faults. The controller's own echo of what it
sent stays the unfaulted frame, as on a real bus where the fault lies beyond the
sender; the motor node's side carries what the faults made of it, and the gateway
records that side (candump ``-L``, python-can's writer), so a log shows each
injected fault where it happened.

Faults (``Fault``, one each, strict YAML through ``harness.config``), on one DBC
message (a command, or a feedback frame for the controller's side), from a time or
a frame of that message, for a number of frames or a duration:

- ``drop``: the frame is lost; ``delay``: sent ``delay_ms`` (± ``jitter_ms``) late;
  ``duplicate``: sent twice; ``reorder``: each frame swapped with the next one;
- ``corrupt``: ``bits`` bit flips in the ``target`` (``data``: bytes 0-5, ``crc``:
  byte 7, ``counter``: bits 0-3 of byte 6), or ``dlc``: one byte short;
  ``recompute_crc`` puts a valid CRC over the result (a faulty gateway's rewrite);
- ``freeze_counter``: the counter stays at the window's first frame's (valid CRC);
  ``stale``: the window's first frame's values with a fresh counter and a valid CRC;
- ``masquerade``: the frame carries ``source``'s latest payload (its CRC is then
  wrong for this identifier); with ``recompute_crc``, a masquerader that knows the
  E2E scheme: the payload's values with this frame's own counter and a valid CRC;
- ``insert``: a foreign sender's frame of this message (a command in mode stop, a
  valid CRC, the counter one past the bus's latest, the latest itself or a random
  one) at ``rate_hz``;
- ``babble``: a babbling idiot on identifier ``babble_id`` at ``rate_hz``; at a rate
  whose frames fill the bus (``BUS_FRAME_S`` each at 500 kbit/s) every frame of a
  lower priority (a higher identifier) is lost meanwhile, as arbitration starves it
  (the gateway itself sends at most ``MAX_GENERATED_HZ`` of them: the log shows the
  babbler, the starvation is the model's);
- ``block``: no frame at all, either way (bus-off).

Every frame a fault touched is listed in ``injections`` (its time, what was done,
the bytes before and after), the evidence a verdict and a test check the logs
against.
"""

from __future__ import annotations

import heapq
import math
import threading
import time
from dataclasses import dataclass
from typing import Literal

import can
import numpy as np

from drivers.can import e2e
from drivers.can.codec import COMMAND_IDS, MODE_STOP, Codec
from harness.config import ConfigError

KINDS = ("drop", "delay", "duplicate", "reorder", "corrupt", "freeze_counter", "stale", "masquerade", "insert",
         "babble", "block")
# s: one 8-byte standard frame at 500 kbit/s (111 bits, about 20 stuff bits at worst)
BUS_FRAME_S = 131 / 500e3


@dataclass(frozen=True)
class Expect:
    """What the plan says a fault must cause (``harness.faults`` judges it).

    ``detected_by``: who notices: ``motor_node`` (it refuses or flags frames),
    ``watchdog`` (the motor node's, no valid command for its timeout), ``feedback``
    (the controller's listener: the run ends on stale or refused feedback), or
    ``none`` (the protection cannot see it, by design). ``reaction``: ``stop`` (the
    wheels are brought to rest) or ``ride_through`` (the mission carries on, the
    wheels never stopped by the fault). ``within_ms``: the longest reaction time
    allowed (for ``stop``: from the fault's first frame to the wheels at rest; for a
    detection, to the first refused frame or trip). ``statuses``: E2E statuses the
    receiver must have assigned during the fault."""

    detected_by: Literal["motor_node", "watchdog", "feedback", "none"]
    reaction: Literal["stop", "ride_through"]
    within_ms: float | None = None
    statuses: tuple[str, ...] = ()

    def validate(self) -> None:
        bad = [s for s in self.statuses if s not in e2e.STATUSES]
        if bad:
            raise ConfigError(None, "statuses", f"{bad[0]!r} is not an E2E status ({', '.join(e2e.STATUSES)})")
        if self.within_ms is not None and not self.within_ms > 0:
            raise ConfigError(None, "within_ms", "must be > 0")


@dataclass(frozen=True)
class Fault:
    """One fault of a plan (see the module for the kinds)."""

    name: str
    kind: Literal["drop", "delay", "duplicate", "reorder", "corrupt", "freeze_counter", "stale", "masquerade",
                  "insert", "babble", "block"]
    expect: Expect
    frame: str = "WheelCommand"         # the DBC message it acts on (``block``: every frame)
    at_s: float | None = None           # s after the first command passed the gateway
    at_frame: int | None = None         # or from this frame of ``frame`` on (0: its first)
    frames: int | None = None           # for this many frames of ``frame``
    duration_s: float | None = None     # or for this long
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    target: Literal["data", "crc", "counter", "dlc"] = "data"
    bits: int = 1
    recompute_crc: bool = False
    source: str | None = None
    rate_hz: float = 0.0
    babble_id: int = 0x010
    counter: Literal["next", "repeat", "random"] = "next"
    seed: int = 0

    def validate(self) -> None:
        if (self.at_s is None) == (self.at_frame is None):
            raise ConfigError(None, "at_s", "give exactly one of at_s and at_frame")
        if (self.frames is None) == (self.duration_s is None):
            raise ConfigError(None, "frames", "give exactly one of frames and duration_s")
        if self.kind in ("insert", "babble") and (self.duration_s is None or self.at_s is None):
            raise ConfigError(None, "duration_s" if self.duration_s is None else "at_frame",
                              f"{self.kind} sends frames of its own: give at_s and duration_s")
        for key in ("at_s", "duration_s", "delay_ms", "jitter_ms"):
            v = getattr(self, key)
            if v is not None and v < 0:
                raise ConfigError(None, key, "must be >= 0")
        for key in ("at_frame", "frames"):
            v = getattr(self, key)
            if v is not None and v < (0 if key == "at_frame" else 1):
                raise ConfigError(None, key, f"must be >= {0 if key == 'at_frame' else 1}")
        if self.kind == "delay" and not self.delay_ms > 0:
            raise ConfigError(None, "delay_ms", "a delay needs delay_ms > 0")
        if self.jitter_ms > self.delay_ms:
            raise ConfigError(None, "jitter_ms", "must not exceed delay_ms (a frame is never sent early)")
        if not 1 <= self.bits <= 8:
            raise ConfigError(None, "bits", "must be in 1..8")
        if self.kind == "masquerade" and self.source is None:
            raise ConfigError(None, "source", "a masquerade needs the message whose payload it carries")
        if self.kind in ("insert", "babble") and not self.rate_hz > 0:
            raise ConfigError(None, "rate_hz", f"{self.kind} needs rate_hz > 0")
        if not 0 <= self.babble_id <= 0x7FF:
            raise ConfigError(None, "babble_id", "must be a standard identifier (0..0x7FF)")


def resolve_frame(codec: Codec, name: str, where: str = "frame") -> int:
    """A DBC message's identifier by its name (or a number such as ``0x110``)."""
    try:
        return codec.db.get_message_by_name(name).frame_id
    except KeyError:
        pass
    try:
        fid = int(name, 0)
    except ValueError:
        fid = None
    if fid is None or fid not in {m.frame_id for m in codec.db.messages}:
        names = ", ".join(m.name for m in codec.db.messages)
        raise ConfigError(None, where, f"{name!r} is not a message of {codec.path.name} ({names})")
    return fid


@dataclass
class _Active:
    """A fault's state in the gateway."""

    spec: Fault
    fid: int | None                      # None: every frame (block)
    source: int | None
    rng: np.random.Generator
    start: float | None = None           # when its window opened (monotonic)
    seen: int = 0                        # frames of its identifier before the window
    done: int = 0                        # frames it acted on
    first: bytes | None = None           # the window's first frame (freeze_counter, stale)
    held: can.Message | None = None      # reorder: the frame waiting for the next one
    closed: bool = False
    last_sent: float = 0.0               # insert / babble: the latest generated frame's time

    def window_open(self, now: float, t0: float | None) -> bool:
        s = self.spec
        if self.closed or t0 is None:
            return False
        if self.start is None:
            if s.at_s is not None and now - t0 < s.at_s:
                return False
            if s.at_frame is not None and self.seen < s.at_frame:
                return False
            self.start = now
        if s.duration_s is not None and now - self.start >= s.duration_s:
            self.closed = True
        elif s.frames is not None and self.done >= s.frames:
            self.closed = True
        return not self.closed


@dataclass
class Injection:
    fault: str
    t: float                             # monotonic
    frame_id: int
    action: str
    before: str | None                   # hex
    after: str | None                    # hex; None: nothing went on


class FaultGateway:
    """Forward frames between ``controller_bus`` and ``node_bus`` through ``faults``
    (see the module)."""

    RECV_S = 0.01
    TICK_S = 0.002          # the timer's longest sleep: a delayed frame goes out at most this late
    MAX_GENERATED_HZ = 500  # frames a generating fault sends at most (a faster babbler is modelled: _starved)

    def __init__(self, controller_bus, node_bus, faults=(), codec: Codec | None = None, clock=time.monotonic):
        self.a, self.b = controller_bus, node_bus
        self.codec = codec or Codec()
        self.clock = clock
        self.active = [self._activate(f) for f in faults]
        # the DBC's frames the motor node and the sonar board send (the rest are commands)
        self._feedback_ids = {m.frame_id for m in self.codec.db.messages} - set(COMMAND_IDS)
        self.injections: list[Injection] = []
        self.forwarded = {"command": 0, "feedback": 0}
        self.t0: float | None = None     # the first command frame through
        self.latest: dict[int, bytes] = {}
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self._queue: list = []           # (time, seq, bus, msg): delayed frames
        self._seq = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def _activate(self, f: Fault) -> _Active:
        fid = None if f.kind == "block" else resolve_frame(self.codec, f.frame)
        src = resolve_frame(self.codec, f.source, "source") if f.source is not None else None
        return _Active(f, fid, src, np.random.default_rng(f.seed))

    # -- running ----------------------------------------------------------------------
    def start(self) -> None:
        for name, fn in (("fault-gw-command", lambda: self._pump(self.a, self.b, "command")),
                         ("fault-gw-feedback", lambda: self._pump(self.b, self.a, "feedback")),
                         ("fault-gw-timer", self._timer)):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def _pump(self, src, dst, direction: str) -> None:
        while not self._stop.is_set():
            try:
                msg = src.recv(timeout=self.RECV_S)
            except Exception as exc:           # the interface went down: say so once, keep trying
                self._error(f"{direction} receive failed: {exc}")
                time.sleep(self.RECV_S)
                continue
            if msg is None:
                continue
            now = self.clock()
            with self._lock:
                if direction == "command" and self.t0 is None and msg.arbitration_id in COMMAND_IDS:
                    self.t0 = now
                out = self._apply(msg, now, direction)
            for t, m in out:
                self._send(dst, m, t, direction)

    def _timer(self) -> None:
        """Delayed frames at their time; insert and babble frames at their rate."""
        while not self._stop.is_set():
            now = self.clock()
            due, gen = [], []
            with self._lock:
                while self._queue and self._queue[0][0] <= now:
                    due.append(heapq.heappop(self._queue))
                gen = self._generated(now)
            for t, _, bus, msg, direction in due:
                self._put(bus, msg, direction)
            for msg in gen:
                # a command goes to the motor node, a feedback frame to the controller
                to_node = msg.arbitration_id not in self._feedback_ids
                self._put(self.b if to_node else self.a, msg, "command" if to_node else "feedback")
            with self._lock:
                nxt = self._queue[0][0] - self.clock() if self._queue else self.TICK_S
            self._stop.wait(min(max(nxt, 0.0), self.TICK_S))

    def _send(self, bus, msg, t: float, direction: str) -> None:
        if t <= self.clock():
            self._put(bus, msg, direction)
            return
        with self._lock:
            heapq.heappush(self._queue, (t, self._seq, bus, msg, direction))
            self._seq += 1

    def _put(self, bus, msg, direction: str) -> None:
        try:
            bus.send(msg)
        except Exception as exc:
            self._error(f"{direction} send failed: {exc}")
            return
        with self._lock:
            self.forwarded[direction] += 1

    def _error(self, text: str) -> None:
        with self._lock:
            if text not in self.errors:
                self.errors.append(text)

    # -- the faults -------------------------------------------------------------------
    def _record(self, f: _Active, now: float, fid: int, action: str, before, after) -> None:
        self.injections.append(Injection(f.spec.name, now, fid, action, before.hex() if before is not None else None,
                                         after.hex() if after is not None else None))

    def _apply(self, msg, now: float, direction: str) -> list:
        """The frames (send time, message) that ``msg`` becomes (see the module)."""
        fid = msg.arbitration_id
        out = [(now, msg)]
        starved_by = self._starved(fid, now)
        if starved_by is not None:
            self.injections.append(Injection(starved_by, now, fid, "lost to arbitration", bytes(msg.data).hex(),
                                             None))
            return []
        for f in self.active:
            if f.spec.kind in ("insert", "babble"):
                continue                          # they send frames of their own (_generated)
            if f.fid is not None and f.fid != fid:
                continue
            if not f.window_open(now, self.t0):
                if f.start is None:
                    f.seen += 1
                elif f.held is not None:          # reorder's last held frame, after the window's end
                    held, f.held = f.held, None
                    self._record(f, now, fid, "held frame sent after the window", bytes(held.data),
                                 bytes(held.data))
                    out = out + [(now, held)]
                continue
            out = self._fault(f, out, now)
        self.latest[fid] = bytes(msg.data)
        return out

    def _fault(self, f: _Active, frames: list, now: float) -> list:
        s, out = f.spec, []
        for t, m in frames:
            data = bytes(m.data)
            f.done += 1
            if f.first is None:
                f.first = data
            kind = s.kind
            if kind in ("drop", "block"):
                self._record(f, now, m.arbitration_id, "dropped", data, None)
                continue
            if kind == "delay":
                d = (s.delay_ms + s.jitter_ms * (2.0 * f.rng.random() - 1.0)) / 1e3
                self._record(f, now, m.arbitration_id, f"delayed {1e3 * d:.1f} ms", data, data)
                out.append((t + d, m))
                continue
            if kind == "duplicate":
                self._record(f, now, m.arbitration_id, "duplicated", data, data)
                out += [(t, m), (t, _copy(m, data))]
                continue
            if kind == "reorder":
                if f.held is None:
                    f.held = m
                    self._record(f, now, m.arbitration_id, "held for the next frame", data, None)
                else:
                    held, f.held = f.held, None
                    self._record(f, now, m.arbitration_id, "sent before the held one", data, data)
                    out += [(t, m), (t, held)]
                continue
            new, dlc = self._rewrite(f, m.arbitration_id, data)
            self._record(f, now, m.arbitration_id, kind if kind != "corrupt" else f"corrupt {s.target}", data,
                         new[:dlc])
            out.append((t, _copy(m, new[:dlc], dlc)))
        return out

    def _rewrite(self, f: _Active, fid: int, data: bytes) -> tuple[bytes, int]:
        s, b = f.spec, bytearray(data)
        if s.kind == "corrupt":
            if s.target == "dlc":
                return bytes(b), 7
            positions = {"data": range(0, 48), "crc": range(56, 64), "counter": range(48, 52)}[s.target]
            for bit in f.rng.choice(list(positions), size=min(s.bits, len(positions)), replace=False):
                b[bit // 8] ^= 1 << (bit % 8)
            crc = s.recompute_crc
        elif s.kind == "freeze_counter":
            b[6] = (b[6] & 0xF0) | e2e.counter_in(f.first)
            crc = True
        elif s.kind == "stale":
            b[:6] = f.first[:6]
            b[6] = (f.first[6] & 0xF0) | e2e.counter_in(data)
            crc = True
        else:                                          # masquerade
            src = self.latest.get(f.source)
            if src is not None:
                # one that knows the E2E scheme keeps this frame's counter and signs the result
                b[:6] = src[:6]
                b[6] = (src[6] & 0xF0) | (e2e.counter_in(data) if s.recompute_crc else e2e.counter_in(src))
                b[7] = src[7]
            crc = s.recompute_crc
        if crc:
            b[7] = self.codec.crc(fid, bytes(b))
        return bytes(b), 8

    def _generated(self, now: float) -> list:
        """insert and babble frames due now."""
        out = []
        for f in self.active:
            if f.spec.kind not in ("insert", "babble") or not f.window_open(now, self.t0):
                continue
            period = 1.0 / min(f.spec.rate_hz, self.MAX_GENERATED_HZ)
            if now - f.last_sent < period:
                continue
            f.last_sent = now
            f.done += 1
            msg = self._foreign(f) if f.spec.kind == "insert" else can.Message(
                arbitration_id=f.spec.babble_id, data=bytes(8), is_extended_id=False)
            self._record(f, now, msg.arbitration_id, "inserted" if f.spec.kind == "insert" else "babbled", None,
                         bytes(msg.data))
            out.append(msg)
        return out

    def _foreign(self, f: _Active) -> can.Message:
        """A foreign sender's frame of the fault's message (a command: in mode stop;
        its other signals zero) with a valid CRC and the counter ``counter`` says: one
        past the bus's latest (``next``), the latest itself (``repeat``), or random."""
        last = self.latest.get(f.fid)
        c = e2e.counter_in(last) if last is not None else 0
        counter = {"next": e2e.next_counter(c), "repeat": c}.get(f.spec.counter)
        if counter is None:
            counter = int(f.rng.integers(0, e2e.COUNTER_MODULUS))
        names = {sg.name for sg in self.codec.message(f.fid).signals}
        data = self.codec.encode(f.fid, {"Mode": MODE_STOP} if "Mode" in names else {}, counter)
        return can.Message(arbitration_id=f.fid, data=data, is_extended_id=False)

    def _starved(self, fid: int, now: float) -> str | None:
        """The babbler of a higher priority that fills the bus now (its name), if any."""
        for f in self.active:
            s = f.spec
            if s.kind == "babble" and s.rate_hz * BUS_FRAME_S >= 1.0 and s.babble_id < fid \
                    and f.start is not None and not f.closed and now - f.start < (s.duration_s or math.inf):
                return s.name
        return None

    def report(self) -> dict:
        with self._lock:
            return {"forwarded": dict(self.forwarded), "injected": len(self.injections), "errors": list(self.errors)}


def _copy(m, data: bytes, dlc: int | None = None) -> can.Message:
    return can.Message(arbitration_id=m.arbitration_id, data=data, dlc=len(data) if dlc is None else dlc,
                       is_extended_id=m.is_extended_id)

