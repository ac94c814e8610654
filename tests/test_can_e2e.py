"""The E2E rules (``drivers.can.e2e``) against evidence from outside the code: the
CRC-8/SAE-J1850 check values published for it, the counter rule's accept/reject
table written out by hand from docs/can.md, the watchdog's 450 ms of docs/can.md;
and the motor node and the feedback listener deciding by the same rule."""

from __future__ import annotations

import time

import can
import pytest

from drivers.can import e2e
from drivers.can.codec import MODE_RUN, PAN_FEEDBACK, WHEEL_COMMAND, Codec


@pytest.fixture(scope="module")
def codec():
    return Codec()


# AUTOSAR's CRC library specification (SWS CRC Library, "8-bit SAE J1850 CRC
# Calculation", its table of check values), and the CRC catalogue's check: the CRC of
# the ASCII digits "123456789" is 0x4B
PUBLISHED_CRCS = [
    ("00 00 00 00", 0x59),
    ("F2 01 83", 0x37),
    ("0F AA 00 55", 0x79),
    ("00 FF 55 11", 0xB8),
    ("33 22 55 AA BB CC DD EE FF", 0xCB),
    ("92 6B 55", 0x8C),
    ("FF FF FF FF", 0x74),
    ("31 32 33 34 35 36 37 38 39", 0x4B),
]


@pytest.mark.parametrize("data, crc", PUBLISHED_CRCS)
def test_frame_crc_gives_the_published_check_values(data, crc):
    """The CRC runs over the identifier's low byte, its high byte and then the
    payload: a published input's first two bytes are taken as the identifier."""
    b = bytes.fromhex(data)
    assert e2e.FrameCrc()(b[0] | b[1] << 8, b[2:]) == crc


def test_frame_crc_covers_the_identifier_and_bytes_0_to_6_only():
    crc = e2e.FrameCrc()
    data = bytes(range(1, 9))
    assert crc(0x110, data) == crc(0x110, data[:7] + b"\xAA")              # byte 7 is where it goes
    assert crc(0x110, data) != crc(0x111, data)                            # the identifier counts
    assert crc(0x110, data) != crc(0x110, data[:6] + b"\x00" + data[7:])


# docs/can.md: the motor node "accepts only ... a counter that advanced by 1–2;
# repeats, jumps ... are refused"; the first frame, and the first after the watchdog,
# with any counter. (previous applied counter, new counter, applied)
COUNTER_TABLE = [
    (None, 0, True), (None, 9, True), (None, 15, True),
    (3, 4, True), (3, 5, True),                    # +1, +2 (one frame lost)
    (3, 3, False),                                 # repeat
    (3, 6, False), (3, 10, False),                 # jumps of 3 and 7
    (3, 2, False),                                 # backwards (a step of 15)
    (15, 0, True), (15, 1, True), (14, 0, True),   # across the wrap
    (15, 2, False), (0, 15, False), (14, 14, False),
]


@pytest.mark.parametrize("prev, new, applied", COUNTER_TABLE)
def test_counter_rule_by_the_table_from_the_docs(prev, new, applied):
    assert e2e.step_accepted(e2e.counter_step(prev, new)) is applied


def test_counter_steps_name_repeat_next_and_skip():
    assert [e2e.counter_step(7, n) for n in (7, 8, 9, 10)] == [e2e.REPEAT, e2e.NEXT, e2e.SKIP, 3]
    assert [e2e.next_counter(c) for c in (0, 1, 14, 15)] == [1, 2, 15, 0]


def test_counter_in_reads_the_dbcs_alive_counter(codec):
    """Bits 0–3 of byte 6, as cantools places AliveCounter by the DBC, whatever the
    mode in bits 4–7."""
    for c in range(16):
        for mode in (0, 1):
            data = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": -1.5, "RightWheelVelocity": 2.0,
                                                "Mode": mode}, c)
            assert e2e.counter_in(data) == c == codec.decode(WHEEL_COMMAND, data)["AliveCounter"]


def test_watchdog_is_the_documented_450_ms(codec):
    """docs/can.md: the watchdog stops the motors when a command identifier has been
    silent for 450 ms (3 periods of 150 ms); the motor node's default is the DBC's."""
    from drivers.can.motor_node import MotorNodeCfg

    assert codec.watchdog_s() == pytest.approx(0.450, abs=1e-12)
    assert MotorNodeCfg().watchdog_s == codec.watchdog_s()


def test_a_dbc_without_the_commands_cycle_time_is_refused_by_name(codec, tmp_path):
    dbc = tmp_path / "no_cycle.dbc"
    dbc.write_text("\n".join(line for line in codec.path.read_text().splitlines()
                             if not line.startswith('BA_ "GenMsgCycleTime" BO_ 272 ')) + "\n")
    with pytest.raises(ValueError, match=r"no_cycle\.dbc: WheelCommand: no GenMsgCycleTime"):
        Codec(dbc).watchdog_s()


def test_the_motor_node_and_the_feedback_listener_apply_the_same_counters(codec, monkeypatch):
    """One counter sequence, written out by hand, as commands to the motor node and
    as PanFeedback frames to the feedback listener, 1 ms apart (well inside both
    re-synchronisation times): both apply exactly the frames the table says."""
    from drivers.can.feedback import FeedbackListener
    from drivers.can.motor_node import MotorNode

    seq = [(5, True), (6, True), (8, True), (8, False), (9, True), (13, False), (10, True), (11, True),
           (15, False), (12, True), (13, True), (14, True), (0, True), (1, True), (1, False), (4, False)]
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    bus = can.Bus(interface="virtual", channel="e2e-unit")
    try:
        node = MotorNode(bus, codec=codec, clock=lambda: clock[0])
        listener = FeedbackListener(codec)
        by_node, by_listener = [], []
        for k, (c, _) in enumerate(seq):
            clock[0] += 0.001
            cmd = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.1 * k, "RightWheelVelocity": 0.0,
                                               "Mode": MODE_RUN}, c)
            by_node.append(node.handle(can.Message(arbitration_id=WHEEL_COMMAND, data=cmd, is_extended_id=False)))
            fb = codec.encode(PAN_FEEDBACK, {"PanAngle": 0.01 * k, "PanSpeed": 0.0, "Status": 0,
                                             "RejectedFrames": 0, "Mode": MODE_RUN}, c)
            before = listener.fb[PAN_FEEDBACK].frames
            listener.on_message_received(can.Message(arbitration_id=PAN_FEEDBACK, data=fb, is_extended_id=False))
            by_listener.append(listener.fb[PAN_FEEDBACK].frames > before)
    finally:
        bus.shutdown()
    expected = [applied for _, applied in seq]
    assert by_node == expected
    assert by_listener == expected
    assert node.stats.rejected["counter"] == expected.count(False)
    assert listener.repeats == 2 and listener.jumps == 3
