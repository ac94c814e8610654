"""Recorded CAN traffic: ``harness check-frames`` (validate a candump ``-L`` log) and
``harness replay`` (put it back on a bus with its recorded timing). Reading and
timing use python-can's ``CanutilsLogReader`` and ``MessageSync``; decoding uses the
DBC. Every input (the log, the trace and its summary.json, the identifiers) is
checked first: a bad one is a ``ConfigError`` naming the file and the line, or the
option, before any bus is opened."""


from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

import numpy as np

from drivers.can import e2e
from drivers.can.codec import (COMMAND_IDS, MODE_RUN, MODE_STOP, VELOCITY_LSB, WHEEL_COMMAND, Codec,
                               FrameError, wheel_speeds)
from harness.config import ConfigError

# trace.csv keeps 9 decimals of v, ω: through 1/r (≈ 12.5) that is up to ~1e-8 rad/s
# on a wheel, on top of the half bit
TRACE_ROUNDING = 1e-7


# the suffixes check-frames and replay read, and what each holds
LOG_SUFFIXES = {".log": "candump -L"}
MAX_CAN_ID = 0x1FFFFFFF
_CAN_ERR_FLAG = 0x20000000
_FD_LENGTHS = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64}
_HEX = re.compile(r"[0-9A-Fa-f]*")
# plain candump output: "  vcan0  123   [8]  01 02 ..." (with -t: "(stamp)  vcan0 ...")
_PLAIN_CANDUMP = re.compile(r"\s*(\(.*?\)\s+)?\S+\s+[0-9A-Fa-f]{1,8}\s+\[[0-9]+\]")
_TIMESTAMP = re.compile(r"\([0-9]+(\.[0-9]*)?\)")


def _show(text: str, n: int = 60) -> str:
    return repr(text if len(text) <= n else text[:n - 3] + "...")


def _text_file(path: Path, what: str, suffixes: dict[str, str] | None = None) -> str:
    """The UTF-8 text of ``path``; a ConfigError (key ``file``) for anything that is
    not a readable regular text file (with ``suffixes``: named with one of them)."""
    if not path.exists():
        raise ConfigError(path, "file", f"no such {what}")
    if path.is_dir():
        raise ConfigError(path, "file", f"is a directory, not a {what}")
    if not path.is_file():
        raise ConfigError(path, "file", f"not a regular file (a {what} is expected)")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        known = ", ".join(f"{k} ({v})" for k, v in suffixes.items())
        raise ConfigError(path, "file", f"unsupported suffix {path.suffix or '(none)'!r}; supported: {known}")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(path, "file", f"cannot read the {what}: {exc.strerror or exc}") from None
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError(path, "file", f"not a text file (NUL byte at offset {nul}); a {what} is expected")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "file", f"not a text file (byte 0x{raw[exc.start]:02X} at offset {exc.start} "
                                        f"is not UTF-8); a {what} is expected") from None


def _lines(text: str) -> list[str]:
    """The lines as a text-mode file reads them (universal newlines)."""
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def _data_problem(data: str) -> str | None:
    if data[:1] == "#":                                   # CAN FD: ##<flags><data>
        flags, payload = data[1:2], data[2:]
        if not flags.isdigit() or not flags.isascii():
            return f"CAN FD frame without its flags digit after '##' in {_show(data)}"
        kind, most, allowed = "CAN FD", 64, _FD_LENGTHS
    elif data[:1] in ("R", "r"):                          # remote frame: R or R<dlc>
        if data[1:] and not (len(data) == 2 and data[1] in "012345678"):
            return f"remote frame length {_show(data[1:])} is not one digit 0-8"
        return None
    else:
        kind, most, allowed, payload = "classic CAN", 8, set(range(9)), data
    if not _HEX.fullmatch(payload):
        bad = next(c for c in payload if c not in "0123456789abcdefABCDEF")
        return f"data {_show(payload)} is not hexadecimal ({bad!r})"
    if len(payload) % 2:
        return f"data {_show(payload)} has an odd number of hex digits (truncated?)"
    if len(payload) // 2 > most or len(payload) // 2 not in allowed:
        return f"{len(payload) // 2} data bytes is not a {kind} frame length"
    return None


def _line_problem(line: str) -> str | None:
    """What keeps a (non-empty, stripped) line from being a candump -L record, or None."""
    if _PLAIN_CANDUMP.match(line):
        return "plain candump output: record with candump -L"
    fields = line.split()
    if line[-2:].lower() in (" r", " t"):         # the direction last (candump -L -x), as python-can reads it
        fields = fields[:-1]
    if len(fields) != 3:
        what = "incomplete record (truncated?)" if len(fields) < 3 else "not a candump -L record"
        return f"{what}: expected '(timestamp) channel ID#DATA', found {len(fields)} field(s) in {_show(line)}"
    stamp, _channel, frame = fields
    if not _TIMESTAMP.fullmatch(stamp):
        return f"timestamp {_show(stamp)} is not '(seconds)' as candump -L writes it"
    if "#" not in frame:
        return f"no '#' between identifier and data in {_show(frame)}"
    ident, data = frame.split("#", 1)
    if not ident or not _HEX.fullmatch(ident) or len(ident) not in (3, 8):
        return f"identifier {_show(ident)} is not 3 or 8 hexadecimal digits"
    value = int(ident, 16)
    if len(ident) == 3 and value > 0x7FF:
        return f"standard identifier 0x{value:03X} is above 0x7FF"
    if len(ident) == 8 and (value & ~_CAN_ERR_FLAG) > MAX_CAN_ID:
        return f"identifier 0x{value:08X} is above 0x{MAX_CAN_ID:08X}"
    return _data_problem(data)


def _read(path: Path) -> list:
    """The frames of a candump -L log (``_read_numbered``)."""
    return _read_numbered(path)[0]


def _read_numbered(path: Path) -> tuple[list, list[int]]:
    """The frames of a candump -L log, read by python-can's ``CanutilsLogReader``
    after every line was checked (any bad input is a ConfigError naming the file and
    the line), and each frame's line number."""
    import can

    path = Path(path)
    text = _text_file(path, "candump -L log", LOG_SUFFIXES)
    numbers = []                                          # the line number of each record
    for k, line in enumerate(_lines(text), 1):
        line = line.strip()
        if not line:
            continue
        problem = _line_problem(line)
        if problem:
            raise ConfigError(path, f"line {k}", problem)
        numbers.append(k)
    if not numbers:
        raise ConfigError(path, "file", "empty log: no CAN frames")
    frames = []
    reader = can.io.CanutilsLogReader(io.StringIO(text, newline=None))     # the lines _lines() checked
    try:
        for m in reader:
            frames.append(m)
    except (ValueError, IndexError, TypeError) as exc:    # a shape the checks above let through
        k = numbers[min(len(frames), len(numbers) - 1)]
        raise ConfigError(path, f"line {k}", f"python-can cannot read it: {exc}") from None
    return frames, numbers


def _stats_ms(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    a = np.abs(x) * 1e3
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3),
            "max": round(float(a.max()), 3)}


def command_period_s(codec: Codec | None = None) -> float:
    """The command frames' period from the DBC (GenMsgCycleTime of WheelCommand)."""
    codec = codec or Codec()
    ms = codec.message(WHEEL_COMMAND).cycle_time
    if not ms:
        raise ConfigError(codec.path, "WheelCommand", "no GenMsgCycleTime: the command period is not stated")
    return ms / 1e3


#: how many of one message's placed violations the text report prints (the JSON holds every one)
CYCLE_PRINTED = 20


def cycle_times(frames: list, lines: list[int], codec: Codec, rel: float = 0.5,
                abs_ms: tuple[float, float] | None = None, cycle_s: dict | None = None) -> dict:
    """Each DBC message's intervals in the log against its cycle time (``GenMsgCycleTime``),
    as CANoe's cycle-time check does: outside ± ``rel`` of the cycle (the relative
    window) or outside ``abs_ms`` = (lo, hi) (the absolute one) is a violation,
    placed by the log's line and time of the frame that ended the interval. A
    command in mode stop leaves at once, outside the schedule: it neither ends nor
    starts an interval. ``cycle_s``: a cycle (s) per identifier instead of the DBC's."""
    t0 = frames[0].timestamp if frames else 0.0
    seen: dict[int, list] = {}
    for m, line in zip(frames, lines):
        msg = codec._by_id.get(m.arbitration_id)
        if msg is None or not msg.cycle_time or m.is_extended_id:
            continue
        if m.arbitration_id in COMMAND_IDS and len(m.data) >= 3:
            try:
                if int(codec.decode(m.arbitration_id, bytes(m.data), m.dlc)["Mode"]) == MODE_STOP:
                    continue
            except FrameError:
                pass                        # a bad frame still arrived: it counts for the interval
        seen.setdefault(m.arbitration_id, []).append((m.timestamp, line))
    out = {}
    for fid, rows in sorted(seen.items()):
        cyc = (cycle_s or {}).get(fid, codec.message(fid).cycle_time / 1e3)
        placed, n = [], 0
        dts = []
        for (ta, _), (tb, line) in zip(rows, rows[1:]):
            dt = tb - ta
            dts.append(dt)
            why = []
            if abs(dt - cyc) > rel * cyc + 1e-9:
                why.append(f"relative ±{100 * rel:g} %")
            if abs_ms is not None and not abs_ms[0] <= 1e3 * dt <= abs_ms[1]:
                why.append(f"absolute {abs_ms[0]:g}-{abs_ms[1]:g} ms")
            if why:
                n += 1
                placed.append({"line": line, "t_s": round(tb - t0, 6), "interval_ms": round(1e3 * dt, 3),
                               "window": ", ".join(why)})
        out[codec.message(fid).name] = {
            "id": f"0x{fid:03X}", "cycle_ms": 1e3 * cyc, "frames": len(rows),
            "min_ms": round(1e3 * min(dts), 3) if dts else None, "max_ms": round(1e3 * max(dts), 3) if dts else None,
            "violations": n, "placed": placed}
    return out


def check_frames(log: str | Path, trace: str | Path | None = None, Ts: float | None = None,
                 wheel_radius: float | None = None, wheel_separation: float | None = None,
                 wheel_max: float | None = None, pan_max: float | None = None,
                 period_tolerance: float | None = None, cycle_rel: float = 0.5,
                 cycle_abs_ms: tuple[float, float] | None = None, cycle_ids=None) -> dict:
    """Validate the command frames of a log (and, with ``trace``, their values against
    the commands of trace.csv). ``violations`` lists what makes the check fail; an
    unreadable log or trace is a ``ConfigError``. The velocity limits default to the
    shipped URDF's joint limits; the period ``Ts``, to the DBC's GenMsgCycleTime of the
    command frames. Every message with a cycle time is monitored (``cycle_times``:
    ``cycle_rel``, ``cycle_abs_ms``); the violations of ``cycle_ids`` (default: the
    commands; ``"all"``: every message) fail the check, the others are reported."""
    log = Path(log)
    if wheel_max is None or pan_max is None:
        from drivers.can.motor_node import shipped_motor_limits
        lim = shipped_motor_limits()
        wheel_max = lim.wheel if wheel_max is None else wheel_max
        pan_max = lim.pan if pan_max is None else pan_max
    codec = Codec()
    if Ts is None:
        Ts = command_period_s(codec)
    frames, lines = _read_numbered(log)
    if trace is not None:                       # every input checked before any work
        cmds = _read_trace(Path(trace))
        radius, separation = _robot_dims(Path(trace), wheel_radius, wheel_separation)
    tol = 0.5 * Ts if period_tolerance is None else period_tolerance
    per_id: dict[str, int] = {}
    report = {"log": str(log), "frames": len(frames), "per_id": per_id, "commands": {}, "violations": []}
    viol = report["violations"]
    decoded: dict[int, list] = {k: [] for k in COMMAND_IDS}
    for m in frames:
        key = f"0x{m.arbitration_id:03X}"
        per_id[key] = per_id.get(key, 0) + 1
        if m.arbitration_id not in COMMAND_IDS:
            continue
        try:
            sig = codec.decode(m.arbitration_id, bytes(m.data), m.dlc)
        except FrameError as e:
            decoded[m.arbitration_id].append((m.timestamp, None, e.kind))
            continue
        decoded[m.arbitration_id].append((m.timestamp, sig, None))
    for fid, rows in decoded.items():
        name = "WheelCommand" if fid == WHEEL_COMMAND else "PanCommand"
        # skips: a counter 2 past the last (one frame lost, inside the E2E window the
        # node accepts); jumps: 3 or more (the node refuses them)
        errs = {"crc": 0, "dlc": 0, "range": 0, "repeats": 0, "skips": 0, "jumps": 0}
        ts, prev = [], None
        for t, sig, err in rows:
            if err is not None:
                errs[err if err in errs else "range"] += 1
                continue
            stop = int(sig["Mode"]) == MODE_STOP
            if not stop:
                ts.append(t)
            c = int(sig["AliveCounter"])
            if prev is not None:
                step = e2e.counter_step(prev, c)
                # stop frames leave at once, outside the schedule: the E2E window (1-2) applies
                if step == e2e.REPEAT:
                    errs["repeats"] += 1
                elif step == e2e.SKIP and not stop:
                    errs["skips"] += 1
                elif not e2e.step_accepted(step):
                    errs["jumps"] += 1
            prev = c
            vals = ([sig["LeftWheelVelocity"], sig["RightWheelVelocity"]] if fid == WHEEL_COMMAND
                    else [sig["PanVelocity"]])
            lim = wheel_max if fid == WHEEL_COMMAND else pan_max
            if int(sig["Mode"]) not in (MODE_STOP, MODE_RUN) or any(abs(v) > lim + 1e-9 for v in vals) \
                    or int(sig["Reserved"]) != 0:
                errs["range"] += 1
        dev = np.diff(np.array(ts)) - Ts if len(ts) > 1 else np.array([])
        stops = sum(1 for _, sig, _e in rows if sig is not None and int(sig["Mode"]) == MODE_STOP)
        report["commands"][name] = {"frames": len(rows), "run_frames": len(ts), "period_deviation_ms": _stats_ms(dev),
                                    "stop_frames": stops, **errs}
        for k, n in errs.items():
            if n:
                viol.append(f"{name}: {n} {k}")
        if dev.size and np.max(np.abs(dev)) > tol:
            viol.append(f"{name}: a period deviates by {np.max(np.abs(dev)) * 1e3:.1f} ms from "
                        f"{Ts * 1e3:.0f} ms (tolerance {tol * 1e3:.0f} ms)")
        if not rows:
            viol.append(f"{name}: no frames")
    if trace is not None:
        report["trace"] = _against_trace(Path(trace), cmds, decoded, radius, separation)
        if report["trace"]["max_abs_diff_rad_s"] is not None and \
                report["trace"]["max_abs_diff_rad_s"] > 0.5 * VELOCITY_LSB + TRACE_ROUNDING:
            viol.append(f"trace: decoded velocities differ from trace.csv by "
                        f"{report['trace']['max_abs_diff_rad_s']:.6f} rad/s (more than half a bit)")
        if report["trace"]["mismatched"]:
            viol.append(f"trace: {report['trace']['mismatched']} frames carry a command no row of trace.csv holds")
        if report["trace"]["compared"] == 0:
            viol.append("trace: no command to compare")
        if report["trace"]["skipped"]:
            viol.append(f"trace: {report['trace']['skipped']} commands never went out (replaced before their "
                        "transmission: the loop ran late)")
    cycles = report["cycle_times"] = cycle_times(frames, lines, codec, cycle_rel, cycle_abs_ms,
                                                 {fid: Ts for fid in COMMAND_IDS})
    failing = set(COMMAND_IDS) if cycle_ids is None else None if cycle_ids == "all" else set(cycle_ids)
    for name, c in cycles.items():
        if c["violations"] and (failing is None or int(c["id"], 16) in failing):
            where = ", ".join(f"line {p['line']} ({p['interval_ms']:g} ms)" for p in c["placed"][:3])
            viol.append(f"{name}: {c['violations']} intervals outside the cycle-time window "
                        f"(cycle {c['cycle_ms']:g} ms; {where}{', ...' if c['violations'] > 3 else ''})")
    report["ok"] = not viol
    return report


TRACE_COMMAND_COLUMNS = ("v", "omega", "varpi")


def _read_trace(trace: Path) -> list[tuple[float, float, float]]:
    """The commands (v, ω, ϖ) of trace.csv, each row checked: a ConfigError names the
    file and the line and column of a bad cell, or the missing columns."""
    text = _text_file(trace, "trace CSV file")
    reader = csv.DictReader(io.StringIO(text, newline=""))
    cols = TRACE_COMMAND_COLUMNS
    cmds = []
    try:
        header = reader.fieldnames
        if not header:
            raise ConfigError(trace, "file", f"empty trace: no header row (the columns {', '.join(cols)} "
                                             "are needed)")
        missing = [c for c in cols if c not in header]
        if missing:
            key = ("column " if len(missing) == 1 else "columns ") + ", ".join(missing)
            raise ConfigError(trace, key, f"missing from the header (line {reader.line_num}: "
                                          f"{_show(','.join(header))})")
        for row in reader:
            k = reader.line_num
            vals = []
            for c in cols:
                cell = row[c]
                if cell is None:
                    raise ConfigError(trace, f"line {k}", f"too few cells: none for column {c} (truncated?)")
                try:
                    x = float(cell)
                except ValueError:
                    raise ConfigError(trace, f"line {k}, column {c}", "empty cell, a number is expected" if
                                      not cell.strip() else f"{_show(cell)} is not a number") from None
                if not math.isfinite(x):
                    raise ConfigError(trace, f"line {k}, column {c}", f"{_show(cell)} is not a finite number")
                vals.append(x)
            cmds.append(tuple(vals))
    except csv.Error as exc:
        raise ConfigError(trace, f"line {reader.line_num}", f"not CSV: {exc}") from None
    if not cmds:
        raise ConfigError(trace, "file", "empty trace: no rows after the header")
    return cmds


def _robot_dims(trace: Path, r, s) -> tuple[float, float]:
    """Wheel radius and separation: given, else from the run's summary.json next to
    the trace, else the nominal scenario's robot."""
    if r is not None and s is not None:
        return r, s
    import json

    summ = trace.parent / "summary.json"
    if not summ.is_file():
        from harness.scenario import SCENARIO_DIR, load_scenario
        rob = load_scenario(SCENARIO_DIR / "nominal.yaml").robot
        return rob.wheel_radius, rob.wheel_separation
    try:
        data = json.loads(summ.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ConfigError(summ, "file", f"cannot read it: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(summ, "file", "not a text file (not UTF-8): the run's summary.json is expected") \
            from None
    except json.JSONDecodeError as exc:
        raise ConfigError(summ, f"line {exc.lineno}", f"not JSON: {exc.msg}") from None
    rob = data.get("robot") if isinstance(data, dict) else None
    if not isinstance(rob, dict):
        raise ConfigError(summ, "robot", "missing (the wheel radius and separation for --trace come from it)")
    out = []
    for k in ("wheel_radius", "wheel_separation"):
        v = rob.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(summ, f"robot.{k}", f"must be a positive number, got {v!r}")
        out.append(float(v))
    return out[0], out[1]


def _against_trace(trace: Path, cmds, decoded, r, s) -> dict:
    run = {}
    for fid in COMMAND_IDS:
        seq = []
        for t, sig, err in decoded[fid]:
            if err is None and int(sig["Mode"]) == MODE_RUN:
                if seq and seq[-1][1] == sig:
                    continue                      # the same counter and command: the payload sent again
                # (a counter kept for new data, the sender unsure whether the last went
                # out, carries a new command: compared, and counted as a repeat above)
                seq.append((t, sig))
        run[fid] = seq
    half = 0.5 * VELOCITY_LSB + TRACE_ROUNDING
    wheels = [wheel_speeds(v, w, r, s) for v, w, _ in cmds]

    def diff(fid, k, sig):
        if fid == WHEEL_COMMAND:
            left, right = wheels[k]
            return max(abs(sig["LeftWheelVelocity"] - left), abs(sig["RightWheelVelocity"] - right))
        return abs(sig["PanVelocity"] - cmds[k][2])

    def zeros_from(fid, seq) -> int:
        """Where the frames that all command zero to the end begin (``len(seq)`` when
        the last does not): from there on they may be the loop's final zero, which is
        written after the last row and goes out as a run frame when the schedule's
        next period comes before the stop frames."""
        keys = ("LeftWheelVelocity", "RightWheelVelocity") if fid == WHEEL_COMMAND else ("PanVelocity",)
        i = len(seq)
        while i > 0 and all(abs(seq[i - 1][1][k]) <= half for k in keys):
            i -= 1
        return i

    # each identifier's frames in order against trace rows in order (the two are
    # separate E2E streams: an update can land between their two transmissions); a row
    # whose command was replaced before its transmission (the loop ran late) is skipped
    # and counted
    per_id = {}
    for fid in COMMAND_IDS:
        seq = run[fid]
        zero = zeros_from(fid, seq)
        k = j = compared = skipped = 0
        worst = 0.0
        mismatches = []
        while k < len(cmds) and j < len(seq):
            d = diff(fid, k, seq[j][1])
            if d <= half:
                worst = max(worst, d)
                compared += 1
                k += 1
                j += 1
                continue
            # the first later row that carries it (rows replaced before their transmission:
            # as many as the loop produced while the schedule sent nothing)
            ahead = next((q for q in range(k + 1, len(cmds)) if diff(fid, q, seq[j][1]) <= half), None)
            if ahead is None and j >= zero:
                break                             # the final zero replaced the last rows before they went out
            if ahead is None:                     # no row carries this frame: a real difference
                worst = max(worst, d)
                compared += 1
                mismatches.append({"frame": j, "time": seq[j][0], "row": k, "diff_rad_s": round(d, 6),
                                   "counter": int(seq[j][1]["AliveCounter"])})
                j += 1                            # it carried no row's command: the row waits for the next
            else:
                skipped += ahead - k
                k = ahead
        # frames left: the final zero, or frames no row carries (every row was placed)
        final = len(seq) - j if j >= zero else 0
        for q in range(j, len(seq) - final):
            mismatches.append({"frame": q, "time": seq[q][0], "row": None, "diff_rad_s": None,
                               "counter": int(seq[q][1]["AliveCounter"])})
        # the last row's command may be replaced by the final zero before its frame goes out
        per_id[f"0x{fid:03X}"] = {"frames": len(seq), "compared": compared, "skipped": skipped,
                                  "final_zero": final,
                                  "mismatched": len(mismatches), "mismatches": mismatches[:10],
                                  "unsent_at_end": len(cmds) - k,
                                  "max_abs_diff_rad_s": round(worst, 9) if compared else None}
    ids = list(per_id.values())
    diffs = [x["max_abs_diff_rad_s"] for x in ids if x["max_abs_diff_rad_s"] is not None]
    return {"trace": str(trace), "rows": len(cmds), "run_frames": min(x["frames"] for x in ids),
            "compared": min(x["compared"] for x in ids), "skipped": max(x["skipped"] for x in ids),
            "mismatched": sum(x["mismatched"] for x in ids), "unsent_at_end": max(x["unsent_at_end"] for x in ids),
            "final_zero": max(x["final_zero"] for x in ids),
            "max_abs_diff_rad_s": max(diffs) if diffs else None, "half_bit_rad_s": 0.5 * VELOCITY_LSB,
            "per_id": per_id}


def format_report(rep: dict) -> str:
    out = [f"{rep['log']}: {rep['frames']} frames"]
    for k, n in sorted(rep["per_id"].items()):
        out.append(f"  {k}: {n}")
    for name, c in rep["commands"].items():
        d = c["period_deviation_ms"]
        out.append(f"  {name}: {c['frames']} frames, period deviation p50 {d['p50']} ms, p99 {d['p99']} ms, "
                   f"max {d['max']} ms; repeats {c['repeats']}, skips {c['skips']}, jumps {c['jumps']}, CRC {c['crc']}, "
                   f"DLC {c['dlc']}, range {c['range']}, stop frames {c['stop_frames']}")
    for name, c in rep.get("cycle_times", {}).items():
        out.append(f"  cycle {name} ({c['id']}, {c['cycle_ms']:g} ms): {c['frames']} frames, intervals "
                   f"{c['min_ms']}-{c['max_ms']} ms, {c['violations']} outside the window"
                   + "".join(f"\n    line {p['line']} at {p['t_s']:.3f} s: {p['interval_ms']:g} ms ({p['window']})"
                             for p in c["placed"][:CYCLE_PRINTED])
                   + (f"\n    ... {len(c['placed']) - CYCLE_PRINTED} more (--json lists every one)"
                      if len(c["placed"]) > CYCLE_PRINTED else ""))
    if "trace" in rep:
        t = rep["trace"]
        out.append(f"  trace: {t['compared']} commands compared, {t['skipped']} never sent, "
                   f"{t['final_zero']} final zero after them, {t['mismatched']} carrying no row's command, largest difference "
                   f"{t['max_abs_diff_rad_s']} rad/s (half a bit: {t['half_bit_rad_s']})")
    out.append("OK" if rep["ok"] else "VIOLATIONS:\n" + "\n".join(f"  - {v}" for v in rep["violations"]))
    return "\n".join(out)


def parse_ids(text: str) -> set[int]:
    """The identifiers of ``replay --ids``: hexadecimal, comma-separated (``110,111``,
    ``0x110``), each at most 0x1FFFFFFF."""
    items = text.split(",")
    if not text.strip():
        raise ConfigError("--ids", "value", "empty: give hexadecimal CAN identifiers separated by commas, "
                                            "e.g. 110,111")
    ids = set()
    for item in items:
        item = item.strip()
        if not item:
            raise ConfigError("--ids", "value", f"an empty identifier in {text!r} (hexadecimal identifiers "
                                                "separated by commas, e.g. 110,111)")
        if not re.fullmatch(r"(0[xX])?[0-9A-Fa-f]+", item):
            raise ConfigError("--ids", "value", f"{item!r} is not a hexadecimal CAN identifier")
        ids.add(_check_id(int(item, 16), repr(item)))
    return ids


def _check_id(value: int, shown: str | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError("--ids", "value", f"{value!r} is not a CAN identifier")
    shown = shown if shown is not None else (f"0x{value:X}" if value >= 0 else f"-0x{-value:X}")
    if value < 0:
        raise ConfigError("--ids", "value", f"{shown} is not a CAN identifier (negative)")
    if value > MAX_CAN_ID:
        raise ConfigError("--ids", "value", f"{shown} is not a CAN identifier: 0x{value:X} is above "
                                            f"0x{MAX_CAN_ID:X}")
    return value


def replay(log: str | Path, channel: str | None, interface: str | None, ids: set[int] | None = None) -> int:
    """Send the log's frames with their recorded spacing (python-can ``MessageSync``).
    The identifiers and the log are checked before the bus is opened."""
    import can

    from drivers.can.link import open_bus

    if ids is not None:
        ids = {_check_id(i) for i in ids}
        if not ids:
            raise ConfigError("--ids", "value", "empty: no identifier to replay")
    frames = [m for m in _read(Path(log)) if ids is None or m.arbitration_id in ids]
    bus = open_bus(channel, interface)
    sent = 0
    try:
        for m in can.MessageSync(frames, timestamps=True, skip=math.inf):
            bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=m.is_extended_id,
                                 dlc=m.dlc, is_remote_frame=m.is_remote_frame))
            sent += 1
    finally:
        bus.shutdown()
    return sent
