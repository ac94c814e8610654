"""End to end on a real SocketCAN bus (vcan0): the controller and the motor node as
separate processes, the kernel's broadcast manager, can-utils interoperability,
and the faults. Marked ``socketcan``: they run where vcan0 exists (this host, or the
VM that ``test_socketcan_suite`` boots for the whole group); CI treats a skip of
the group as a failure.

Over 500 lines on purpose: every test here runs in the one VM boot of the group,
and splitting the group would boot it more than once."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from drivers.can.codec import VELOCITY_LSB
from harness.canlog import TRACE_ROUNDING
from tests.socketcan_vm import ENABLE, INSIDE, REPO, has_can_interface, host_has_vcan0, run_in_vm, vm_tools

PY = sys.executable
HARNESS = [PY, "-m", "harness"]
CH = ["--channel", "vcan0", "--interface", "socketcan"]
# inside the emulated VM a tick's Python work varies by tens of ms: a wider lead
LEAD = ["--can-lead-ms", "75"] if os.environ.get("HARNESS_SOCKETCAN") == "vm" else []
# and its receiving thread runs behind the bus (measured 2026-12-17, Python there about 50x
# slower, no KVM: the HIL run 0.08-0.63 s, the robot run 0.9-2.8 s; before the log's flushes
# were batched while behind and the bus opened after OpenCV's import, 1-6 s and once 10 s),
# beyond the shipped 600 ms limit
# on feedback age, which then stops every run (exit 3), as it must on a robot. The rule
# itself, with the shipped limit, is tested on the in-process bus
# (tests/test_can_feedback.py); here the limit is widened to what the emulation needs,
# and the figures record the lag
LEAD += ["--feedback-timeout-ms", "10000"] if os.environ.get("HARNESS_SOCKETCAN") == "vm" else []

# a mission that converges in about 12 s from near the goal (kinematic world, exact sensors)
SHORT = """\
name: vcan_short
seed: 0
driver: hil
Ts: 0.15
duration: {duration}
robot: {cfg}/robot.yaml
control: {cfg}/controller.yaml
camera: {{fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0, width: 640, height: 480}}
target: {{position: [6.0, 0.0, 0.70], yaw: 3.141592653589793, size: 0.30}}
desired: {{distance: 1.0, lateral: 0.0}}
start: {{x: 4.4, y: 0.15, theta: -0.05, pan: 0.06}}
obstacles: []
sensors: {{sonar: {{model: exact}}}}
"""


def _scenario(tmp: Path, duration: float) -> Path:
    p = tmp / f"vcan_{int(duration)}.yaml"
    p.write_text(SHORT.format(duration=duration, cfg=REPO / "configs"))
    return p


# -- the group's runner ----------------------------------------------------------------

# the files that hold socketcan tests (tests/test_guides.py: the vcan guide's block),
# this one first: its module's motor node is off vcan0 before the guide starts its own
GROUP_FILES = ("tests/test_socketcan.py", "tests/test_guides.py")


@pytest.mark.vm
@pytest.mark.slow
@pytest.mark.pybullet           # the group's robot run records its camera video with PyBullet
def test_socketcan_suite(tmp_path):
    """Runs the socketcan group inside one VM when this kernel has no vcan."""
    if INSIDE or host_has_vcan0():
        pytest.skip("vcan0 is available here: the socketcan tests run directly in this session")
    prefix, why = vm_tools()
    if prefix is None:
        msg = f"SocketCAN tests cannot run: no vcan0 on this host and {why}; {ENABLE}"
        if os.environ.get("HARNESS_CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    expected = _group_ids()
    results = tmp_path / "junit.xml"
    started = Path(f"{results}.started")
    for attempt in (1, 2):
        # 30 min: the group takes about 15 in emulation on an idle machine (Python there about
        # 50x slower) and more on a loaded one; the limit guards against a hung guest only
        proc = run_in_vm(["-m", "socketcan", *GROUP_FILES, "-o", "addopts=-ra", "--durations=0"], timeout=1800,
                         results=results, rwdir=tmp_path, verbose=attempt == 2)
        if started.exists() or attempt == 2:
            break
        # the guest never ran the script (seen once: rc 0, no output): a start-up failure of
        # the VM, not of a test; one retry, with the guest's boot console shown, and reported
        warnings.warn(f"the VM did not start the guest script (rc {proc.returncode}); retried once with its "
                      f"boot console. Console:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    out = (tmp_path / "junit.xml.out").read_text() if (tmp_path / "junit.xml.out").exists() else ""
    console = f"console (rc {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert started.exists(), f"the VM never started the guest script, twice; {console}"
    assert results.exists(), f"the guest started but wrote no test report; pytest said:\n{out[-3000:]}\n{console}"
    suite = ET.parse(results).getroot()
    suite = suite.find("testsuite") if suite.tag == "testsuites" else suite
    fails, errs, skips = (int(suite.get(k, 0)) for k in ("failures", "errors", "skipped"))
    ran = sorted(f"{c.get('classname').replace('.', '/')}.py::{c.get('name')}" for c in suite.iter("testcase"))
    print(out[-4000:])
    figures = tmp_path / "figures.json"
    if figures.exists():
        print("figures measured in the VM (emulated, no KVM):", figures.read_text())
    # every test of the group ran there, and passed: none lost, skipped or deselected
    assert fails == 0 and errs == 0 and skips == 0, out[-6000:]
    assert ran == expected, (sorted(set(expected) - set(ran)), sorted(set(ran) - set(expected)), out[-3000:])


def _group_ids() -> list[str]:
    """The ids of the socketcan group, as pytest collects them where vcan0 exists."""
    proc = subprocess.run([PY, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", "-m", "socketcan",
                           *GROUP_FILES], cwd=REPO, capture_output=True, text=True,
                          env=dict(os.environ, HARNESS_SOCKETCAN="vm"))
    ids = sorted(line for line in proc.stdout.splitlines() if line.split("::")[0] in GROUP_FILES)
    assert proc.returncode == 0 and ids, proc.stdout + proc.stderr
    return ids


# -- the group ---------------------------------------------------------------------------

def socketcan(test):
    """The group: needs vcan0, and its processes on the bus take seconds."""
    return pytest.mark.slow(pytest.mark.socketcan(test))


def _figures(update: dict) -> None:
    """Figures for the closing note, next to the junit report when in the VM."""
    path = Path(os.environ.get("HARNESS_FIGURES", "/tmp/harness_socketcan_figures.json"))
    data = json.loads(path.read_text()) if path.exists() else {}
    data.update(update)
    path.write_text(json.dumps(data, indent=2))


class Candump:
    """``candump -L CHANNEL`` into a file for the duration of a block."""

    def __init__(self, path: Path, channel: str = "vcan0"):
        self.path, self.channel = path, channel

    def __enter__(self):
        self.fh = open(self.path, "w")
        self.proc = subprocess.Popen(["candump", "-L", self.channel], stdout=self.fh, stderr=subprocess.DEVNULL)
        time.sleep(0.3)
        return self

    def __exit__(self, *exc):
        time.sleep(0.3)
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=10)
        self.fh.close()


def _frames(path: Path, ids=(0x110, 0x111)):
    import can
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path)) if m.arbitration_id in ids]


def _streams(path: Path, ids=(0x110, 0x111)) -> dict[int, list[bytes]]:
    """Each identifier's frames in order. Two logs of one bus agree per identifier,
    not across identifiers: the two broadcast-manager timers can fire together on two
    CPUs, and the kernel then hands the pair to each socket in its own order (seen in
    the 2-CPU VM: candump and python-can swapped 4 of 1,900 simultaneous pairs at
    10 ms, nothing lost)."""
    out = {fid: [] for fid in ids}
    for fid, data in _frames(path, ids):
        out[fid].append(data)
    return out


def _no_run_frame_after_stop(path: Path) -> None:
    """Once the stop frames (mode 0) are out, nothing commands the motors again (a
    broadcast-manager task left running would)."""
    frames = _frames(path)
    first_stop = next(i for i, (_, d) in enumerate(frames) if d[6] >> 4 == 0)
    late = [(hex(f), d.hex()) for f, d in frames[first_stop:] if d[6] >> 4 == 1]
    assert not late, f"run frames after the stop frames: {late[:4]} ({len(late)})"


# a test-only knob: the node's watchdog made late (ms), which the watchdog test must catch
WATCHDOG_MS = os.environ.get("HARNESS_TEST_WATCHDOG_MS")
# the node's ticks in the emulated VM come up to ~20 ms late, and 64 ms once on a slower
# host (2026-12-17); a watchdog 100 ms late must still fail (HARNESS_TEST_WATCHDOG_MS=550)
WATCHDOG_SLACK_S = 0.08 if os.environ.get("HARNESS_SOCKETCAN") == "vm" else 0.05


@pytest.fixture(scope="module")
def motor_node(tmp_path_factory):
    report = tmp_path_factory.mktemp("node") / "report.json"
    knob = ["--watchdog-ms", WATCHDOG_MS] if WATCHDOG_MS else []
    proc = subprocess.Popen(HARNESS + ["motor-node", *CH, "--report", str(report), *knob], stderr=subprocess.PIPE,
                            text=True)
    line = proc.stderr.readline()          # its banner: it is on the bus
    assert "motor-node: on" in line, line
    yield proc
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)


def _start_run(tmp: Path, duration: float, out: Path, extra=(), channel: str = "vcan0"):
    ch = ["--channel", channel, "--interface", "socketcan"]
    return subprocess.Popen(HARNESS + ["run", str(_scenario(tmp, duration)), "--driver", "hil", *ch, "--world",
                                       "kinematic", "--out", str(out), "--quiet", "--no-plots", *LEAD, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_commands(path: Path, timeout: float = 120.0) -> None:
    """Until the run's log holds a command frame: while the run goes it is the staged
    file beside can.log (renamed when the outputs are written)."""
    from drivers.base import staged_path

    t0 = time.time()
    while time.time() - t0 < timeout:
        for p in (staged_path(path), path):
            if p.exists() and " 110#" in p.read_text():
                return
        time.sleep(0.2)
    raise AssertionError("no command frame on vcan0")


@socketcan
def test_fuzzed_frames_on_vcan0_are_counted_never_applied(tmp_path):
    import can
    import numpy as np

    from drivers.can.codec import PAN_COMMAND, WHEEL_COMMAND, Codec
    report = tmp_path / "report.json"
    node = subprocess.Popen(HARNESS + ["motor-node", *CH, "--report", str(report)], stderr=subprocess.PIPE, text=True)
    assert "motor-node: on" in node.stderr.readline()
    c = Codec()
    bus = can.Bus(channel="vcan0", interface="socketcan")
    rng = np.random.default_rng(5)
    sent_bad = 0
    try:
        counter = {WHEEL_COMMAND: -1, PAN_COMMAND: -1}
        valid = 0

        def send_valid():
            nonlocal valid
            for fid in (WHEEL_COMMAND, PAN_COMMAND):
                counter[fid] = (counter[fid] + 1) % 16
                sig = ({"LeftWheelVelocity": 0.2, "RightWheelVelocity": 0.2} if fid == WHEEL_COMMAND
                       else {"PanVelocity": 0.1})
                bus.send(can.Message(arbitration_id=fid, data=c.encode(fid, dict(sig, Mode=1), counter[fid]),
                                     is_extended_id=False))
                valid += 1

        send_valid()
        kinds = [0, 0, 0, 0]
        for k in range(300):
            if k % 5 == 0:                               # the genuine stream, so the watchdog never trips
                send_valid()
            fid = int(rng.choice([WHEEL_COMMAND, PAN_COMMAND]))
            good = bytearray(c.encode(fid, {"Mode": 1}, counter[fid] + 1))
            kind = k % 4
            kinds[kind] += 1
            if kind == 0:
                good[int(rng.integers(6))] ^= 0x5A
                if c.crc(fid, good) == good[7]:          # the corruption happens to keep the CRC valid
                    good[7] ^= 0x01
                msg = can.Message(arbitration_id=fid, data=bytes(good), is_extended_id=False)
            elif kind == 1:                              # a repeat of the last valid counter
                msg = can.Message(arbitration_id=fid, data=c.encode(fid, {"Mode": 1}, counter[fid]),
                                  is_extended_id=False)
            elif kind == 2:
                msg = can.Message(arbitration_id=fid, data=bytes(good[:5]), is_extended_id=False)
            else:
                msg = can.Message(arbitration_id=0x5A0 + k % 16, data=bytes(good), is_extended_id=False)
            bus.send(msg)
            sent_bad += 1
            time.sleep(0.005)
        time.sleep(3.0)                                  # an emulated VM's node may lag behind
    finally:
        bus.shutdown()
        node.send_signal(signal.SIGTERM)
        node.wait(timeout=60)
    rep = json.loads(report.read_text())
    rej = rep["rejected"]
    # every frame counted; corrupted, short and foreign frames can never be accepted
    assert rep["accepted"] + rep["rejected_total"] == valid + sent_bad
    assert (rej["crc"], rej["dlc"], rej["id"]) == (kinds[0], kinds[2], kinds[3])
    # a repeated counter is refused, except as the first frame after a watchdog trip
    # (re-synchronisation; an emulated VM's node can lag past 450 ms)
    resync = rep["accepted"] - valid
    assert 0 <= resync <= 2 * rep["watchdog_trips"] and rej["counter"] == kinds[1] - resync
    _figures({"fuzz_sent": sent_bad, "fuzz_watchdog_trips": rep["watchdog_trips"]})


@socketcan
def test_hil_mission_on_vcan0(tmp_path, motor_node):
    """The loop closes through vcan0 and a separate motor-node process; the harness's
    log and candump's agree; check-frames passes against the trace."""
    out = tmp_path / "run"
    with Candump(tmp_path / "candump.log"):
        proc = _start_run(tmp_path, 20.0, out)
        stdout, stderr = proc.communicate(timeout=400)
    if (out / "can.log").exists():          # the next test replays it, whatever this one finds
        (tmp_path.parent / "hil_can.log").write_text((out / "can.log").read_text())
    assert proc.returncode == 0, stdout + stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["lost_steps"] == 0
    assert s["driver_info"]["schedule"] == "kernel broadcast manager"
    rc = subprocess.run(HARNESS + ["check-frames", str(out / "can.log"), "--trace", str(out / "trace.csv"), "--json"],
                        capture_output=True, text=True)
    rep = json.loads(rc.stdout)
    wc, pc = rep["commands"]["WheelCommand"], rep["commands"]["PanCommand"]
    for c in (wc, pc):
        assert c["crc"] == c["dlc"] == c["range"] == c["jumps"] == 0
    _skips_come_from_the_schedule(rep, s)
    # the node refuses a repeat (and a jump); what it reported refusing, in its feedback
    # until the link closed, cannot exceed the repeats candump's log shows
    assert s["can"]["node_rejected_frames"] <= wc["repeats"] + pc["repeats"], (s["can"], wc, pc)
    # what the frames carry is data, not timing: on a host and in the emulated VM alike
    _frames_carry_the_trace(rep)
    if INSIDE:
        _phase_lock_under_emulation(rep, rc.returncode)
    else:
        assert rc.returncode == 0, rep["violations"]
    dev = rep["commands"]["WheelCommand"]["period_deviation_ms"]
    _figures({"bcm_period_deviation_ms_wheel": dev, "hil_deadline_misses": s["deadline_misses"],
              "bcm_repeats_wheel": wc["repeats"], "bcm_skips": wc["skips"] + pc["skips"],
              "schedule_advanced": s["can"]["schedule_advanced"], "bcm_frames_wheel": wc["frames"],
              "node_rejected_frames": s["can"]["node_rejected_frames"], "watchdog_trips": s["can"]["watchdog_trips"],
              "commands_never_sent": rep["trace"]["skipped"], "frames_mismatched": rep["trace"]["mismatched"],
              "hil_realtime_factor": s["realtime_factor"], "hil_steps": s["steps"],
              "hil_rx_lag_max_ms": s["can"]["rx_lag_max_ms"], "hil_log_flushes": s["can"]["log_flushes"],
              "hil_logged_frames": s["can"]["logged_frames"]})
    # candump -L saw exactly the command frames the harness logged
    assert _streams(tmp_path / "candump.log") == _streams(out / "can.log")
    _no_run_frame_after_stop(tmp_path / "candump.log")


# The phase lock in the emulated VM (no KVM): a tick's Python work there varies by tens
# of ms, more than a host's lead allows, so some updates land after the transmission
# meant for them (a repeat, then a command that never went out), and the kernel's own
# timer fires up to ~120 ms late at times. So check-frames fails there on timing alone,
# and the timing is bounded instead. Measured with the VM's 75 ms lead: 5-26 repeats
# and 9-17 commands never sent in 135 frames (at most a fifth), period deviation p50
# 0.3-0.5 ms. A lock lost for good (the sender before its lag rule: 86 repeats in 120
# frames) is far above these bounds; a schedule that does not keep 150 ms moves the
# median.
EMULATED_MAX_LATE_FRACTION = 1 / 3
EMULATED_MAX_P50_DEVIATION_MS = 5.0
EMULATED_MAX_DEVIATION_MS = 300.0        # two periods: measured 85-124 ms at worst
# the violations check-frames may report in the VM, and nothing else
EMULATED_TIMING = (re.compile(r"^(WheelCommand|PanCommand): \d+ (repeats|skips)$"),
                   re.compile(r"^(WheelCommand|PanCommand): a period deviates by [\d.]+ ms from \d+ ms "
                              r"\(tolerance \d+ ms\)$"),
                   re.compile(r"^trace: \d+ commands never went out \(replaced before their transmission: "
                              r"the loop ran late\)$"),
                   # the cycle-time monitor's view of the same late periods
                   re.compile(r"^(WheelCommand|PanCommand): \d+ intervals outside the cycle-time window "
                              r"\(cycle \d+ ms; .*\)$"))


def _frames_carry_the_trace(rep: dict) -> None:
    """check-frames' ``--trace`` report: every frame that went out is one of trace.csv's
    commands to half a bit, and every frame is placed (the loop's final zero may go
    out after the last row)."""
    t = rep["trace"]
    assert t["compared"] > 0 and t["mismatched"] == 0, (t["mismatched"], {k: x["mismatches"] for k, x in
                                                                         t["per_id"].items()})
    assert all(x["compared"] + x["final_zero"] == x["frames"] for x in t["per_id"].values()), t
    assert t["max_abs_diff_rad_s"] <= 0.5 * VELOCITY_LSB + TRACE_ROUNDING, t


def _skips_come_from_the_schedule(rep: dict, s: dict) -> None:
    """A counter 2 past the last (a skip: one frame lost, inside the node's E2E window)
    happens only where the echo ran late and the sender advanced the counter on its
    schedule's word for a payload a late kernel timer had not sent yet: never more
    skips than such advances (on a host with a current echo, none). Jumps of 3 or
    more, which the node refuses, never."""
    skips = sum(c["skips"] for c in rep["commands"].values())
    assert skips <= s["can"]["schedule_advanced"], (skips, s["can"])


def _only_emulation_timing(rep: dict, returncode: int) -> None:
    """check-frames' verdict in the VM: its only violations are the timing kinds the
    emulation causes (repeats, skips, periods off, commands never sent), and its exit
    status says whether there were any."""
    others = [v for v in rep["violations"] if not any(r.match(v) for r in EMULATED_TIMING)]
    assert not others, rep["violations"]
    assert returncode == (1 if rep["violations"] else 0), rep["violations"]


def _phase_lock_under_emulation(rep: dict, returncode: int) -> None:
    """``_only_emulation_timing``, and each kind bounded."""
    t = rep["trace"]
    _only_emulation_timing(rep, returncode)
    for c in rep["commands"].values():
        assert c["repeats"] + c["skips"] <= EMULATED_MAX_LATE_FRACTION * c["run_frames"], c
        assert c["period_deviation_ms"]["p50"] <= EMULATED_MAX_P50_DEVIATION_MS, c
        assert c["period_deviation_ms"]["max"] <= EMULATED_MAX_DEVIATION_MS, c
    assert t["skipped"] <= EMULATED_MAX_LATE_FRACTION * t["rows"], t


@socketcan
def test_canplayer_and_replay_reproduce_a_harness_log(tmp_path, motor_node):
    src = tmp_path.parent / "hil_can.log"
    if not src.exists():
        pytest.fail("needs the log of test_hil_mission_on_vcan0")
    want = _frames(src)
    with Candump(tmp_path / "played.log"):
        subprocess.run(["canplayer", "-I", str(src)], check=True, timeout=120)
    assert _frames(tmp_path / "played.log") == want
    with Candump(tmp_path / "replayed.log"):
        subprocess.run(HARNESS + ["replay", str(src), *CH, "--ids", "110,111"], check=True, timeout=300)
    assert _frames(tmp_path / "replayed.log") == want


def _feedback(path: Path):
    import can

    from drivers.can.codec import WHEEL_SPEED, Codec
    c = Codec()
    return [(m.timestamp, c.decode(WHEEL_SPEED, bytes(m.data))) for m in can.LogReader(str(path))
            if m.arbitration_id == WHEEL_SPEED]


def _watchdog_as_specified(log: Path, figures: str = "sigkill") -> None:
    """The node's watchdog in a candump log of a controller that died: it trips 3
    periods (450 ms) after the last valid command, plus one 10 ms node tick; in the
    emulated VM the node's Python ticks late by up to ~20 ms more (measured 456-470 ms
    there). A node whose watchdog is 100 ms late fails this (HARNESS_TEST_WATCHDOG_MS=550
    in the VM; test_the_watchdog_check_fails_a_late_watchdog on synthetic logs). Then the wheels are
    at rest soon after (80 rad/s² from at most 12 rad/s: 150 ms)."""
    from drivers.can.motor_node import MotorNodeCfg

    # every time from candump's one clock: the last valid command of the dead
    # controller's broadcast manager, then the node's feedback (the kill's time.time() is
    # another clock: once 130 ms apart in the VM)
    t_last = _last_valid_command(log)
    fb = [(t, s) for t, s in _feedback(log) if t > t_last]
    t_wd = next((t for t, s in fb if int(s["Status"]) & 0x01), None)
    assert t_wd is not None, f"{log}: the watchdog never tripped after the last valid command"
    t_still = next((t for t, s in fb if int(s["Status"]) & 0x01 and s["LeftWheelSpeed"] == 0
                    and s["RightWheelSpeed"] == 0), None)
    assert t_still is not None, f"{log}: the wheels never came to rest after the watchdog"
    late = (t_wd - t_last) - MotorNodeCfg().watchdog_s
    _figures({f"{figures}_watchdog_after_last_command_ms": round((t_wd - t_last) * 1e3, 1),
              f"{figures}_standstill_after_last_command_ms": round((t_still - t_last) * 1e3, 1),
              "watchdog_ms": WATCHDOG_MS})
    assert -0.02 <= late <= WATCHDOG_SLACK_S, \
        f"watchdog {1e3 * (t_wd - t_last):.0f} ms after the last command; {_timeline(log, t_last, t_wd)}"
    assert t_still - t_wd <= 0.15 + WATCHDOG_SLACK_S, f"at rest {1e3 * (t_still - t_wd):.0f} ms after the trip"


def _timeline(log: Path, t_last: float, t_wd: float, n: int = 16) -> str:
    """What a failed watchdog check needs to be read: the log's commands (counter, mode)
    and changes of the node's status (bits, rejected count) up to the trip, relative to
    the last valid command."""
    import can

    from drivers.can.codec import PAN_COMMAND, WHEEL_COMMAND, WHEEL_SPEED, Codec, FrameError

    codec, out, prev = Codec(), [], None
    for m in can.LogReader(str(log)):
        if m.timestamp > t_wd or m.arbitration_id not in (WHEEL_COMMAND, PAN_COMMAND, WHEEL_SPEED):
            continue
        try:
            sig = codec.decode(m.arbitration_id, bytes(m.data), m.dlc)
        except FrameError as exc:
            out.append(f"{1e3 * (m.timestamp - t_last):+.0f} 0x{m.arbitration_id:X} {exc.kind}")
            continue
        if m.arbitration_id == WHEEL_SPEED:
            now = (int(sig["Status"]), int(sig["RejectedFrames"]))
            if now != prev:
                out.append(f"{1e3 * (m.timestamp - t_last):+.0f} status {now[0]} rejected {now[1]}")
            prev = now
        else:
            out.append(f"{1e3 * (m.timestamp - t_last):+.0f} 0x{m.arbitration_id:X} counter "
                       f"{int(sig['AliveCounter'])} mode {int(sig['Mode'])}")
    return f"the log to the trip (ms from the last valid command): {'; '.join(out[-n:])}"


def _last_valid_command(log: Path) -> float:
    """Where the node's watchdog starts counting, from a candump log: the earlier of the
    two command identifiers' last frame that the node's E2E rule (the DBC's, as the
    node applies it: the codec's CRC and e2e's counter step) accepts: DLC and CRC valid, the
    alive counter 1 or 2 past the last accepted one, where a watchdog trip (its status
    bit rising in the node's feedback) re-synchronises the counters, as on the node. A
    repeat or a jump is refused and does not feed the watchdog."""
    import can

    from drivers.can.codec import PAN_COMMAND, WHEEL_COMMAND, WHEEL_SPEED, Codec, FrameError
    from drivers.can.e2e import counter_step

    codec, counter, valid, tripped = Codec(), {}, {}, False
    for m in can.LogReader(str(log)):
        fid = m.arbitration_id
        if fid == WHEEL_SPEED:
            try:
                now = bool(int(codec.decode(fid, bytes(m.data), m.dlc)["Status"]) & 0x01)
            except FrameError:
                continue
            if now and not tripped:
                counter = {}
            tripped = now
            continue
        if fid not in (WHEEL_COMMAND, PAN_COMMAND):
            continue
        try:
            c = int(codec.decode(fid, bytes(m.data), m.dlc)["AliveCounter"])
        except FrameError:
            continue
        if 1 <= counter_step(counter.get(fid), c) <= 2:
            counter[fid], valid[fid] = c, m.timestamp
    assert len(valid) == 2, f"{log}: no valid command of {'both ids' if valid else 'either id'}"
    return min(valid.values())


@socketcan
def test_controller_killed_motor_node_stops_within_450_ms(tmp_path, motor_node):
    _watchdog_as_specified(_killed_run(tmp_path, "vcan0"))


@socketcan
def test_a_node_whose_watchdog_is_late_fails_the_watchdog_check(tmp_path):
    """The test-only knob on the real node: one on vcan1 whose watchdog is 100 ms late
    (``--watchdog-ms 550``, what HARNESS_TEST_WATCHDOG_MS sets), the same kill and the
    same check, which must fail on it."""
    if not has_can_interface("vcan1"):
        pytest.skip("no vcan1 here (the VM brings one up): the late node needs a bus of its own")
    node = subprocess.Popen(HARNESS + ["motor-node", "--channel", "vcan1", "--interface", "socketcan",
                                       "--watchdog-ms", "550"], stderr=subprocess.PIPE, text=True)
    try:
        assert "motor-node: on" in node.stderr.readline()
        log = _killed_run(tmp_path, "vcan1")
    finally:
        node.send_signal(signal.SIGTERM)
        node.wait(timeout=60)
    with pytest.raises(AssertionError, match=r"watchdog \d+ ms after the last command") as late:
        _watchdog_as_specified(log, figures="late_node")
    _figures({"late_node_check": str(late.value).splitlines()[0]})


# two of the shipped plan's faults on the commands. In the emulated VM (Python about 50x
# slower, no KVM) the controller's loop overruns its 150 ms period, its link repeats frames
# whose update came late and the node's watchdog trips on the gaps: the verdicts there are
# the emulation's, not the robot's, and are recorded, not asserted (the bench's verdicts are
# asserted in-process, tests/test_guides.py). What is asserted is the wire.
VCAN_FAULTS = ("corrupt_crc", "drop_burst")


@socketcan
def test_fault_bench_on_vcan(tmp_path):
    """The bench on two SocketCAN buses, vcan2 the controller's (a process of its own)
    and vcan3 the motor node's, the gateway between them, checked on candump's logs of
    both: the corrupted command is the only frame on vcan3 whose CRC (computed here by
    crccheck) is wrong, byte for byte as the injection says, and the node refused it
    as its one CRC fault; vcan3 carries exactly the dropped commands fewer than vcan2;
    every other command on vcan3 decodes by the DBC."""
    if not (has_can_interface("vcan2") and has_can_interface("vcan3")):
        pytest.skip("no vcan2 and vcan3 here (the VM brings them up): the bench needs two buses of its own")
    from crccheck.crc import Crc8SaeJ1850

    from drivers.can.codec import Codec

    ctl_log, node_log, out = tmp_path / "vcan2.log", tmp_path / "vcan3.log", tmp_path / "bench"
    only = [a for name in VCAN_FAULTS for a in ("--only", name)]
    with Candump(ctl_log, "vcan2"), Candump(node_log, "vcan3"):
        proc = subprocess.run(HARNESS + ["faults", "bench", "--interface", "socketcan", "--channels", "vcan2,vcan3",
                                         "--out", str(out), "--json", *only, *LEAD],
                              capture_output=True, text=True, timeout=1200)
    rep = json.loads(proc.stdout) if proc.stdout.startswith("{") else None
    assert rep is not None and proc.returncode in (0, 1), proc.stdout[-3000:] + proc.stderr[-3000:]
    assert sorted(v["name"] for v in rep["faults"]) == sorted(VCAN_FAULTS)
    _figures({"vcan_fault_bench_verdicts": [(v["name"], v["pass"], v["failures"], v.get("statuses"),
                                             v.get("stopped_by")) for v in rep["faults"]]})
    injected = {name: json.loads((out / name / "injections.json").read_text()) for name in VCAN_FAULTS}
    # byte 7: CRC-8/SAE-J1850 over the identifier (low, high byte) and bytes 0-6 (the DBC's comment)
    def bad_crc(frames):
        return [(fid, d) for fid, d in frames if d[7] != Crc8SaeJ1850.calc(bytes([fid & 0xFF, fid >> 8]) + d[:7])]
    sent, delivered = _frames(ctl_log, (0x110,)), _frames(node_log, (0x110,))
    assert bad_crc(sent) == []
    assert bad_crc(delivered) == [(0x110, bytes.fromhex(injected["corrupt_crc"][0]["after"]))], injected["corrupt_crc"]
    crc = next(v for v in rep["faults"] if v["name"] == "corrupt_crc")
    # (the emulation's late frames, repeated by the link, are refused too: as counter faults)
    assert crc["injected"] == 1 and crc["rejected"].get("crc") == 1 and set(crc["rejected"]) <= {"crc", "counter"}, crc
    dropped = len(injected["drop_burst"])
    assert dropped >= 5 and len(sent) - len(delivered) == dropped, (len(sent), len(delivered), dropped)
    codec = Codec()
    good = [codec.decode(fid, d) for fid, d in delivered if (fid, d) not in bad_crc(delivered)]
    assert len(good) == len(delivered) - 1 and all("AliveCounter" in g for g in good)


def _killed_run(tmp_path: Path, channel: str) -> Path:
    """A HIL run on ``channel`` whose controller is SIGKILLed after 3 s of commands; the
    candump log of it, 1.5 s past the kill."""
    log = tmp_path / "candump.log"
    with Candump(log, channel):
        proc = _start_run(tmp_path, 120.0, tmp_path / "run", channel=channel)
        _wait_for_commands(log)
        time.sleep(3.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        time.sleep(1.5)
    return log


@socketcan
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sigint_sigterm_send_stop_frames(tmp_path, motor_node, sig, code):
    log = tmp_path / "candump.log"
    from drivers.can.codec import Codec
    c = Codec()
    with Candump(log):
        proc = _start_run(tmp_path, 120.0, tmp_path / "run")
        _wait_for_commands(log)
        time.sleep(2.0)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    last = {fid: c.decode(fid, data) for fid, data in _frames(log)}
    assert last[0x110]["Mode"] == 0 and last[0x110]["LeftWheelVelocity"] == 0 and last[0x110]["RightWheelVelocity"] == 0
    assert last[0x111]["Mode"] == 0 and last[0x111]["PanVelocity"] == 0
    assert (tmp_path / "run" / "summary.json").exists()           # outputs written on the way out


@socketcan
def test_interface_down_mid_run_is_reported_and_the_log_is_complete(tmp_path, motor_node):
    import can

    proc = _start_run(tmp_path, 120.0, tmp_path / "run")
    log = tmp_path / "run" / "can.log"
    _wait_for_commands(log)
    time.sleep(2.0)
    subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
    try:
        _, stderr = proc.communicate(timeout=120)
    finally:
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
    assert proc.returncode == 3, stderr
    assert "driver error" in stderr and "vcan0" in stderr and "Traceback" not in stderr
    frames = list(can.LogReader(str(log)))          # every line parses
    assert len(frames) > 20


# the emulated VM delivers frames hundreds of ms late at times, and on a slower host
# (2026-12-17: an AMD EPYC without AVX-512) the sonar node's process stalled for 2.17 s;
# on a host the default 500 ms
SENSOR_TIMEOUT = ["--sensor-timeout-ms", "5000"] if os.environ.get("HARNESS_SOCKETCAN") == "vm" else []
ROBOT = SHORT.replace("name: vcan_short", "name: vcan_robot").replace("driver: hil", "driver: robot")


SONAR_PERIOD_S = 0.1


def _d_av_follows_the_sonar_truth(rows: list[dict], summary: dict, truth: list) -> None:
    """Each period's d_av against the sonar node's true distance (the fake obstacle
    stays fixed in the world; the robot moves by the motor node's odometry), on the one
    monotonic clock both processes read: trace.csv's t is measured from the run's
    ``t0_monotonic``. A period's sonar frames are at most the receiving thread's worst
    lag plus two sonar periods old, so d_av must lie within 2 cm of the truth at some
    instant of that window; a period whose whole window is inside d+ must have one."""
    t0, d_plus = summary["driver_info"]["t0_monotonic"], summary["control"]["d_plus"]
    window = 1e-3 * summary["can"]["rx_lag_max_ms"] + 2 * SONAR_PERIOD_S
    ts, d = np.array(truth).T
    compared = 0
    for r in rows:
        if int(r["visible"]) < 4:
            continue                                   # the lost target: no obstacle model driven
        tk = t0 + float(r["t"])
        # (the frames' truth may be stamped up to a sonar period after the read began)
        near = d[(ts >= tk - window) & (ts <= tk + SONAR_PERIOD_S)]
        assert near.size, f"no sonar truth within {window:.2f} s before t = {r['t']}"
        if not r["d_av_m"]:
            assert near.max() > d_plus - 0.02, f"no d_av at t = {r['t']}, truth {near.min():.3f}-{near.max():.3f} m"
            continue
        err = np.abs(near - float(r["d_av_m"])).min()
        assert err <= 0.02, f"d_av {r['d_av_m']} at t = {r['t']}: {err:.3f} m from the truth of the last {window:.2f} s"
        compared += 1
    assert compared >= 5, compared


def _robot_video(tmp: Path, sc_file: Path) -> Path:
    """The camera fake at 320x240 (the emulated VM decodes and detects ~50x slower):
    2 s of target, 1.25 s of nothing (the target lost), then the target again."""
    from dataclasses import replace

    import cv2

    from drivers.robot.fakes import calibration_path, record_camera_video
    from harness.scenario import load_scenario
    from harness.sensors import Intrinsics

    sc = load_scenario(sc_file)
    sc = replace(sc, camera=Intrinsics(250.0, 250.0, 160.0, 120.0, 320, 240))
    # TinyRenderer in the emulated guest: it has no GPU device, and Mesa's EGL there once
    # crashed the process (a segfault in PyBullet's loadPlugin); the board is the same
    still = record_camera_video(sc, tmp / "still.avi", frames=1, fps=4.0, renderer="tiny" if INSIDE else "auto")
    frame = cv2.VideoCapture(str(still)).read()[1]
    path = tmp / "camera.avi"
    # 4 frames a second: decoding is about 50x slower in the VM too
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 4.0, (320, 240))
    for k in range(240):                  # a minute: the VM's loop runs slower than its deadlines
        vw.write(np.full_like(frame, 128) if 8 <= k < 13 else frame)
    vw.release()
    calibration_path(still).rename(calibration_path(path))
    return path


@socketcan
@pytest.mark.pybullet
def test_robot_driver_on_vcan0_with_its_fakes(tmp_path, motor_node):
    """--driver robot on vcan0: a recorded video as the camera, the motor-node and a
    sonar-node process as the boards. The frames are valid and candump sees the same;
    the sonar frames give the fake obstacle's d_av; while the target is lost the loop
    commands zero, counts those periods, and drives again once it is found."""
    from drivers.robot.fakes import calibration_path

    sc_file = tmp_path / "robot.yaml"
    sc_file.write_text(ROBOT.format(duration=6.0, cfg=REPO / "configs"))
    video = _robot_video(tmp_path, sc_file)
    sonar = subprocess.Popen(HARNESS + ["sonar-node", *CH, "--obstacle", "0.8,0.45,0.3", "--report",
                                        str(tmp_path / "sonar.json")], stderr=subprocess.PIPE, text=True)
    try:
        assert "sonar-node:" in sonar.stderr.readline()
        out = tmp_path / "run"
        with Candump(tmp_path / "candump.log"):
            proc = subprocess.run(HARNESS + ["run", str(sc_file), "--driver", "robot", *CH, "--camera", str(video),
                                             "--calibration", str(calibration_path(video)), "--out", str(out),
                                             "--quiet", "--no-plots", *LEAD, *SENSOR_TIMEOUT,
                                             # the paper's stop on a lost target, which this checks
                                             "--control", "occlusion=avoid"],
                                  capture_output=True, text=True, timeout=300)
    finally:
        sonar.send_signal(signal.SIGTERM)
        sonar.wait(timeout=60)
    assert "Traceback" not in proc.stderr, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    # the camera is a still of the start pose: the error never falls, the run cannot
    # succeed (exit 1). It ends on its duration, or, where the loop could not keep its
    # period (the emulated VM's first ticks), as an overrun, never as anything else
    assert proc.returncode == 1 and not s["success"], proc.stderr
    late = s["max_overrun_ms"] > 1e3 * s["Ts"] or s["deadline_misses"] > max(1, 0.05 * s["steps"])
    assert s["stopped_by"] == ("overrun" if late else "duration"), (s["stopped_by"], s["deadline_misses"])
    assert s["steps"] == int(math.floor(6.0 / s["Ts"] + 1e-9)) + 1, s["steps"]      # it ran its whole duration
    assert s["driver"] == "robot" and s["driver_info"]["schedule"] == "kernel broadcast manager"
    assert s["camera"]["width"] == 320 and s["can"]["sonar_frames"] > 0 and s["can"]["camera_frames"] > 0
    assert s["can"]["log_complete"] is True, s["can"]
    import csv
    rows = list(csv.DictReader(open(out / "trace.csv")))
    seen = [r for r in rows if int(r["visible"]) == 4]
    lost = [r for r in rows if int(r["visible"]) < 4]
    assert lost and s["lost_steps"] == len(lost)
    assert all(float(r[k]) == 0.0 for r in lost for k in ("v", "omega", "varpi"))
    assert any(float(r["t"]) > float(lost[-1]["t"]) for r in seen)          # found again
    _d_av_follows_the_sonar_truth(rows, s, json.loads((tmp_path / "sonar.json").read_text())["truth"])
    rc = subprocess.run(HARNESS + ["check-frames", str(out / "can.log"), "--trace", str(out / "trace.csv"),
                                   "--json"], capture_output=True, text=True)
    rep = json.loads(rc.stdout)
    for c in rep["commands"].values():
        assert c["crc"] == c["dlc"] == c["range"] == c["jumps"] == 0
    _skips_come_from_the_schedule(rep, s)
    _frames_carry_the_trace(rep)
    t = rep["trace"]
    # the timing: as specified on a host; in the VM only the emulation's kinds, not
    # bounded here (the robot loop decodes a video in emulation: up to 37 of its 41
    # periods late, measured), the HIL mission bounds them
    if INSIDE:
        _only_emulation_timing(rep, rc.returncode)
    else:
        assert rc.returncode == 0, rep["violations"]
    _no_run_frame_after_stop(tmp_path / "candump.log")
    assert _streams(tmp_path / "candump.log") == _streams(out / "can.log")
    _figures({"robot_steps": s["steps"], "robot_lost_steps": s["lost_steps"],
              "robot_deadline_misses": s["deadline_misses"], "robot_rx_lag_max_ms": s["can"]["rx_lag_max_ms"],
              "robot_period_deviation_ms_wheel": rep["commands"]["WheelCommand"]["period_deviation_ms"],
              "robot_frames_compared": t["compared"], "robot_commands_never_sent": t["skipped"],
              "robot_check_frames_violations": rep["violations"]})


# -- the checks themselves, on synthetic candump logs (no bus needed) ---------------------------

def _death_log(path: Path, trip_ms: float, last_repeats: bool = False, rest_ms: float = 60.0) -> Path:
    """A candump -L log of a controller that dies at t = 1 s: commands every 150 ms
    (the wheel's last one a refused repeat when ``last_repeats``), then the node's
    feedback every 10 ms with its watchdog bit from ``trip_ms`` after the last valid
    command and the wheels at rest ``rest_ms`` after the trip."""
    import can

    from drivers.can.codec import PAN_COMMAND, WHEEL_COMMAND, WHEEL_SPEED, Codec

    codec, msgs = Codec(), []
    times = [0.1 + 0.15 * k for k in range(7)]          # the last at 1.0 s
    for k, t in enumerate(times):
        c = (k - 1 if last_repeats and k == len(times) - 1 else k) % 16
        for fid, sig in ((WHEEL_COMMAND, {"LeftWheelVelocity": 1.0, "RightWheelVelocity": 1.0, "Mode": 1}),
                         (PAN_COMMAND, {"PanVelocity": 0.1, "Mode": 1})):
            msgs.append(can.Message(timestamp=100.0 + t, arbitration_id=fid, is_extended_id=False,
                                    data=codec.encode(fid, sig, c)))
    t_valid = times[-2] if last_repeats else times[-1]       # the pan's last frame is valid either way
    for k in range(250):
        t = 0.005 + 0.01 * k
        tripped = t >= t_valid + trip_ms / 1e3
        still = t >= t_valid + (trip_ms + rest_ms) / 1e3
        sig = {"LeftWheelSpeed": 0.0 if still else 1.0, "RightWheelSpeed": 0.0 if still else 1.0,
               "Status": int(tripped), "RejectedFrames": 0, "Mode": 0 if tripped else 1}
        msgs.append(can.Message(timestamp=100.0 + t, arbitration_id=WHEEL_SPEED, is_extended_id=False,
                                data=codec.encode(WHEEL_SPEED, sig, k % 16)))
    with can.CanutilsLogWriter(str(path), channel="vcan0") as w:
        for m in sorted(msgs, key=lambda m: m.timestamp):
            w.on_message_received(m)
    return path


@pytest.mark.parametrize("trip_ms, last_repeats, rest_ms, ok", [
    (460.0, False, 60.0, True),
    (460.0, True, 60.0, True),     # timed from the valid frame before the repeat, not the repeat
    (560.0, False, 60.0, False),   # a watchdog 100 ms late
    (400.0, False, 60.0, False),   # one that trips early
    (460.0, False, 300.0, False),  # wheels still turning 300 ms after the trip
])
def test_the_watchdog_check_fails_a_late_watchdog(tmp_path, monkeypatch, trip_ms, last_repeats, rest_ms, ok):
    """What the VM group asserts about the watchdog, on logs whose answer is known: it
    passes a node that trips 460 ms after the last valid command, and fails one 100 ms
    late (what HARNESS_TEST_WATCHDOG_MS=550 makes the real node do), one 50 ms early,
    and wheels that do not stop."""
    monkeypatch.setenv("HARNESS_FIGURES", str(tmp_path / "figures.json"))
    log = _death_log(tmp_path / "candump.log", trip_ms, last_repeats, rest_ms)
    if ok:
        _watchdog_as_specified(log)
    else:
        with pytest.raises(AssertionError):
            _watchdog_as_specified(log)
