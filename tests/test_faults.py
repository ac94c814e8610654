"""The CAN fault bench (``drivers.can.faults``, ``harness faults``).

The gateway's faults are checked on python-can's virtual bus against the frames that
arrive on the motor node's side, decoded by the DBC (the CRC and counter read from
the bytes, not from the gateway's own account); the bench's verdicts against the
logs a candump-like tap wrote of the faulted bus and the motor node's own reports."""

from __future__ import annotations

import json
import time
import uuid

import can
import pytest

from drivers.can import e2e
from drivers.can.codec import COMMAND_IDS, PAN_COMMAND, WHEEL_COMMAND, WHEEL_SPEED, Codec
from drivers.can.faults import Expect, Fault, FaultGateway
from harness.config import ConfigError


@pytest.fixture
def codec():
    return Codec()


def _wheel(codec, k: int) -> can.Message:
    data = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.001 * k, "RightWheelVelocity": 0.0, "Mode": 1}, k)
    return can.Message(arbitration_id=WHEEL_COMMAND, data=data, is_extended_id=False)


def _through(codec, fault: Fault, frames, gap_s: float = 0.005, wait_s: float = 0.3, feedback=()):
    """Send ``frames`` on a controller-side bus through a gateway with ``fault``;
    returns (what arrived on the node side, what arrived back on the controller's
    side, the gateway)."""
    ch = uuid.uuid4().hex
    ctl, gw_a = (can.Bus(interface="virtual", channel=f"a{ch}") for _ in range(2))
    node, gw_b = (can.Bus(interface="virtual", channel=f"b{ch}") for _ in range(2))
    gw = FaultGateway(gw_a, gw_b, [fault], codec)
    got, back = [], []
    try:
        gw.start()
        for m in frames:
            ctl.send(m)
            time.sleep(gap_s)
        for m in feedback:
            node.send(m)
            time.sleep(gap_s)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            m = node.recv(timeout=0.01)
            if m is not None:
                got.append(m)
            m = ctl.recv(timeout=0.0)
            if m is not None:
                back.append(m)
    finally:
        gw.stop()
        for b in (ctl, gw_a, node, gw_b):
            b.shutdown()
    return got, back, gw


def _fault(kind, **kw):
    kw.setdefault("at_frame", 3)
    if "duration_s" not in kw:
        kw.setdefault("frames", 2)
    return Fault(name=kind, kind=kind, expect=Expect("none", "ride_through"), **kw)


def _counters(codec, msgs):
    """Each frame's counter, and whether its CRC and DLC hold (decoded by the DBC)."""
    out = []
    for m in msgs:
        ok = m.dlc == 8 and codec.crc(m.arbitration_id, bytes(m.data)) == m.data[7]
        out.append((e2e.counter_in(bytes(m.data)) if len(m.data) >= 7 else None, ok))
    return out


def test_statuses_follow_the_counter_rule():
    assert e2e.frame_status(None, 9) == e2e.OK
    assert e2e.frame_status(3, 4) == e2e.OK and e2e.frame_status(15, 0) == e2e.OK
    assert e2e.frame_status(3, 5) == e2e.OKSOMELOST
    assert e2e.frame_status(3, 3) == e2e.REPEATED
    assert all(e2e.frame_status(3, (3 + k) % 16) == e2e.WRONGSEQUENCE for k in range(3, 16))
    assert e2e.frame_status(3, None) == e2e.ERROR


def test_drop_loses_exactly_the_planned_frames(codec):
    got, _, gw = _through(codec, _fault("drop"), [_wheel(codec, k) for k in range(8)])
    assert [c for c, _ in _counters(codec, got)] == [0, 1, 2, 5, 6, 7]
    assert [i.action for i in gw.injections] == ["dropped", "dropped"]


def test_corrupt_flips_the_target_and_nothing_else(codec):
    for target, bits in (("data", 3), ("crc", 1), ("counter", 1)):
        sent = [_wheel(codec, k) for k in range(6)]
        got, _, _ = _through(codec, _fault("corrupt", target=target, bits=bits, seed=4), sent)
        assert len(got) == 6
        for k, (s, g) in enumerate(zip(sent, got)):
            diff = [i for i in range(64) if (s.data[i // 8] ^ g.data[i // 8]) >> (i % 8) & 1]
            if k not in (3, 4):
                assert diff == [], (target, k)
                continue
            where = {"data": range(0, 48), "crc": range(56, 64), "counter": range(48, 52)}[target]
            assert len(diff) == bits and all(i in where for i in diff), (target, diff)
            assert codec.crc(WHEEL_COMMAND, bytes(g.data)) != g.data[7]      # no CRC recomputed


def test_a_rewritten_counter_with_its_crc_recomputed_is_a_valid_frame_out_of_sequence(codec):
    got, _, _ = _through(codec, _fault("corrupt", target="counter", bits=2, recompute_crc=True, frames=1, seed=3),
                         [_wheel(codec, k) for k in range(6)])
    (c3, ok3) = _counters(codec, got)[3]
    assert ok3 and c3 != 3 and e2e.frame_status(2, c3) != e2e.OK


def test_a_short_dlc_is_one_byte_short(codec):
    got, _, _ = _through(codec, _fault("corrupt", target="dlc", frames=1), [_wheel(codec, k) for k in range(5)])
    assert [m.dlc for m in got] == [8, 8, 8, 7, 8]


def test_duplicate_delay_and_reorder(codec):
    got, _, _ = _through(codec, _fault("duplicate"), [_wheel(codec, k) for k in range(6)])
    assert [c for c, _ in _counters(codec, got)] == [0, 1, 2, 3, 3, 4, 4, 5]
    got, _, _ = _through(codec, _fault("reorder", frames=4), [_wheel(codec, k) for k in range(9)])
    assert [c for c, _ in _counters(codec, got)] == [0, 1, 2, 4, 3, 6, 5, 7, 8]
    frames = [_wheel(codec, k) for k in range(6)]
    # frame 3 sent at 90 ms arrives at 190 ms: after frames 4 and 5 (120, 150 ms)
    got, _, _ = _through(codec, _fault("delay", delay_ms=100.0, frames=1), frames, gap_s=0.03)
    assert [c for c, _ in _counters(codec, got)] == [0, 1, 2, 4, 5, 3]
    t_got = {e2e.counter_in(bytes(m.data)): m.timestamp for m in got}
    assert t_got[3] - t_got[2] >= 0.1 - 0.005


def test_freeze_and_stale_keep_a_valid_crc(codec):
    sent = [_wheel(codec, k) for k in range(7)]
    got, _, _ = _through(codec, _fault("freeze_counter", frames=3), sent)
    assert _counters(codec, got) == [(0, True), (1, True), (2, True), (3, True), (3, True), (3, True), (6, True)]
    got, _, _ = _through(codec, _fault("stale", frames=3), sent)
    assert _counters(codec, got) == [(k, True) for k in range(7)]
    assert [bytes(m.data[:6]) for m in got[3:6]] == [bytes(sent[3].data[:6])] * 3
    assert bytes(got[6].data[:6]) == bytes(sent[6].data[:6])


def test_block_stops_both_ways_and_a_babbler_starves_lower_priorities(codec):
    fb = codec.encode(WHEEL_SPEED, {"LeftWheelSpeed": 0.0, "RightWheelSpeed": 0.0, "Status": 0,
                                    "RejectedFrames": 0, "Mode": 1}, 0)
    feedback = [can.Message(arbitration_id=WHEEL_SPEED, data=fb, is_extended_id=False)]
    got, back, _ = _through(codec, Fault("bus_off", "block", Expect("watchdog", "stop"), at_frame=2, duration_s=5.0),
                            [_wheel(codec, k) for k in range(5)], feedback=feedback)
    assert [c for c, _ in _counters(codec, got)] == [0, 1] and back == []
    babble = Fault("babble", "babble", Expect("watchdog", "stop"), at_s=0.0, duration_s=5.0, rate_hz=5000,
                   babble_id=0x010)
    got, _, _ = _through(codec, babble, [_wheel(codec, k) for k in range(5)], wait_s=0.2)
    assert not any(m.arbitration_id == WHEEL_COMMAND for m in got[1:])        # the first opened the window
    assert sum(m.arbitration_id == 0x010 for m in got) >= 20


def test_masquerade_carries_the_other_frames_payload(codec):
    pan = can.Message(arbitration_id=PAN_COMMAND, is_extended_id=False,
                      data=codec.encode(PAN_COMMAND, {"PanVelocity": 0.2, "Mode": 1}, 7))
    sent = [pan] + [_wheel(codec, k) for k in range(5)]
    got, _, _ = _through(codec, _fault("masquerade", source="PanCommand", frames=1, at_frame=2), sent)
    w = [m for m in got if m.arbitration_id == WHEEL_COMMAND]
    assert bytes(w[2].data) == bytes(pan.data)                         # its CRC is the pan's: wrong here
    got, _, _ = _through(codec, _fault("masquerade", source="PanCommand", frames=1, at_frame=2, recompute_crc=True),
                         sent)
    w = [m for m in got if m.arbitration_id == WHEEL_COMMAND]
    assert bytes(w[2].data[:6]) == bytes(pan.data[:6]) and _counters(codec, w)[2] == (2, True)


def test_a_plan_is_strict_and_names_the_file_and_key(tmp_path):
    from harness.faults import load_plan

    def plan(text):
        p = tmp_path / "plan.yaml"
        p.write_text(text)
        return p

    base = ("faults:\n  - {name: a, kind: drop, at_s: 1, frames: 1, expect: {detected_by: motor_node, "
            "reaction: ride_through}}\n")
    assert load_plan(plan(base)).faults[0].kind == "drop"
    cases = [
        (base.replace("frames: 1", "frames: 1, colour: red"), "faults[0].colour", "unknown key"),
        (base.replace("kind: drop", "kind: melt"), "faults[0].kind", "must be one of"),
        (base.replace("at_s: 1,", "at_s: 1, at_frame: 2,"), "faults[0].at_s", "exactly one of at_s and at_frame"),
        (base.replace("frames: 1", "frames: 1, frame: WheelCmd"), "faults[0].frame", "not a message"),
        (base.replace("ride_through}", "ride_through, statuses: [FINE]}"), "faults[0].expect.statuses",
         "not an E2E status"),
        (base + "  - {name: a, kind: drop, at_s: 1, frames: 1, expect: {detected_by: none, reaction: stop}}\n",
         "faults", "unique"),
        ("duration_s: 2\n" + base.replace("at_s: 1, frames: 1", "at_s: 1, duration_s: 1.5"), "faults[0].at_s",
         "must end before the run"),
    ]
    for text, key, reason in cases:
        with pytest.raises(ConfigError) as exc:
            load_plan(plan(text))
        assert exc.value.key == key and reason in exc.value.reason and exc.value.path == str(tmp_path / "plan.yaml")


def test_the_shipped_plan_covers_every_fault_class():
    from drivers.can.faults import KINDS
    from harness.faults import load_plan

    plan = load_plan("bench")
    assert {f.kind for f in plan.faults} == set(KINDS)
    assert {f.frame for f in plan.faults} >= {"WheelCommand", "WheelPositionFeedback", "PanFeedback"}


# -- the bench on the HIL mission ----------------------------------------------------------
def _decode_log(codec, path):
    """The faulted bus's log, read by python-can's reader: (timestamp, id, counter or
    None (a bad CRC or DLC), signals or None)."""
    out = []
    for m in can.LogReader(str(path)):
        try:
            sig = codec.decode(m.arbitration_id, bytes(m.data), m.dlc)
            out.append((m.timestamp, m.arbitration_id, int(sig["AliveCounter"]), sig))
        except Exception:
            out.append((m.timestamp, m.arbitration_id, None, None))
    return out


def _last_applied(rows, fid: int, before: float) -> float:
    """The time of the last frame of ``fid`` before ``before`` that the receiver's
    rule applies (a valid CRC and DLC, the counter 1 or 2 past the last applied one)."""
    last, t_last = None, None
    for t, f, c, _ in rows:
        if f != fid or c is None or t >= before:
            continue
        if last is None or (c - last) % 16 in (1, 2):
            last, t_last = c, t
    return t_last


@pytest.mark.slow
def test_bench_verdicts_against_the_faulted_bus_log(tmp_path, codec):
    """Three faults on the HIL mission, each checked on the log of the motor node's
    side (a tap of its own, read by python-can and decoded by the DBC): the dropped
    frames are missing exactly where the plan put them; the node's rejection count, as
    its own feedback frames report it, is the number of invalid frames injected; the
    watchdog's stop (the node's status bit on the bus) comes the watchdog's timeout
    after the last valid command on the wire."""
    from harness.faults import judge, load_plan, run_fault

    (tmp_path / "plan.yaml").write_text("""\
scenario: nominal.yaml
duration_s: 5.0
faults:
  - {name: drop2, kind: drop, at_frame: 12, frames: 2,
     expect: {detected_by: watchdog, reaction: stop}}
  - {name: dup, kind: duplicate, at_frame: 12, frames: 4,
     expect: {detected_by: motor_node, reaction: ride_through, statuses: [REPEATED]}}
  - {name: crc, kind: corrupt, target: crc, at_frame: 12, frames: 1,
     expect: {detected_by: motor_node, reaction: ride_through, statuses: [ERROR]}}
""")
    plan = load_plan(tmp_path / "plan.yaml")
    # dropped: the controller's 12th and 13th WheelCommand are not on the node's side
    ev = run_fault(plan, plan.faults[0], tmp_path / "drop2")
    ctl = [c for _, fid, c, _ in _decode_log(codec, tmp_path / "drop2" / "can.log") if fid == WHEEL_COMMAND]
    node = [c for _, fid, c, _ in _decode_log(codec, tmp_path / "drop2" / "node.can.log") if fid == WHEEL_COMMAND]
    assert node[:12] == ctl[:12] and node[12:20] == ctl[14:22]
    assert [i.after for i in ev.injections] == [None, None]
    # the watchdog: the first feedback frame with its status bit, after the last valid command
    rows = _decode_log(codec, tmp_path / "drop2" / "node.can.log")
    trip = next(t for t, fid, c, sig in rows if fid == WHEEL_SPEED and sig and int(sig["Status"]) & 1)
    gap = trip - min(_last_applied(rows, fid, trip) for fid in COMMAND_IDS)
    watchdog = codec.watchdog_s()
    assert watchdog <= gap <= watchdog + 0.03, gap          # the node's 10 ms step, the feedback after it
    v = judge(plan.faults[0], ev)
    assert v["pass"], v
    assert abs(v["watchdog_after_last_valid_ms"] / 1e3 - gap) <= 0.012
    # duplicated: four repeats refused, and the node's own count says four
    ev = run_fault(plan, plan.faults[1], tmp_path / "dup")
    node = [c for _, fid, c, _ in _decode_log(codec, tmp_path / "dup" / "node.can.log") if fid == WHEEL_COMMAND]
    repeats = sum(1 for a, b in zip(node, node[1:]) if a == b)
    assert repeats == 4 == len(ev.injections)
    assert ev.summary["can"]["node_rejected_frames"] == 4 and [k for _, k in ev.refusals] == ["counter"] * 4
    assert judge(plan.faults[1], ev)["pass"]
    # a corrupted CRC: the 12th frame on the node's side fails its CRC, and the node counts one refusal
    ev = run_fault(plan, plan.faults[2], tmp_path / "crc")
    after = bytes.fromhex(ev.injections[0].after)
    node = [c for _, fid, c, _ in _decode_log(codec, tmp_path / "crc" / "node.can.log") if fid == WHEEL_COMMAND]
    assert node[12] is None and None not in node[:12] + node[13:20] and after[7] != codec.crc(WHEEL_COMMAND, after)
    assert ev.summary["can"]["node_rejected_frames"] == 1 == len(ev.injections)
    assert judge(plan.faults[2], ev)["pass"]


@pytest.mark.slow
def test_a_wrong_expectation_fails_its_verdict_and_the_command(tmp_path):
    """A plan that says a CRC error is accepted (detected by nobody, ridden through)
    fails: the node refuses the frame; ``harness faults`` exits 1 and says why."""
    from harness.cli import main

    (tmp_path / "plan.yaml").write_text("""\
duration_s: 4.0
faults:
  - {name: crc_accepted, kind: corrupt, target: crc, at_s: 1.5, frames: 1,
     expect: {detected_by: none, reaction: ride_through}}
  - {name: burst_ridden_through, kind: drop, at_s: 1.5, duration_s: 0.9,
     expect: {detected_by: watchdog, reaction: ride_through}}
  - {name: crc_repeated, kind: corrupt, target: crc, at_s: 1.5, frames: 1,
     expect: {detected_by: motor_node, reaction: ride_through, statuses: [REPEATED]}}
""")
    assert main(["faults", str(tmp_path / "plan.yaml"), "--out", str(tmp_path / "out")]) == 1
    rep = json.loads((tmp_path / "out" / "faults.json").read_text())
    v = {f["name"]: f for f in rep["faults"]}
    assert rep["failed"] == 3 and not any(f["pass"] for f in rep["faults"])
    assert v["crc_accepted"]["detected_by"] == ["motor_node"] and v["crc_accepted"]["rejected"] == {"crc": 1}
    assert v["crc_accepted"]["failures"] == ["expected no detection, detected by motor_node"]
    assert v["burst_ridden_through"]["failures"] == ["expected ride_through, the wheels did stop"]
    assert v["crc_repeated"]["failures"] == ["the motor node never assigned REPEATED"]
    assert (tmp_path / "out" / "faults.md").read_text().count("**FAIL**") == 3


# -- the cycle-time monitor of check-frames -------------------------------------------------
def test_the_cycle_time_monitor_places_every_violation_in_the_log(tmp_path, codec):
    """A log written by python-can's writer with the commands every 150 ms but one
    interval of 400 ms and one of 20 ms, and the wheel speeds every 10 ms but one
    of 40 ms: each violation is found at the line that ends it; the commands' fail
    the check, the feedback's only with ``--cycle-ids all``; an absolute window
    flags what lies outside it."""
    from harness.canlog import check_frames
    from harness.cli import main

    fb = codec.encode(WHEEL_SPEED, {"LeftWheelSpeed": 0.0, "RightWheelSpeed": 0.0, "Status": 0,
                                    "RejectedFrames": 0, "Mode": 1}, 0)
    t_cmd = [0.15 * k for k in range(10)]
    t_cmd = t_cmd[:5] + [t + 0.25 for t in t_cmd[5:]]           # 0.60 -> 1.00: a 400 ms interval
    t_cmd.insert(8, t_cmd[7] + 0.02)                              # and one 20 ms after a frame
    events = [(t, "cmd", k) for k, t in enumerate(t_cmd)]
    t_fb = [0.01 * k for k in range(150)]
    t_fb = [t for t in t_fb if not 0.805 < t < 0.835]            # 0.80 -> 0.84: a 40 ms gap
    events += [(t + 0.003, "fb", k) for k, t in enumerate(t_fb)]
    events.sort()
    log = tmp_path / "can.log"
    w = can.CanutilsLogWriter(str(log), channel="vcan0")
    lines = {}
    for n, (t, what, k) in enumerate(events, 1):
        if what == "cmd":
            msg = _wheel(codec, k)
        else:
            msg = can.Message(arbitration_id=WHEEL_SPEED, data=fb, is_extended_id=False)
        msg.timestamp = 1000.0 + t
        w.on_message_received(msg)
        lines[(what, k)] = n
    w.stop()
    rep = check_frames(log)
    c = rep["cycle_times"]["WheelCommand"]
    # 0.60 -> 1.00 s and 1.30 -> 1.32 s; the 130 ms after the extra frame lies within ± 75 ms
    assert [(p["line"], round(p["interval_ms"])) for p in c["placed"]] == [(lines[("cmd", 5)], 400),
                                                                          (lines[("cmd", 8)], 20)]
    assert c["violations"] == 2 and c["frames"] == len(t_cmd)
    f = rep["cycle_times"]["WheelSpeedFeedback"]
    assert t_fb[80] == pytest.approx(0.80) and t_fb[81] == pytest.approx(0.84)
    assert f["violations"] == 1 and f["placed"][0]["line"] == lines[("fb", 81)]
    assert round(f["placed"][0]["interval_ms"]) == 40
    assert not rep["ok"] and any("WheelCommand" in v and "cycle-time" in v for v in rep["violations"])
    assert not any("WheelSpeedFeedback" in v for v in rep["violations"])
    assert any("WheelSpeedFeedback" in v for v in check_frames(log, cycle_ids="all")["violations"])
    wide = check_frames(log, cycle_rel=10.0, cycle_abs_ms=(100.0, 500.0))
    assert wide["cycle_times"]["WheelCommand"]["violations"] == 1      # the 20 ms interval alone
    assert wide["cycle_times"]["WheelSpeedFeedback"]["violations"] == len(t_fb) - 1     # 10 ms: outside
    assert main(["check-frames", str(log), "--cycle-abs-ms", "5,1"]) == 2


def test_bad_command_line_values_are_refused_with_their_option(tmp_path, capsys):
    """check-frames' cycle options and faults' channels: exit 2, the option named,
    nothing run."""
    from harness.cli import main

    log = tmp_path / "can.log"
    log.write_text("(1000.000000) vcan0 110#0000000000000000\n")
    assert main(["check-frames", str(log), "--cycle-rel", "0"]) == 2
    assert "--cycle-rel must be > 0" in capsys.readouterr().err
    assert main(["check-frames", str(log), "--cycle-abs-ms", "a,b"]) == 2
    assert "--cycle-abs-ms" in capsys.readouterr().err
    assert main(["check-frames", str(log), "--cycle-ids", "110,zz"]) == 2
    assert "--cycle-ids: value: 'zz' is not a hexadecimal CAN identifier" in capsys.readouterr().err
    out = tmp_path / "out"
    assert main(["faults", "bench", "--channels", "vcan0,vcan0", "--out", str(out)]) == 2
    assert "two different channels" in capsys.readouterr().err
    assert main(["faults", "bench", "--interface", "socketcan", "--out", str(out)]) == 2
    assert "name the two channels" in capsys.readouterr().err
    assert main(["faults", "bench", "--only", "no_such_fault", "--out", str(out)]) == 2
    assert "no such fault" in capsys.readouterr().err
    for flag, value in (("--can-lead-ms", "0"), ("--feedback-timeout-ms", "nan"), ("--feedback-timeout-ms", "-5")):
        assert main(["faults", "bench", flag, value, "--out", str(out)]) == 2
        assert f"{flag}: value: must be a number of ms > 0" in capsys.readouterr().err
    assert not out.exists()


def test_wheel_turns_integrate_the_node_speeds_over_the_window():
    """Constant speeds for 1 s, then a linear ramp to rest over 0.5 s: each wheel's
    turn over a window is the exact integral (the trapezoid rule is exact on both)."""
    from harness.faults import _wheel_turns

    ticks = [(0.01 * k, 2.0, -1.0, 0.0) for k in range(101)]
    ticks += [(1.0 + 0.01 * k, 2.0 * (1 - k / 50), -1.0 * (1 - k / 50), 0.0) for k in range(1, 51)]
    left, right = _wheel_turns(ticks, 0.5, 2.0)
    assert left == pytest.approx(2.0 * 0.5 + 0.5 * 2.0 * 0.5, abs=1e-9)
    assert right == pytest.approx(-1.0 * 0.5 - 0.5 * 1.0 * 0.5, abs=1e-9)
    assert _wheel_turns(ticks, 3.0, 4.0) == (0.0, 0.0)


def test_the_stop_watch_times_the_first_stop_frame_of_the_wheel_command(codec):
    """On a bus between processes the bench takes the controller's loop end from the
    wire: the first wheel command in mode 0 (the stop frames), not a run frame, not
    the pan's stop, not a later stop."""
    from harness.faults import _StopWatch

    def frame(fid, mode, k):
        sig = {"LeftWheelVelocity": 0.0, "RightWheelVelocity": 0.0, "Mode": mode} if fid == 0x110 else \
            {"PanVelocity": 0.0, "Mode": mode}
        full = {s.name: 0 for s in codec.message(fid).signals if s.name not in ("AliveCounter", "CRC")}
        return can.Message(arbitration_id=fid, data=codec.encode(fid, {**full, **sig}, k), is_extended_id=False)

    watch = _StopWatch()
    for k in range(3):
        watch.on_message_received(frame(0x110, 1, k))
    watch.on_message_received(frame(0x111, 0, 3))
    assert watch.first_stop is None
    t0 = time.monotonic()
    watch.on_message_received(frame(0x110, 0, 4))
    first = watch.first_stop
    assert first is not None and first >= t0
    watch.on_message_received(frame(0x110, 0, 5))
    assert watch.first_stop == first
