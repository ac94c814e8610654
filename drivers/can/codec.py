"""The robot's CAN frames, encoded and decoded through cantools with
``configs/robot.dbc``, each with its E2E protection (``drivers.can.e2e``: the alive
counter in byte 6, the CRC in byte 7)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.can import e2e
from harness import resources
from harness.world import body_velocity, wheel_speeds  # noqa: F401 (the codec's names for them)

DBC = resources.path("configs/robot.dbc")

WHEEL_COMMAND = 0x110
PAN_COMMAND = 0x111
WHEEL_SPEED = 0x210
PAN_FEEDBACK = 0x211
WHEEL_POSITION = 0x212
SONAR = (0x220, 0x221, 0x222, 0x223)
COMMAND_IDS = (WHEEL_COMMAND, PAN_COMMAND)
VELOCITY_LSB = 0.001          # rad/s per bit of the command and speed signals
SONAR_NO_ECHO = 4.095         # m

MODE_STOP, MODE_RUN = 0, 1
STATUS_WATCHDOG, STATUS_STOPPED = 0x01, 0x02


class FrameError(ValueError):
    """A frame that must not be applied; ``kind`` is one of id, dlc, crc, counter,
    mode, range."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


@dataclass(frozen=True)
class MotorLimits:
    wheel: float      # rad/s, each wheel
    pan: float        # rad/s


class Codec:
    def __init__(self, dbc: str | Path = DBC):
        import cantools

        self.path = Path(dbc)
        self.db = cantools.database.load_file(str(self.path))
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self.crc = e2e.FrameCrc()          # crc(frame_id, data): byte 7's value for data[:7]

    def message(self, frame_id: int):
        return self._by_id[frame_id]

    def watchdog_s(self) -> float:
        """The motor node's watchdog timeout by this DBC: ``e2e.WATCHDOG_PERIODS`` of the
        command frames' cycle time (their ``GenMsgCycleTime``, the longer one)."""
        cycles = {self._by_id[f].name: self._by_id[f].cycle_time for f in COMMAND_IDS}
        missing = [name for name, ms in cycles.items() if not ms]
        if missing:
            raise ValueError(f"{self.path}: {', '.join(missing)}: no GenMsgCycleTime, which the watchdog "
                             "timeout is derived from")
        return e2e.watchdog_s(max(cycles.values()))

    def encode(self, frame_id: int, signals: dict, counter: int, strict: bool = True) -> bytes:
        """Physical signal values → 8 bytes with the counter and a valid CRC (cantools
        checks every value against the DBC's range; ``strict=False`` skips that check,
        for a caller that holds every value within those ranges itself)."""
        m = self._by_id[frame_id]
        full = {s.name: 0 for s in m.signals}
        full.update(signals)
        full["AliveCounter"] = counter % e2e.COUNTER_MODULUS
        full["CRC"] = 0
        data = bytearray(m.encode(full, scaling=True, strict=strict))
        data[7] = self.crc(frame_id, data)
        return bytes(data)

    def decode(self, frame_id: int, data: bytes, dlc: int | None = None) -> dict:
        """Validated decode (physical values); raises FrameError on a foreign
        identifier, a DLC other than 8 or a bad CRC."""
        m = self._by_id.get(frame_id)
        if m is None:
            raise FrameError("id", f"0x{frame_id:03X} is not in {self.path.name}")
        n = len(data) if dlc is None else dlc
        if n != 8 or len(data) != 8:
            raise FrameError("dlc", f"0x{frame_id:03X} has DLC {n}, expected 8")
        want = self.crc(frame_id, data)
        if data[7] != want:
            raise FrameError("crc", f"0x{frame_id:03X} CRC 0x{data[7]:02X}, expected 0x{want:02X}")
        return m.decode(bytes(data), decode_choices=False, scaling=True)


class CommandEncoder:
    """(v, ω, ϖ) → WheelCommand + PanCommand, clamped to the motor limits (never
    wrapped), each identifier with its own alive counter advanced once per new
    command period."""

    def __init__(self, codec: Codec, wheel_radius: float, wheel_separation: float, limits: MotorLimits):
        self.codec = codec
        self.r, self.s = wheel_radius, wheel_separation
        lsb_max = 32.767
        self.limits = MotorLimits(min(limits.wheel, lsb_max), min(limits.pan, lsb_max))
        self.counter = {WHEEL_COMMAND: -1, PAN_COMMAND: -1}

    def clamp(self, v: float, omega: float, varpi: float) -> tuple[float, float, float]:
        """The wheel and pan velocities that will be sent, clamped per motor."""
        if not all(math.isfinite(x) for x in (v, omega, varpi)):
            raise FrameError("range", f"non-finite command ({v}, {omega}, {varpi})")
        left, right = wheel_speeds(v, omega, self.r, self.s)
        w = self.limits.wheel
        return float(np.clip(left, -w, w)), float(np.clip(right, -w, w)), float(np.clip(varpi, -self.limits.pan,
                                                                                        self.limits.pan))

    def encode(self, v: float, omega: float, varpi: float, mode: int = MODE_RUN, counters: dict | None = None):
        """Next period's two payloads and the command they carry (before quantization):
        (wheel_data, pan_data, (v, ω, ϖ) sent). ``counters``: the counter to use per
        identifier (the caller's view of what went out); default: the previous + 1."""
        left, right, pan = self.clamp(v, omega, varpi) if mode == MODE_RUN else (0.0, 0.0, 0.0)
        for k in self.counter:
            self.counter[k] = (e2e.next_counter(self.counter[k]) if counters is None
                               else counters[k] % e2e.COUNTER_MODULUS)
        wheel = self.codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": left, "RightWheelVelocity": right,
                                                  "Mode": mode}, self.counter[WHEEL_COMMAND])
        pan_d = self.codec.encode(PAN_COMMAND, {"PanVelocity": pan, "Mode": mode}, self.counter[PAN_COMMAND])
        v_s, w_s = body_velocity(left, right, self.r, self.s)
        return wheel, pan_d, (v_s, w_s, pan)
