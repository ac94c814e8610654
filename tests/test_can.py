"""The CAN codec and the motor node's logic, on python-can's in-process ``virtual``
bus; the loop closed through the bus (HIL) with the motor node in a thread.

Over 500 lines on purpose: the frames' rules and the node's behaviour on them share
the in-process bus and its fixtures."""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from drivers.base import staged_path
from drivers.can.codec import (MODE_RUN, MODE_STOP, PAN_COMMAND, STATUS_WATCHDOG, WHEEL_COMMAND,
                               WHEEL_SPEED, Codec, CommandEncoder, FrameError, MotorLimits)
from drivers.can.motor_node import MotorNode, MotorNodeCfg
from harness.scenario import SCENARIO_DIR, load_scenario


def crc8_sae_j1850(data: bytes) -> int:
    """Bitwise reference: poly 0x1D, init 0xFF, xorout 0xFF, no reflection."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.fixture(scope="module")
def codec():
    return Codec()


def test_crc_is_crc8_sae_j1850(codec):
    assert crc8_sae_j1850(b"123456789") == 0x4B
    data = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 1.234, "RightWheelVelocity": -2.5, "Mode": 1}, 7)
    assert data[7] == crc8_sae_j1850(bytes([0x10, 0x01]) + data[:7])     # id low byte first, then bytes 0-6


def test_table_crc_equals_crccheck_and_the_bitwise_reference(codec):
    """The codec's table-driven CRC against crccheck's own calc and the bitwise loop,
    for every identifier of the DBC and random payloads."""
    from crccheck.crc import Crc8SaeJ1850

    rng = np.random.default_rng(4)
    for fid in [m.frame_id for m in codec.db.messages] + [0x000, 0x7FF]:
        for data in rng.integers(0, 256, size=(300, 8), dtype=np.uint8):
            msg = bytes([fid & 0xFF, fid >> 8]) + bytes(data[:7])
            assert codec.crc(fid, bytes(data)) == Crc8SaeJ1850.calc(msg) == crc8_sae_j1850(msg)


def test_wheel_command_layout(codec):
    data = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 1.234, "RightWheelVelocity": -2.5, "Mode": 1}, 7)
    assert int.from_bytes(data[0:2], "little", signed=True) == 1234
    assert int.from_bytes(data[2:4], "little", signed=True) == -2500
    assert data[4:6] == b"\x00\x00"
    assert data[6] == 7 | (1 << 4)                                         # counter in bits 0-3, mode in 4-7
    pan = codec.encode(PAN_COMMAND, {"PanVelocity": -0.75, "Mode": 0}, 15)
    assert int.from_bytes(pan[0:2], "little", signed=True) == -750 and pan[2:6] == bytes(4) and pan[6] == 15


def test_encoder_clamps_never_wraps_and_counts(codec):
    enc = CommandEncoder(codec, 0.08, 0.36, MotorLimits(wheel=12.0, pan=3.0))
    counters = []
    for k in range(20):
        w, p, sent = enc.encode(5.0, 0.0, -9.0)          # 62.5 rad/s asked, beyond the motors and int16 scaling
        dec = codec.decode(WHEEL_COMMAND, w)
        counters.append(int(dec["AliveCounter"]))
    assert dec["LeftWheelVelocity"] == dec["RightWheelVelocity"] == 12.0
    assert codec.decode(PAN_COMMAND, p)["PanVelocity"] == -3.0
    assert sent == pytest.approx((12.0 * 0.08, 0.0, -3.0))              # what the trace records
    assert counters == [k % 16 for k in range(20)]
    with pytest.raises(FrameError):
        enc.encode(math.nan, 0.0, 0.0)


def test_decode_rejects_bad_frames(codec):
    good = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.5, "RightWheelVelocity": 0.5, "Mode": 1}, 1)
    bad = bytearray(good)
    bad[0] ^= 0x01
    with pytest.raises(FrameError, match="crc"):
        codec.decode(WHEEL_COMMAND, bytes(bad))
    with pytest.raises(FrameError, match="dlc"):
        codec.decode(WHEEL_COMMAND, good[:7])
    with pytest.raises(FrameError, match="id"):
        codec.decode(0x123, good)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _node(clock=None):
    bus = can.Bus(interface="virtual", channel="node-unit")
    return MotorNode(bus, clock=clock or Clock()), bus


def _frame(codec, fid, counter, value=0.5, mode=MODE_RUN, dlc=8, data=None):
    if data is None:
        sig = ({"LeftWheelVelocity": value, "RightWheelVelocity": value} if fid == WHEEL_COMMAND
               else {"PanVelocity": value})
        data = codec.encode(fid, dict(sig, Mode=mode), counter)
    return can.Message(arbitration_id=fid, data=data[:dlc], dlc=dlc, is_extended_id=False)


def test_motor_node_e2e_rule(codec):
    node, bus = _node()
    try:
        assert node.handle(_frame(codec, WHEEL_COMMAND, 3, 1.0))            # first frame: any counter
        assert node.ref[:2] == [1.0, 1.0]
        assert not node.handle(_frame(codec, WHEEL_COMMAND, 3, 2.0))        # repeat
        assert not node.handle(_frame(codec, WHEEL_COMMAND, 6, 2.0))        # jump of 3
        assert not node.handle(_frame(codec, WHEEL_COMMAND, 2, 2.0))        # out of order
        assert node.handle(_frame(codec, WHEEL_COMMAND, 5, 2.0))            # +2 is allowed
        assert node.ref[:2] == [2.0, 2.0]
        assert node.stats.rejected["counter"] == 3 and node.stats.accepted == 2
        assert not node.handle(_frame(codec, WHEEL_COMMAND, 6, 20.0))       # beyond the motor: range
        assert node.stats.rejected["range"] == 1 and node.ref[:2] == [2.0, 2.0]
        assert node.handle(_frame(codec, WHEEL_COMMAND, 6, 1.0, mode=MODE_STOP))
        assert node.ref[:2] == [0.0, 0.0]                                   # mode 0: stop
    finally:
        bus.shutdown()


def test_fuzzed_frames_are_never_applied_and_all_counted(codec):
    """Corrupted, repeated, out-of-order, wrong-length and foreign frames, drawn from
    a seeded generator: the references never move and every one is counted."""
    rng = np.random.default_rng(11)
    node, bus = _node()
    try:
        assert node.handle(_frame(codec, WHEEL_COMMAND, 0, 0.3))
        assert node.handle(_frame(codec, PAN_COMMAND, 0, 0.1))
        ref0 = list(node.ref)
        n = 0
        for _ in range(2000):
            fid = int(rng.choice([WHEEL_COMMAND, PAN_COMMAND]))
            kind = rng.integers(5)
            good = _frame(codec, fid, 1, float(rng.uniform(-2, 2)))
            data = bytearray(good.data)
            if kind == 0:                           # corrupted payload (CRC no longer matches)
                i = int(rng.integers(7))
                data[i] ^= int(rng.integers(1, 256))
                if codec.crc(fid, data) == data[7]:
                    continue
                msg = _frame(codec, fid, 0, data=bytes(data))
            elif kind == 1:                         # repeated counter
                msg = _frame(codec, fid, 0, float(rng.uniform(-2, 2)))
            elif kind == 2:                         # out of order / jump
                msg = _frame(codec, fid, int(rng.integers(3, 16)), float(rng.uniform(-2, 2)))
            elif kind == 3:                         # wrong length
                msg = _frame(codec, fid, 1, dlc=int(rng.integers(0, 8)))
            else:                                   # foreign identifier
                msg = can.Message(arbitration_id=int(rng.integers(0x300, 0x7FF)), data=bytes(data))
            n += 1
            assert not node.handle(msg)
        assert node.ref == ref0
        assert node.stats.rejected_total == n and node.stats.accepted == 2
    finally:
        bus.shutdown()


def test_watchdog_stops_every_motor_after_450_ms(codec):
    clock = Clock()
    node, bus = _node(clock)
    try:
        node.handle(_frame(codec, WHEEL_COMMAND, 0, 3.0))
        node.handle(_frame(codec, PAN_COMMAND, 0, 1.0))
        for _ in range(30):                         # 0.3 s of commands every 10 ms... then silence
            clock.t += 0.01
            node.step(0.01)
        assert node.vel[0] == pytest.approx(3.0, abs=0.05) and not node.watchdog
        t_last = 100.0
        while not node.watchdog:
            clock.t += 0.01
            node.step(0.01)
        assert clock.t - t_last == pytest.approx(0.45, abs=0.011)
        fb = {m.arbitration_id: codec.decode(m.arbitration_id, bytes(m.data)) for m in node.feedback()}
        assert int(fb[WHEEL_SPEED]["Status"]) & STATUS_WATCHDOG
        for _ in range(10):                         # emergency deceleration: stopped within 0.1 s
            clock.t += 0.01
            node.step(0.01)
        assert node.vel == [0.0, 0.0, 0.0]
        # commands again (any counter: re-synchronised) clear the watchdog
        assert node.handle(_frame(codec, WHEEL_COMMAND, 9, 1.0)) and node.handle(_frame(codec, PAN_COMMAND, 4, 0.0))
        assert not node.watchdog
    finally:
        bus.shutdown()


def test_watchdog_counts_a_silent_identifier_from_the_first_command(codec):
    """The first period's wheel frame alone does not trip it (its pan frame follows
    microseconds later); a pan identifier that never speaks does, 450 ms on."""
    clock = Clock()
    node, bus = _node(clock)
    try:
        assert node.handle(_frame(codec, WHEEL_COMMAND, 0, 1.0))
        clock.t += 0.01
        node.step(0.01)
        assert not node.watchdog
        for k in range(1, 60):                      # wheel frames every 150 ms, pan never
            if k % 15 == 0:
                node.handle(_frame(codec, WHEEL_COMMAND, k // 15, 1.0))
            clock.t += 0.01
            node.step(0.01)
            if node.watchdog:
                break
        assert node.watchdog and clock.t - 100.0 == pytest.approx(0.45, abs=0.011)
    finally:
        bus.shutdown()


def test_the_node_s_feedback_is_cantools_strict_encoding_of_values_held_to_the_dbc_ranges(codec):
    """The node skips cantools' range check (a third of its work): its frames must be
    byte for byte what the strict encoding of the same values gives (which raises on
    any value beyond its DBC range), and a value beyond its range must arrive as the
    range's limit, never wrapped; a NaN is refused."""
    from drivers.can.codec import PAN_FEEDBACK, WHEEL_POSITION

    node = MotorNode(can.Bus(interface="virtual", channel="node-strict"), codec=codec)
    rng = np.random.default_rng(11)
    huge = [1e4, -1e4, 9000.0, -9000.0, 40.0, -40.0]
    for k in range(300):
        node.vel = [float(x) for x in rng.uniform(-40, 40, 3)]
        node.pos = [float(x) for x in rng.choice(huge + list(rng.uniform(-50, 50, 4)), 3)]
        node.watchdog, node.stopped = bool(k % 3 == 0), bool(k % 5 == 0)
        node.stats.rejected["crc"] = k
        counters = dict(node.counters)
        for msg in node.feedback():
            fid = msg.arbitration_id
            sig = codec.decode(fid, bytes(msg.data))
            values = {n: v for n, v in sig.items() if n not in ("AliveCounter", "CRC")}
            assert bytes(msg.data) == codec.encode(fid, values, counters[fid], strict=True)
            if fid == WHEEL_POSITION:
                want = [max(-8388.608, min(8388.607, p)) for p in node.pos[:2]]
                assert [sig["LeftWheelPosition"], sig["RightWheelPosition"]] == pytest.approx(want, abs=1e-3)
            if fid == PAN_FEEDBACK:
                assert sig["PanSpeed"] == pytest.approx(max(-32.768, min(32.767, node.vel[2])), abs=1e-3)
                assert sig["PanAngle"] == pytest.approx(max(-32.768, min(32.767, node.pos[2])), abs=1e-3)
    node.pos[2] = math.nan                     # never reported as a limit
    with pytest.raises(FrameError, match="PanAngle"):
        node.feedback()
    node.bus.shutdown()


def test_motor_response_is_first_order_with_acceleration_limit():
    cfg = MotorNodeCfg()
    node, bus = _node()
    try:
        node.ref = [0.3, 0.3, 0.0]                  # small step: the time constant governs
        node.last_valid = {WHEEL_COMMAND: 0.0, PAN_COMMAND: 0.0}
        node.clock = lambda: 0.0
        dt = 0.001
        for _ in range(int(cfg.time_constant_s / dt)):
            node.step(dt, 0.0)
        assert node.vel[0] == pytest.approx(0.3 * (1 - math.exp(-1)), rel=0.02)
        node.ref = [10.0, 10.0, 0.0]                # large step: the acceleration limit governs
        v0 = node.vel[0]
        for _ in range(100):
            node.step(dt, 0.0)
        assert node.vel[0] - v0 == pytest.approx(cfg.wheel_accel_max * 0.1, rel=0.01)
    finally:
        bus.shutdown()


def _short(sc, duration):
    return replace(sc, duration=duration)


@pytest.mark.slow
def test_hil_closes_the_loop_through_the_bus(tmp_path):
    """Kinematic world driven only by the motor node's feedback; the run's can.log
    passes check-frames against its trace."""
    from harness.canlog import check_frames
    from harness.run import run_scenario

    sc = _short(load_scenario(SCENARIO_DIR / "nominal.yaml"), 6.0)
    s = run_scenario(sc, "hil", tmp_path, plots=False,
                     driver_options={"interface": "virtual", "channel": "hil-unit", "world": "kinematic",
                                     "motor_node": "thread"})
    assert s["lost_steps"] == 0 and s["deadline_misses"] <= 1 and not s["collision"]
    assert s["driver_info"]["schedule"] == "absolute deadlines"
    assert s["can"]["feedback_bad"] == 0 and s["can"]["tx_errors"] == 0 and s["can"]["log_complete"] is True
    rep = check_frames(tmp_path / "can.log", tmp_path / "trace.csv")
    assert rep["ok"], rep["violations"]
    assert rep["trace"]["compared"] >= s["steps"] - 1
    assert rep["trace"]["max_abs_diff_rad_s"] <= 0.0005 + 1e-7
    assert rep["commands"]["WheelCommand"]["stop_frames"] >= 1
    # the node's own word (its feedback) agrees: it refused nothing, its watchdog never tripped
    assert s["can"]["node_rejected_frames"] == 0 and s["can"]["watchdog_trips"] == 0, s["can"]
    # the robot moved as the encoders say: l from the wheel positions
    rows = list(csv.DictReader(open(tmp_path / "trace.csv")))
    assert float(rows[-1]["l"]) > 0.3


@pytest.mark.slow
def test_a_hil_run_opens_its_bus_after_the_slow_set_up_and_starts_the_schedule_last(tmp_path, monkeypatch):
    """The order a bus run is prepared in: OpenCV's import, then the world, then the
    bus, then the perception, then the command schedule (link.start). Heavy set-up
    with the bus open left the receiving thread seconds behind in the emulated VM."""
    from drivers.can.link import CanLink
    from drivers.kinematic import KinematicDriver
    from harness.perception import Perception
    from harness.run import run_scenario

    events = []

    def spy(owner, name, label):
        real = getattr(owner, name)
        monkeypatch.setattr(owner, name, lambda *a, **k: (events.append(label), real(*a, **k))[1])

    spy(Perception, "load_libraries", "libraries")
    spy(KinematicDriver, "_on_configure", "world")
    spy(CanLink, "open", "bus")
    spy(Perception, "for_run", "perception")
    spy(CanLink, "start", "schedule")
    sc = _short(load_scenario(SCENARIO_DIR / "nominal.yaml"), 1.0)
    s = run_scenario(sc, "hil", tmp_path, plots=False,
                     driver_options={"interface": "virtual", "channel": "hil-order", "world": "kinematic",
                                     "motor_node": "thread"})
    assert s["steps"] >= 5 and s["can"]["log_complete"] is True
    assert events == ["libraries", "world", "bus", "perception", "schedule"], events


@pytest.mark.parametrize("where", ["libraries", "world"])
def test_an_interrupt_before_the_bus_opens_ends_the_run_as_interrupted(tmp_path, monkeypatch, where):
    """Ctrl-C while OpenCV loads or the world is built (seconds in the emulated VM, with
    no bus open yet): the run ends as interrupted, with its summary, not with an error
    from a link that never opened."""
    from drivers.kinematic import KinematicDriver
    from harness.perception import Perception
    from harness.run import run_scenario

    def interrupt(*_):
        raise KeyboardInterrupt

    owner, name = (Perception, "load_libraries") if where == "libraries" else (KinematicDriver, "_on_configure")
    monkeypatch.setattr(owner, name, interrupt)
    sc = _short(load_scenario(SCENARIO_DIR / "nominal.yaml"), 1.0)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(sc, "hil", tmp_path / "run", plots=False,
                     driver_options={"interface": "virtual", "channel": f"hil-int-{where}", "world": "kinematic",
                                     "motor_node": "thread"})
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["stopped_by"] == "interrupted" and s["steps"] == 0


def test_check_frames_reports_violations(tmp_path, codec, capsys):
    from harness.cli import main

    log = tmp_path / "bad.log"
    w = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.1, "RightWheelVelocity": 0.1, "Mode": 1}, 0)
    lines = []
    for k, c in enumerate([0, 1, 1, 3, 7]):          # a repeat, a skip (2: one frame lost) and a jump
        d = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.1, "RightWheelVelocity": 0.1, "Mode": 1}, c)
        lines.append(f"({1000 + 0.15 * k:.6f}) vcan0 110#{d.hex().upper()}")
        p = codec.encode(PAN_COMMAND, {"PanVelocity": 0.0, "Mode": 1}, k)
        lines.append(f"({1000 + 0.15 * k + 0.0001:.6f}) vcan0 111#{p.hex().upper()}")
    bad = bytearray(w)
    bad[7] ^= 0xFF
    lines.append(f"(1000.700000) vcan0 110#{bytes(bad).hex().upper()}")
    log.write_text("\n".join(lines) + "\n")
    assert main(["check-frames", str(log), "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    wc = rep["commands"]["WheelCommand"]
    assert (wc["repeats"], wc["skips"], wc["jumps"], wc["crc"]) == (1, 1, 1, 1)
    assert rep["commands"]["PanCommand"]["repeats"] == 0 and not rep["ok"]
    assert main(["check-frames", str(tmp_path / "missing.log")]) == 2


def test_check_frames_aligns_each_identifier_on_its_own(tmp_path, codec):
    """An update that lands between a period's two transmissions: the wheel frame
    carries the new command, the pan frame repeats the old one, and the next period
    carries the newest on both. Each identifier is matched against the trace on its
    own: every frame carries a trace command exactly, and the pan stream skipped one."""
    from harness.canlog import check_frames

    r, sep = 0.08, 0.36
    cmds = [(0.10, 0.0, 0.20), (0.20, 0.1, 0.40), (0.30, 0.2, 0.60)]
    (tmp_path / "trace.csv").write_text("v,omega,varpi\n" + "".join(f"{v},{w},{p}\n" for v, w, p in cmds))
    (tmp_path / "summary.json").write_text(json.dumps({"robot": {"wheel_radius": r, "wheel_separation": sep}}))

    def wheel(k, c):
        left, right = (cmds[k][0] - 0.5 * sep * cmds[k][1]) / r, (cmds[k][0] + 0.5 * sep * cmds[k][1]) / r
        return codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": round(left, 3), "RightWheelVelocity":
                                            round(right, 3), "Mode": 1}, c)

    def pan(k, c):
        return codec.encode(PAN_COMMAND, {"PanVelocity": cmds[k][2], "Mode": 1}, c)

    frames = [(wheel(0, 0), pan(0, 0)), (wheel(1, 1), pan(0, 0)), (wheel(2, 2), pan(2, 1))]
    lines = []
    for k, (w, p) in enumerate(frames):
        lines.append(f"({1000 + 0.15 * k:.6f}) vcan0 110#{w.hex().upper()}")
        lines.append(f"({1000 + 0.15 * k + 0.0001:.6f}) vcan0 111#{p.hex().upper()}")
    (tmp_path / "can.log").write_text("\n".join(lines) + "\n")
    t = check_frames(tmp_path / "can.log", tmp_path / "trace.csv")["trace"]
    assert t["mismatched"] == 0 and t["max_abs_diff_rad_s"] <= 0.0005 + 1e-7
    assert t["per_id"]["0x110"]["compared"] == 3 and t["per_id"]["0x110"]["skipped"] == 0
    assert t["per_id"]["0x111"]["compared"] == 2 and t["per_id"]["0x111"]["skipped"] == 1


def _pan_log(tmp_path, codec, cmds, sent) -> dict:
    """check-frames' trace report of a pan stream carrying ``sent`` (velocities, a frame
    each, counters 0, 1, …; the wheels at zero) against a trace of ``cmds``."""
    from harness.canlog import check_frames

    (tmp_path / "trace.csv").write_text("v,omega,varpi\n" + "".join(f"{v},{w},{p}\n" for v, w, p in cmds))
    (tmp_path / "summary.json").write_text(json.dumps({"robot": {"wheel_radius": 0.08, "wheel_separation": 0.36}}))
    lines = []
    for i, pan in enumerate(sent):
        w = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.0, "RightWheelVelocity": 0.0, "Mode": 1}, i)
        p = codec.encode(PAN_COMMAND, {"PanVelocity": pan, "Mode": 1}, i)
        lines.append(f"({1000 + 0.15 * i:.6f}) vcan0 110#{w.hex().upper()}")
        lines.append(f"({1000 + 0.15 * i + 0.0001:.6f}) vcan0 111#{p.hex().upper()}")
    (tmp_path / "can.log").write_text("\n".join(lines) + "\n")
    rep = check_frames(tmp_path / "can.log", tmp_path / "trace.csv")
    t = rep["trace"]["per_id"]["0x111"]
    assert rep["ok"] == (t["mismatched"] == 0)            # a frame no row holds is a violation
    return t


def test_check_frames_takes_the_final_zero_for_what_it_is(tmp_path, codec):
    """The loop writes zero after its last row; where the schedule's next period comes
    before the stop frames it goes out as a run frame, in place of the last row's
    command (a CI run in the VM reported it as a mismatch). Trailing zeros are the
    final zero; a trailing frame that is not zero, or a zero before the end, is not."""
    cmds = [(0.0, 0.0, 0.01 * (k + 1)) for k in range(5)]
    t = _pan_log(tmp_path, codec, cmds, [0.01, 0.02, 0.03, 0.04, 0.0])        # row 4 replaced by the zero
    assert (t["compared"], t["final_zero"], t["mismatched"], t["frames"]) == (4, 1, 0, 5)
    t = _pan_log(tmp_path, codec, cmds, [0.01, 0.02, 0.03, 0.04, 0.05, 0.0])  # after every row
    assert (t["compared"], t["final_zero"], t["mismatched"], t["frames"]) == (5, 1, 0, 6)
    t = _pan_log(tmp_path, codec, cmds, [0.01, 0.02, 0.03, 0.04, 0.05, 0.7])  # a command no row holds
    assert t["mismatched"] == 1 and t["mismatches"][0]["frame"] == 5 and t["final_zero"] == 0
    t = _pan_log(tmp_path, codec, cmds, [0.01, 0.0, 0.03, 0.04, 0.05])        # a zero mid-run
    assert t["mismatched"] == 1 and t["mismatches"][0]["frame"] == 1 and t["final_zero"] == 0


def test_check_frames_places_reused_counters_and_long_gaps_and_finds_a_foreign_command(tmp_path, codec):
    """Against a trace of 30 distinct commands (pan stream): a counter kept for new data
    (the sender unsure the last went out) still carries a trace command; 14 commands
    replaced before their transmission (a schedule that sent nothing for two seconds)
    are skipped, not mismatched (the matching looked 10 rows ahead at most, and a CI
    run in the VM reported 2 mismatches); a frame carrying a command the loop never
    computed is a mismatch, reported with its place."""
    from harness.canlog import check_frames

    cmds = [(0.0, 0.0, 0.01 * (k + 1)) for k in range(30)]
    (tmp_path / "trace.csv").write_text("v,omega,varpi\n" + "".join(f"{v},{w},{p}\n" for v, w, p in cmds))
    (tmp_path / "summary.json").write_text(json.dumps({"robot": {"wheel_radius": 0.08, "wheel_separation": 0.36}}))
    pan = [(0, 0), (1, 1), (2, 1), (2, 1), (17, 2), (18, 3), (None, 4), (19, 5)]     # (row, counter)
    lines = []
    for i, (k, c) in enumerate(pan):
        w = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.0, "RightWheelVelocity": 0.0, "Mode": 1}, c)
        p = codec.encode(PAN_COMMAND, {"PanVelocity": 0.777 if k is None else cmds[k][2], "Mode": 1}, c)
        lines.append(f"({1000 + 0.15 * i:.6f}) vcan0 110#{w.hex().upper()}")
        lines.append(f"({1000 + 0.15 * i + 0.0001:.6f}) vcan0 111#{p.hex().upper()}")
    (tmp_path / "can.log").write_text("\n".join(lines) + "\n")
    rep = check_frames(tmp_path / "can.log", tmp_path / "trace.csv")
    t = rep["trace"]["per_id"]["0x111"]
    # frames 0, 1, 2 (counter 1 kept, new data), 17, 18, the foreign one, 19; the exact
    # repeat of frame 2 is the schedule sending its payload again
    assert t["frames"] == 7 and t["compared"] == 7
    assert t["skipped"] == 14 and t["mismatched"] == 1
    assert t["mismatches"][0]["frame"] == 5 and t["mismatches"][0]["row"] == 19
    assert t["mismatches"][0]["diff_rad_s"] == pytest.approx(0.777 - 0.20, abs=1e-3)
    assert rep["commands"]["PanCommand"]["repeats"] == 2 and not rep["ok"]


@pytest.mark.pybullet
@pytest.mark.slow
def test_rendered_hil_paper_mission_matches_direct_pybullet(tmp_path):
    """The full rendered mission with the commands going through the bus and the motor
    node (in-process bus): it succeeds, and the camera ends within 2 cm and 0.01 rad
    of the direct PyBullet run's. The base heading is left free: with the pan
    platform the camera pose does not fix it (the two runs differ there by ~0.5 rad).
    Without the sonar track (docs/reference.md, "The PyBullet backend": obstacle tracking) it lost the target in 1 of
    16 runs; with it, 16 of 16 succeeded (`harness bench --hil-runs 16`)."""
    from harness.tools.bench import final_camera_pose
    from harness.canlog import check_frames
    from harness.run import run_scenario

    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    direct = run_scenario(sc, "pybullet", tmp_path / "direct", plots=False, video=False)
    hil = run_scenario(sc, "hil", tmp_path / "hil", plots=False, video=False,
                       driver_options={"interface": "virtual", "channel": "hil-rendered", "world": "pybullet",
                                       "motor_node": "thread"})
    assert direct["success"] and hil["success"], (hil["final_feature_error_px"], hil["out_of_view_steps"])
    assert hil["driver_info"]["sensors"] == "rendered" and not hil["can"]["watchdog_seen"]
    (c_d, pl_d), (c_h, pl_h) = final_camera_pose(tmp_path / "direct", sc), final_camera_pose(tmp_path / "hil", sc)
    assert np.hypot(*(c_d - c_h)) < 0.02 and abs(pl_d - pl_h) < 0.01
    rep = check_frames(tmp_path / "hil" / "can.log", tmp_path / "hil" / "trace.csv")
    assert rep["trace"]["max_abs_diff_rad_s"] <= 0.0005 + 1e-7


@pytest.mark.slow
def test_send_buffer_full_mid_run_is_reported(tmp_path, capsys, monkeypatch):
    """The bus refusing command frames mid-run (ENOBUFS: the transmit queue full): a
    clear driver error, zero commanded again, exit 3, a complete log and the outputs.
    vcan delivers synchronously and never fills its queue, so this runs on the
    in-process bus with its send failing as SocketCAN's does."""
    from can.interfaces.virtual import VirtualBus

    from harness.cli import main

    real_send, sent = VirtualBus.send, {"n": 0}

    def send(self, msg, timeout=None):
        if msg.arbitration_id in (WHEEL_COMMAND, PAN_COMMAND):
            sent["n"] += 1
            if sent["n"] > 40:
                raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer space available")
        return real_send(self, msg, timeout)

    monkeypatch.setattr(VirtualBus, "send", send)
    out = tmp_path / "run"
    rc = main(["run", "nominal", "--driver", "hil", "--world", "kinematic", "--interface", "virtual",
               "--channel", "full-buffer", "--motor-node-thread", "--out", str(out), "--quiet", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 3 and "CAN send failed" in err and "No buffer space" in err and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "driver error" and s["can"]["tx_errors"] > 0 and s["steps"] >= 15
    from drivers.can.link import CanLink
    # after the failure it kept trying to send the stop frames, then said the watchdog takes over
    assert sent["n"] >= 40 + 1 + CanLink.STOP_TRIES and "stop frames not sent" in err
    frames = list(can.LogReader(str(out / "can.log")))        # every line parses
    assert sum(m.arbitration_id == WHEEL_COMMAND for m in frames) >= 19


def _backlogged_link(tmp_path, monkeypatch, name, handle):
    """A CanLink on the in-process bus whose recording handles each frame through
    ``handle`` (a slow or stuck thread), 800 frames of a board queued behind it, then
    the link's stop frames."""
    from drivers.can.link import CanLink
    from drivers.can.sender import FlushingLogger

    real = FlushingLogger.on_message_received
    monkeypatch.setattr(FlushingLogger, "on_message_received", lambda self, msg: (handle(), real(self, msg)))
    link = CanLink("hil", load_scenario(SCENARIO_DIR / "nominal.yaml"), channel=name, interface="virtual",
                   log=tmp_path / "can.log")
    link.open()
    board = can.Bus(interface="virtual", channel=name)
    for k in range(800):
        board.send(can.Message(arbitration_id=0x300, data=k.to_bytes(8, "little"), is_extended_id=False))
    wheel, pan, _ = link.encoder.encode(0.0, 0.0, 0.0, mode=MODE_STOP)
    link._last_stop = {WHEEL_COMMAND: wheel, PAN_COMMAND: pan}
    for fid, data in link._last_stop.items():
        link.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    return link, board


@pytest.mark.slow
def test_can_log_waits_for_a_backlogged_receiving_thread(tmp_path, monkeypatch):
    """The receiving thread 6 s behind the bus when the run ends (an overloaded
    machine): close() waits while it makes progress, so can.log still ends with the
    stop frames, every frame before them in it."""
    link, board = _backlogged_link(tmp_path, monkeypatch, "backlog", lambda: time.sleep(0.0075))
    link.close()
    board.shutdown()
    frames = list(can.LogReader(str(staged_path(tmp_path / "can.log"))))     # the run renames it
    assert link.log_complete is True and link.report()["log_complete"] is True
    assert [m.arbitration_id for m in frames] == [0x300] * 800 + [WHEEL_COMMAND, PAN_COMMAND]
    assert link.report()["rx_lag_max_ms"] > 3000
    # the thread behind: the log flushed in batches, by the link's own measure of the lag
    # (about one flush per 50 ms of a 7.5 ms handling: 6 s for 800 frames)
    rep = link.report()
    assert rep["logged_frames"] == 802 and rep["log_flushes"] < 802 / 3, rep


def test_can_log_short_of_the_stop_frames_is_reported(tmp_path, monkeypatch, capsys):
    """A receiving thread that stops handling frames: close() gives up after
    DRAIN_IDLE_S, says the log stops short and reports log_complete false."""
    import threading

    from drivers.can.link import CanLink

    release = threading.Event()
    monkeypatch.setattr(CanLink, "DRAIN_IDLE_S", 0.3)
    link, board = _backlogged_link(tmp_path, monkeypatch, "stuck", lambda: release.wait(30))
    try:
        t = time.monotonic()
        link._drain()
        assert time.monotonic() - t < 3.0
        assert link.log_complete is False and link.report()["log_complete"] is False
    finally:
        release.set()
        link.close()
        board.shutdown()
    assert "stops short of the stop frames" in capsys.readouterr().err


def _on_disk(path) -> list[int]:
    """The identifiers of the frames that reached the file (a reader of its own)."""
    return [m.arbitration_id for m in can.LogReader(str(path))] if path.stat().st_size else []


def test_the_log_flushes_each_frame_while_current_and_at_most_every_flush_s_behind(tmp_path):
    """What another reader finds on disk while the run goes on: every frame handled
    within CURRENT_S of the bus at once; frames of a thread behind the bus batched,
    none left unflushed for FLUSH_S; everything at stop(). The frames' own stamps do
    not enter (they may come from another clock): ``behind`` is the listener's."""
    from drivers.can.sender import FlushingLogger

    now, lag = [50.0], [0.0]
    path = tmp_path / "can.log"
    log = FlushingLogger(path, "vcan0", behind=lambda: lag[0], clock=lambda: now[0])

    def frame(fid: int, behind: float) -> None:
        lag[0] = behind
        log.on_message_received(can.Message(timestamp=0.0, arbitration_id=fid, data=bytes(8), is_extended_id=False))

    for k in range(5):                         # current: on disk frame by frame
        frame(0x200 + k, behind=0.001 * k)
        assert _on_disk(path) == [0x200 + i for i in range(k + 1)]
        now[0] += 0.01
    frame(0x300, behind=FlushingLogger.CURRENT_S)    # the boundary counts as current
    assert _on_disk(path)[-1] == 0x300
    held = []
    for k in range(10):                        # behind, all within FLUSH_S of that flush: held
        now[0] += 0.004
        frame(0x301 + k, behind=1.0)
        held.append(0x301 + k)
    assert _on_disk(path)[-1] == 0x300 and log.flushes == 6
    now[0] += FlushingLogger.FLUSH_S           # a frame FLUSH_S after the last flush brings them all
    frame(0x30F, behind=1.0)
    assert _on_disk(path)[-len(held) - 1:] == held + [0x30F] and log.flushes == 7
    frame(0x310, behind=1.0)
    assert _on_disk(path)[-1] == 0x30F
    frame(0x311, behind=0.0)                   # caught up: at once again
    assert _on_disk(path)[-2:] == [0x310, 0x311]
    log.stop()
    assert log.frames == 19 and _on_disk(path)[-1] == 0x311
    every = FlushingLogger(tmp_path / "plain.log", "vcan0")       # no measure of the lag: every frame
    for k in range(3):
        every.on_message_received(can.Message(timestamp=0.0, arbitration_id=0x400 + k, data=bytes(8)))
        assert _on_disk(tmp_path / "plain.log")[-1] == 0x400 + k
    every.stop()


@pytest.mark.slow
@pytest.mark.parametrize("use_bcm", [False, True], ids=["thread", "cyclic-task"])
def test_counters_advance_when_the_receiving_thread_is_behind(tmp_path, monkeypatch, use_bcm):
    """The receiving thread handles no frame (far behind the bus): the counters then
    come from the sender, so each period's new command carries the next counter, no
    repeat and no jump, as a monitor on the bus sees them. From the stale echo alone
    every command after the first would reuse counter 0, and the motor node would
    refuse them all. ``cyclic-task``: the broadcast-manager path (its schedule
    predicts the transmissions), on python-can's software cyclic task."""
    from drivers.base import Command
    from drivers.can.feedback import FeedbackListener
    from drivers.can.link import CanLink
    from drivers.can.sender import PeriodicSender

    monkeypatch.setattr(FeedbackListener, "on_message_received", lambda self, msg: None)
    monkeypatch.setattr(CanLink, "DRAIN_IDLE_S", 0.1)
    sc = load_scenario(SCENARIO_DIR / "nominal.yaml")
    link = CanLink("hil", sc, channel="behind", interface="virtual")
    link.open()
    monitor = can.Bus(interface="virtual", channel="behind")
    link.sender = PeriodicSender(link.bus, sc.Ts, (WHEEL_COMMAND, PAN_COMMAND), use_bcm=use_bcm, lead_s=0.03)
    try:
        t = time.monotonic()
        for k in range(14):
            link.command(Command(0.01 * (k + 1), 0.0, 0.02 * (k + 1)))
            t += sc.Ts
            time.sleep(max(0.0, t - time.monotonic()))
        time.sleep(0.1)
    finally:
        link.sender.stop()
        link.close()
    frames = []
    while (m := monitor.recv(timeout=0.0)) is not None:
        frames.append(m)
    monitor.shutdown()
    assert link.stale_echo_updates >= 12
    for fid in (WHEEL_COMMAND, PAN_COMMAND):
        seq = [(bytes(m.data)[6] & 0x0F, bytes(m.data)) for m in frames if m.arbitration_id == fid]
        distinct = [c for i, (c, d) in enumerate(seq) if i == 0 or d != seq[i - 1][1]]
        assert len(distinct) == 14
        assert distinct == [k % 16 for k in range(14)], distinct              # +1 per new command
        # a counter is never reused for other data
        assert len({c for c, _ in seq}) == len({d for _, d in seq})


def test_the_dbc_states_every_periodic_frame_s_cycle_time():
    """GenMsgCycleTime for every frame, equal to what the emulated boards and the
    controller use (cantools dump showed 'Cycle time: - ms')."""
    from pathlib import Path

    import cantools

    from harness.cli import build_parser

    db = cantools.database.load_file(str(Path(__file__).resolve().parents[1] / "configs" / "robot.dbc"))
    cycle = {m.name: m.cycle_time for m in db.messages}
    assert all(cycle.values()), cycle
    Ts_ms = round(1e3 * load_scenario(SCENARIO_DIR / "paper.yaml").Ts)
    assert cycle["WheelCommand"] == cycle["PanCommand"] == Ts_ms == 150
    fb = round(1e3 * MotorNodeCfg().feedback_period_s)
    assert cycle["WheelSpeedFeedback"] == cycle["PanFeedback"] == cycle["WheelPositionFeedback"] == fb
    sonar_ms = build_parser(["sonar-node"]).parse_args(["sonar-node", "--channel", "x"]).period_ms
    assert {cycle[f"SonarRanges{i}"] for i in range(4)} == {sonar_ms}
