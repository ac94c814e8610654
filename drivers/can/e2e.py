"""The end-to-end (E2E) protection of the robot's CAN frames, each rule stated once.

Every frame of ``configs/robot.dbc`` carries it, and every receiver checks it: the
motor node (``motor_node``) on the commands, the controller's feedback listener
(``feedback``) on the motor node's and the sonar board's frames, ``check-frames``
(``harness.canlog``) on a recording.

- **CRC**: byte 7 is CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final XOR 0xFF, not
  reflected: crccheck's ``Crc8SaeJ1850``) over the identifier's low byte, its high
  byte, then bytes 0–6. A frame whose byte 7 differs, or whose DLC is not 8, is not
  applied (``Codec.decode`` checks both).
- **Alive counter**: bits 0–3 of byte 6, per identifier; a sender advances it by one,
  mod 16, per new frame (``next_counter``). A receiver applies a frame whose counter is
  1 (``NEXT``) or 2 (``SKIP``: one frame lost) past the last applied one of its
  identifier; a repeat (0) or a jump (3 to 15) is refused, and the jumped-to counter is
  not adopted. Before any frame was applied (the first, or after the watchdog
  re-synchronised the counters) any counter is accepted.
- **Watchdog**: a command identifier without an applied frame for ``WATCHDOG_PERIODS``
  of its cycle time stops the motors; the next valid frame re-synchronises its counter.
  Both numbers come from the DBC: WheelSpeedFeedback's comment (Status bit 0, "no valid
  command for 3 periods") and the commands' ``GenMsgCycleTime`` (150 ms), so 450 ms
  (``watchdog_s``).
"""

from __future__ import annotations

# -- CRC ---------------------------------------------------------------------------------


def _crc8_table(spec) -> bytes:
    """The byte-at-a-time table of a non-reflected CRC-8, from crccheck's public API:
    entry i is the register after the byte i from a zero register, which is ``spec``'s
    CRC of that byte with initial value 0, its final XOR undone. The table's CRC of
    ``spec``'s check data must be crccheck's."""
    if spec.width() != 8 or spec.reflect_input() or spec.reflect_output():
        raise ValueError(f"{spec.__name__}: only non-reflected 8-bit CRCs have this table")
    table = bytes(spec.calc(bytes([i]), initvalue=0) ^ spec.xor_output() for i in range(256))
    crc = spec.initvalue()
    for b in spec.check_data():
        crc = table[crc ^ b]
    if crc ^ spec.xor_output() != spec.calc(spec.check_data()):
        raise ValueError(f"{spec.__name__}: the table does not reproduce crccheck's CRC")
    return table


class FrameCrc:
    """Byte 7 of a frame (see the module): ``crc(frame_id, data)``, through a table built
    from crccheck's definition of CRC-8/SAE-J1850. crccheck's bitwise loop costs several
    times the table's one look-up a byte, and the receive path checks every frame on
    the bus (``harness bench`` measures the path)."""

    def __init__(self):
        from crccheck.crc import Crc8SaeJ1850

        self._table = _crc8_table(Crc8SaeJ1850)
        self._init, self._xor = Crc8SaeJ1850.initvalue(), Crc8SaeJ1850.xor_output()
        self._start: dict[int, int] = {}     # the register after each identifier's two bytes

    def __call__(self, frame_id: int, data: bytes) -> int:
        """The CRC over the identifier (low byte, high byte) and ``data[:7]``."""
        t = self._table
        crc = self._start.get(frame_id)
        if crc is None:
            crc = t[t[self._init ^ (frame_id & 0xFF)] ^ ((frame_id >> 8) & 0xFF)]
            self._start[frame_id] = crc
        for b in data[:7]:
            crc = t[crc ^ b]
        return crc ^ self._xor


# -- alive counter ------------------------------------------------------------------------

COUNTER_MODULUS = 16       # a 4-bit counter
REPEAT, NEXT, SKIP = 0, 1, 2


def counter_in(data: bytes) -> int:
    """The alive counter of a frame's bytes (bits 0–3 of byte 6, where the DBC puts
    every frame's AliveCounter), read without decoding the frame."""
    return data[6] & 0x0F


def next_counter(counter: int) -> int:
    """The counter a sender puts on its next new frame."""
    return (counter + 1) % COUNTER_MODULUS


def counter_step(prev: int | None, new: int) -> int:
    """How far an alive counter advanced (mod 16); ``NEXT`` when nothing was applied
    before (``prev`` None: any counter is accepted)."""
    return NEXT if prev is None else (new - prev) % COUNTER_MODULUS


def step_accepted(step: int) -> bool:
    """The receiver's rule: a step of 1, or 2 (one frame lost); a repeat (0) or a jump
    (3 to 15) is refused."""
    return step == NEXT or step == SKIP


# -- watchdog ----------------------------------------------------------------------------

WATCHDOG_PERIODS = 3       # configs/robot.dbc, WheelSpeedFeedback: "no valid command for 3 periods"


def watchdog_s(command_cycle_ms: int) -> float:
    """The watchdog's timeout in seconds for commands sent every ``command_cycle_ms``
    (their ``GenMsgCycleTime``)."""
    return WATCHDOG_PERIODS * command_cycle_ms / 1e3


# -- the receiver's status per frame (AUTOSAR E2E's names) -------------------------------

OK, REPEATED, OKSOMELOST, WRONGSEQUENCE, ERROR, NONEWDATA = (
    "OK", "REPEATED", "OKSOMELOST", "WRONGSEQUENCE", "ERROR", "NONEWDATA")
STATUSES = (OK, REPEATED, OKSOMELOST, WRONGSEQUENCE, ERROR, NONEWDATA)


def frame_status(prev: int | None, counter: int | None) -> str:
    """The status a receiver assigns a frame under the rules above: ERROR where the
    frame failed its CRC or DLC (``counter`` None), else by the counter's step from
    the last applied frame (``prev``; None: nothing applied yet, any counter is OK).
    NONEWDATA is not a frame's: it is a cycle in which none arrived."""
    if counter is None:
        return ERROR
    step = counter_step(prev, counter)
    return {NEXT: OK, SKIP: OKSOMELOST, REPEAT: REPEATED}.get(step, WRONGSEQUENCE)
