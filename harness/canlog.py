"""Recorded CAN traffic: ``harness check-frames`` (validate a candump ``-L`` log) and
``harness replay`` (put it back on a bus with its recorded timing). Reading and
timing use python-can's ``LogReader`` and ``MessageSync``; decoding uses the DBC."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from drivers.can.codec import (COMMAND_IDS, MODE_RUN, MODE_STOP, PAN_COMMAND, VELOCITY_LSB, WHEEL_COMMAND, Codec,
                               FrameError, counter_step, wheel_speeds)

# trace.csv keeps 9 decimals of v, ω: through 1/r (≈ 12.5) that is up to ~1e-8 rad/s
# on a wheel, on top of the half bit
TRACE_ROUNDING = 1e-7


def _read(path: Path):
    import can

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such log file")
    return list(can.LogReader(str(path)))


def _stats_ms(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    a = np.abs(x) * 1e3
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3),
            "max": round(float(a.max()), 3)}


def check_frames(log: str | Path, trace: str | Path | None = None, Ts: float = 0.15,
                 wheel_radius: float | None = None, wheel_separation: float | None = None,
                 wheel_max: float = 12.0, pan_max: float = 3.0, period_tolerance: float | None = None) -> dict:
    """Validate the command frames of a log (and, with ``trace``, their values against
    the commands of trace.csv). ``violations`` lists what makes the check fail."""
    log = Path(log)
    codec = Codec()
    frames = _read(log)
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
        errs = {"crc": 0, "dlc": 0, "range": 0, "repeats": 0, "jumps": 0}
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
                step = counter_step(prev, c)
                # stop frames leave at once, outside the schedule: the E2E window (1-2) applies
                if step == 0:
                    errs["repeats"] += 1
                elif step != 1 and not (stop and step == 2):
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
        report["trace"] = _against_trace(Path(trace), decoded, wheel_radius, wheel_separation)
        if report["trace"]["max_abs_diff_rad_s"] is not None and \
                report["trace"]["max_abs_diff_rad_s"] > 0.5 * VELOCITY_LSB + TRACE_ROUNDING:
            viol.append(f"trace: decoded velocities differ from trace.csv by "
                        f"{report['trace']['max_abs_diff_rad_s']:.6f} rad/s (more than half a bit)")
        if report["trace"]["compared"] == 0:
            viol.append("trace: no command to compare")
        if report["trace"]["skipped"]:
            viol.append(f"trace: {report['trace']['skipped']} commands never went out (replaced before their "
                        "transmission: the loop ran late)")
    report["ok"] = not viol
    return report


def _against_trace(trace: Path, decoded, r, s) -> dict:
    if not trace.is_file():
        raise FileNotFoundError(f"{trace}: no such trace file")
    if r is None or s is None:
        import json
        summ = trace.parent / "summary.json"
        if summ.is_file():
            rob = json.loads(summ.read_text())["robot"]
            r, s = rob["wheel_radius"], rob["wheel_separation"]
        else:
            from harness.scenario import SCENARIO_DIR, load_scenario
            rob = load_scenario(SCENARIO_DIR / "nominal.yaml").robot
            r, s = rob.wheel_radius, rob.wheel_separation
    with open(trace) as fh:
        rows = list(csv.DictReader(fh))
    cmds = [(float(x["v"]), float(x["omega"]), float(x["varpi"])) for x in rows]
    run = {}
    for fid in COMMAND_IDS:
        seq = []
        for _, sig, err in decoded[fid]:
            if err is None and int(sig["Mode"]) == MODE_RUN:
                if seq and int(seq[-1]["AliveCounter"]) == int(sig["AliveCounter"]):
                    continue                      # a repeat carries the previous command again
                seq.append(sig)
        run[fid] = seq
    half = 0.5 * VELOCITY_LSB + TRACE_ROUNDING
    wheels = [wheel_speeds(v, w, r, s) for v, w, _ in cmds]

    def diff(fid, k, sig):
        if fid == WHEEL_COMMAND:
            left, right = wheels[k]
            return max(abs(sig["LeftWheelVelocity"] - left), abs(sig["RightWheelVelocity"] - right))
        return abs(sig["PanVelocity"] - cmds[k][2])

    # each identifier's frames in order against trace rows in order (the two are
    # separate E2E streams: an update can land between their two transmissions); a row
    # whose command was replaced before its transmission (the loop ran late) is skipped
    # and counted
    per_id = {}
    for fid in COMMAND_IDS:
        seq = run[fid]
        k = j = compared = skipped = mismatched = 0
        worst = 0.0
        while k < len(cmds) and j < len(seq):
            d = diff(fid, k, seq[j])
            if d <= half:
                worst = max(worst, d)
                compared += 1
                k += 1
                j += 1
                continue
            ahead = next((q for q in range(k + 1, min(k + 11, len(cmds))) if diff(fid, q, seq[j]) <= half), None)
            if ahead is None:                     # no row carries this frame: a real difference
                worst = max(worst, d)
                compared += 1
                mismatched += 1
                k += 1
                j += 1
            else:
                skipped += ahead - k
                k = ahead
        # the last row's command may be replaced by the final zero before its frame goes out
        per_id[f"0x{fid:03X}"] = {"frames": len(seq), "compared": compared, "skipped": skipped,
                                  "mismatched": mismatched, "unsent_at_end": len(cmds) - k,
                                  "max_abs_diff_rad_s": round(worst, 9) if compared else None}
    ids = list(per_id.values())
    diffs = [x["max_abs_diff_rad_s"] for x in ids if x["max_abs_diff_rad_s"] is not None]
    return {"trace": str(trace), "rows": len(cmds), "run_frames": min(x["frames"] for x in ids),
            "compared": min(x["compared"] for x in ids), "skipped": max(x["skipped"] for x in ids),
            "mismatched": sum(x["mismatched"] for x in ids), "unsent_at_end": max(x["unsent_at_end"] for x in ids),
            "max_abs_diff_rad_s": max(diffs) if diffs else None, "half_bit_rad_s": 0.5 * VELOCITY_LSB,
            "per_id": per_id}


def format_report(rep: dict) -> str:
    out = [f"{rep['log']}: {rep['frames']} frames"]
    for k, n in sorted(rep["per_id"].items()):
        out.append(f"  {k}: {n}")
    for name, c in rep["commands"].items():
        d = c["period_deviation_ms"]
        out.append(f"  {name}: {c['frames']} frames, period deviation p50 {d['p50']} ms, p99 {d['p99']} ms, "
                   f"max {d['max']} ms; repeats {c['repeats']}, jumps {c['jumps']}, CRC {c['crc']}, "
                   f"DLC {c['dlc']}, range {c['range']}, stop frames {c['stop_frames']}")
    if "trace" in rep:
        t = rep["trace"]
        out.append(f"  trace: {t['compared']} commands compared, {t['skipped']} never sent, largest difference "
                   f"{t['max_abs_diff_rad_s']} rad/s (half a bit: {t['half_bit_rad_s']})")
    out.append("OK" if rep["ok"] else "VIOLATIONS:\n" + "\n".join(f"  - {v}" for v in rep["violations"]))
    return "\n".join(out)


def replay(log: str | Path, channel: str | None, interface: str | None, ids: set[int] | None = None) -> int:
    """Send the log's frames with their recorded spacing (python-can ``MessageSync``)."""
    import can

    from drivers.can.link import open_bus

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
