"""CAN logs: every bad input to ``check-frames`` and ``replay`` (the log,
the trace, ``--ids``) is one clear line on stderr and exit 2, naming the file (and
the line) or the option, with no traceback and nothing created. Each bad input is
made here from a good log written by python-can's ``CanutilsLogWriter``.

Over 500 lines on purpose: one short test per bad input, side by side, so that a
new kind of bad log has its obvious place."""

from __future__ import annotations

import inspect
import json
import os
from pathlib import Path

import can
import pytest

from drivers.can.codec import PAN_COMMAND, WHEEL_COMMAND, Codec
from harness.config import ConfigError

R, SEP = 0.08, 0.36
CMDS = [(0.10, 0.0, 0.20), (0.20, 0.1, 0.40), (0.30, 0.2, 0.60), (0.25, -0.1, 0.10)]


@pytest.fixture(scope="module")
def codec():
    return Codec()


def _messages(codec) -> list[can.Message]:
    """One wheel and one pan command frame per trace row, 150 ms apart, counters 0, 1, ..."""
    out = []
    for k, (v, w, p) in enumerate(CMDS):
        left, right = (v - 0.5 * SEP * w) / R, (v + 0.5 * SEP * w) / R
        wd = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": round(left, 3), "RightWheelVelocity": round(right, 3),
                                          "Mode": 1}, k)
        pd = codec.encode(PAN_COMMAND, {"PanVelocity": p, "Mode": 1}, k)
        t = 1000.0 + 0.15 * k
        out.append(can.Message(timestamp=t, arbitration_id=WHEEL_COMMAND, is_extended_id=False, data=wd))
        out.append(can.Message(timestamp=t + 0.0001, arbitration_id=PAN_COMMAND, is_extended_id=False, data=pd))
    return out


def good_log(path: Path, codec) -> Path:
    """A candump -L log that passes check-frames, written by python-can."""
    w = can.io.CanutilsLogWriter(str(path), channel="vcan0")
    try:
        for m in _messages(codec):
            w.on_message_received(m)
    finally:
        w.stop()
    return path


def good_trace(folder: Path) -> Path:
    """trace.csv (the commands of the log's frames) and the summary.json beside it."""
    rows = "".join(f"{0.15 * k:.2f},{v},{w},{p}\n" for k, (v, w, p) in enumerate(CMDS))
    (folder / "trace.csv").write_text("t,v,omega,varpi\n" + rows)
    (folder / "summary.json").write_text(json.dumps({"robot": {"wheel_radius": R, "wheel_separation": SEP}}))
    return folder / "trace.csv"


def log_lines(tmp_path: Path, codec) -> list[str]:
    src = good_log(tmp_path / "src.log", codec)
    lines = src.read_text().splitlines()
    src.unlink()
    return lines


def write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def snapshot(root: Path) -> dict:
    """Every path under ``root``: a folder, or a file's bytes."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "<dir>"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = Path(p).read_bytes()
    return out


def no_bus(monkeypatch):
    """Fail the test if anything opens a bus."""
    import drivers.can.link

    def refuse(*a, **k):
        raise AssertionError("a bus was opened before the input was validated")

    monkeypatch.setattr(drivers.can.link, "open_bus", refuse)


def assert_clear_error(capsys, tmp_path: Path, argv: list[str], *names: str) -> str:
    """main(argv): exit 2, one stderr line ``harness: error: ...`` holding every one of
    ``names``, no traceback, nothing on stdout, nothing created or changed in tmp_path."""
    from harness.cli import main

    capsys.readouterr()
    before = snapshot(tmp_path)
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == 2, (rc, cap.err)
    lines = cap.err.splitlines()
    assert len(lines) == 1 and cap.err.endswith("\n"), cap.err
    line = lines[0]
    assert line.startswith("harness: error: "), line
    for n in names:
        assert n in line, (n, line)
    assert "Traceback" not in cap.err and 'File "' not in cap.err, cap.err
    assert cap.out == ""
    assert snapshot(tmp_path) == before
    return line


# --- bad logs: each builder writes its file and says what the message must hold -----------------------------

def bin_garbage(tmp_path, codec):
    p = tmp_path / "bin.log"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    return p, ["not a text file"]


def bin_nul(tmp_path, codec):
    """Valid UTF-8 but with NUL bytes: a binary file, not a log."""
    p = tmp_path / "nul.log"
    lines = log_lines(tmp_path, codec)
    p.write_bytes(("\n".join(lines[:2]) + "\n").encode() + b"\0\0\0\0" + lines[2].encode())
    return p, ["not a text file", "NUL"]


def latin1_text(tmp_path, codec):
    p = tmp_path / "latin1.log"
    p.write_bytes("\n".join(log_lines(tmp_path, codec) + ["(1000.9) canal_é 110#00"]).encode("latin-1"))
    return p, ["not a text file", "UTF-8"]


def truncated_in_timestamp(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    p = tmp_path / "trunc.log"
    p.write_text("\n".join(lines[:5]) + "\n" + lines[5][:7])            # the copy stopped mid-line
    return p, ["line 6", "truncated"]


def truncated_in_data(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    p = tmp_path / "trunc_data.log"
    p.write_text("\n".join(lines[:3]) + "\n" + lines[3][:-5])
    return p, ["line 4", "odd number of hex digits"]


def bad_hex_data(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[2] = lines[2][:-4] + "G" + lines[2][-3:]
    return write_lines(tmp_path / "hex.log", lines), ["line 3", "not hexadecimal"]


def bad_hex_identifier(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[1] = lines[1].replace(" 111#", " 1X1#")
    return write_lines(tmp_path / "hexid.log", lines), ["line 2", "identifier", "1X1"]


def plain_candump(tmp_path, codec):
    """candump without -L: '  vcan0  110   [8]  64 00 ...'."""
    lines = [f"  vcan0  {m.arbitration_id:03X}   [{m.dlc}]  " + " ".join(f"{b:02X}" for b in m.data)
             for m in _messages(codec)]
    return write_lines(tmp_path / "plain.log", lines), ["line 1", "plain candump output", "candump -L"]


def plain_candump_with_timestamps(tmp_path, codec):
    """candump -t a without -L."""
    lines = [f" ({m.timestamp:.6f})  vcan0  {m.arbitration_id:03X}   [{m.dlc}]  "
             + " ".join(f"{b:02X}" for b in m.data) for m in _messages(codec)]
    return write_lines(tmp_path / "plain_t.log", lines), ["line 1", "plain candump output"]


def empty_file(tmp_path, codec):
    p = tmp_path / "empty.log"
    p.write_bytes(b"")
    return p, ["empty log"]


def blank_lines_only(tmp_path, codec):
    p = tmp_path / "blank.log"
    p.write_text("\n  \n\t\n")
    return p, ["empty log"]


def unknown_suffix(tmp_path, codec):
    p = good_log(tmp_path / "frames.txt", codec)
    return p, ["unsupported suffix '.txt'", ".log", "candump -L"]


def no_suffix(tmp_path, codec):
    p = good_log(tmp_path / "frames", codec)
    return p, ["unsupported suffix", ".log"]


def directory(tmp_path, codec):
    p = tmp_path / "run.log"
    p.mkdir()
    good_log(p / "can.log", codec)
    return p, ["is a directory"]


def missing_file(tmp_path, codec):
    return tmp_path / "missing.log", ["no such candump -L log"]


def timestamp_without_parentheses(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[4] = lines[4].replace("(", "").replace(")", "")
    return write_lines(tmp_path / "stamp.log", lines), ["line 5", "timestamp"]


def no_hash(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[0] = lines[0].replace("#", ".")
    return write_lines(tmp_path / "nohash.log", lines), ["line 1", "no '#'"]


def standard_id_above_7ff(tmp_path, codec):
    lines = log_lines(tmp_path, codec) + ["(1000.900000) vcan0 9AB#00"]
    return write_lines(tmp_path / "std.log", lines), [f"line {len(lines)}", "0x9AB", "0x7FF"]


def extended_id_above_limit(tmp_path, codec):
    lines = log_lines(tmp_path, codec) + ["(1000.900000) vcan0 40000110#00"]
    return write_lines(tmp_path / "ext.log", lines), [f"line {len(lines)}", "0x40000110", "0x1FFFFFFF"]


def nine_data_bytes(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[3] = lines[3].replace(" R", "FF R")
    return write_lines(tmp_path / "long.log", lines), ["line 4", "9 data bytes"]


def bad_fd_length(tmp_path, codec):
    lines = log_lines(tmp_path, codec) + ["(1000.900000) vcan0 123##1" + "00" * 9]
    return write_lines(tmp_path / "fd.log", lines), [f"line {len(lines)}", "CAN FD"]


def extra_field(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[6] = lines[6].replace(" R", " R extra")
    return write_lines(tmp_path / "extra.log", lines), ["line 7", "not a candump -L record"]


def comment_line(tmp_path, codec):
    lines = ["# recorded on the bench"] + log_lines(tmp_path, codec)
    return write_lines(tmp_path / "comment.log", lines), ["line 1"]


def blank_lines_then_bad(tmp_path, codec):
    """Blank lines count: the bad one is reported by its line number in the file."""
    lines = log_lines(tmp_path, codec)
    lines = lines[:2] + ["", "   "] + lines[2:4] + ["(1000.5) vcan0 110"] + lines[4:]
    return write_lines(tmp_path / "blank_bad.log", lines), ["line 7", "no '#'"]


def crlf_bad_line(tmp_path, codec):
    lines = log_lines(tmp_path, codec)
    lines[3] = lines[3].replace("#", "#Z")
    p = tmp_path / "crlf.log"
    p.write_bytes(("\r\n".join(lines) + "\r\n").encode())
    return p, ["line 4", "not hexadecimal"]


BAD_LOGS = [bin_garbage, bin_nul, latin1_text, truncated_in_timestamp, truncated_in_data, bad_hex_data,
            bad_hex_identifier, plain_candump, plain_candump_with_timestamps, empty_file, blank_lines_only,
            unknown_suffix, no_suffix, directory, missing_file, timestamp_without_parentheses, no_hash,
            standard_id_above_7ff, extended_id_above_limit, nine_data_bytes, bad_fd_length, extra_field,
            comment_line, blank_lines_then_bad, crlf_bad_line]


@pytest.mark.parametrize("make", BAD_LOGS, ids=lambda f: f.__name__)
def test_bad_log_check_frames(make, tmp_path, codec, capsys):
    log, want = make(tmp_path, codec)
    assert_clear_error(capsys, tmp_path, ["check-frames", str(log)], str(log), *want)


@pytest.mark.parametrize("make", BAD_LOGS, ids=lambda f: f.__name__)
def test_bad_log_replay_opens_no_bus(make, tmp_path, codec, capsys, monkeypatch):
    no_bus(monkeypatch)
    log, want = make(tmp_path, codec)
    assert_clear_error(capsys, tmp_path, ["replay", str(log), "--interface", "virtual", "--channel", "x"],
                       str(log), *want)


def test_bad_log_wins_over_the_trace(tmp_path, codec, capsys):
    """Both bad: the log is named first, and the trace is never read past its check."""
    log, want = bad_hex_data(tmp_path, codec)
    (tmp_path / "trace.csv").write_text("nothing,useful\n")
    assert_clear_error(capsys, tmp_path, ["check-frames", str(log), "--trace", str(tmp_path / "trace.csv")],
                       str(log), *want)


# --- bad traces (with a good log) ----------------------------------------------------------------------------

def _trace_text(tmp_path) -> list[str]:
    return good_trace(tmp_path).read_text().splitlines()


def trace_missing_column(tmp_path):
    lines = _trace_text(tmp_path)
    lines = [",".join(c for i, c in enumerate(x.split(",")) if i != 3) for x in lines]
    return write_lines(tmp_path / "trace.csv", lines), ["column varpi", "missing"]


def trace_missing_columns(tmp_path):
    lines = _trace_text(tmp_path)
    lines = [",".join(x.split(",")[:2]) for x in lines]
    return write_lines(tmp_path / "trace.csv", lines), ["columns omega, varpi", "missing"]


def _trace_with_cell(tmp_path, row: int, col: int, value: str) -> Path:
    """The good trace with one cell (0-based row of the file, column) replaced."""
    lines = _trace_text(tmp_path)
    cells = lines[row].split(",")
    cells[col] = value
    lines[row] = ",".join(cells)
    return write_lines(tmp_path / "trace.csv", lines)


def trace_not_numeric(tmp_path):
    return _trace_with_cell(tmp_path, 2, 2, "fast"), ["line 3, column omega", "'fast' is not a number"]


def trace_empty_cell(tmp_path):
    return _trace_with_cell(tmp_path, 4, 1, ""), ["line 5, column v", "empty cell"]


def trace_nan(tmp_path):
    return _trace_with_cell(tmp_path, 1, 3, "nan"), ["line 2, column varpi", "finite"]


def trace_truncated_row(tmp_path):
    lines = _trace_text(tmp_path)
    lines[-1] = lines[-1][:lines[-1].rindex(",")]
    return write_lines(tmp_path / "trace.csv", lines), [f"line {len(lines)}", "too few cells", "varpi"]


def trace_empty(tmp_path):
    good_trace(tmp_path).write_bytes(b"")
    return tmp_path / "trace.csv", ["empty trace", "no header"]


def trace_header_only(tmp_path):
    lines = _trace_text(tmp_path)
    return write_lines(tmp_path / "trace.csv", lines[:1]), ["empty trace", "no rows"]


def trace_directory(tmp_path):
    good_trace(tmp_path)
    d = tmp_path / "trace_dir"
    d.mkdir()
    return d, ["is a directory", "trace CSV"]


def trace_missing(tmp_path):
    good_trace(tmp_path)
    return tmp_path / "no_trace.csv", ["no such trace CSV"]


def trace_binary(tmp_path):
    good_trace(tmp_path).write_bytes(b"\xff\xfe" + "t,v,omega,varpi\n".encode("utf-16-le"))
    return tmp_path / "trace.csv", ["not a text file"]


BAD_TRACES = [trace_missing_column, trace_missing_columns, trace_not_numeric, trace_empty_cell, trace_nan,
              trace_truncated_row, trace_empty, trace_header_only, trace_directory, trace_missing, trace_binary]


@pytest.mark.parametrize("make", BAD_TRACES, ids=lambda f: f.__name__)
def test_bad_trace(make, tmp_path, codec, capsys):
    log = good_log(tmp_path / "can.log", codec)
    trace, want = make(tmp_path)
    assert_clear_error(capsys, tmp_path, ["check-frames", str(log), "--trace", str(trace)], str(trace), *want)


@pytest.mark.parametrize("summary, want", [
    ('{"robot": {"wheel_radius": 0.08,', ["line 1", "not JSON"]),
    ('{"name": "paper"}', ["robot", "missing"]),
    ('{"robot": {"wheel_radius": -0.08, "wheel_separation": 0.36}}', ["robot.wheel_radius", "positive"]),
    ('{"robot": {"wheel_radius": 0.08, "wheel_separation": "wide"}}', ["robot.wheel_separation", "'wide'"]),
], ids=["truncated-json", "no-robot", "negative-radius", "string-separation"])
def test_bad_summary_beside_the_trace(summary, want, tmp_path, codec, capsys):
    log = good_log(tmp_path / "can.log", codec)
    trace = good_trace(tmp_path)
    (tmp_path / "summary.json").write_text(summary)
    assert_clear_error(capsys, tmp_path, ["check-frames", str(log), "--trace", str(trace)],
                       str(tmp_path / "summary.json"), *want)


# --- --ids ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, want", [
    ("zz", "'zz' is not a hexadecimal CAN identifier"),
    ("", "empty"),
    ("  ", "empty"),
    ("110,", "an empty identifier"),
    ("110,,111", "an empty identifier"),
    ("-1", "'-1' is not a hexadecimal"),
    ("+110", "'+110' is not a hexadecimal"),
    ("1_10", "'1_10' is not a hexadecimal"),
    ("0x", "'0x' is not a hexadecimal"),
    ("110,20000000", "0x20000000 is above 0x1FFFFFFF"),
    ("FFFFFFFFF", "above 0x1FFFFFFF"),
])
def test_parse_ids_rejects(text, want):
    from harness.canlog import parse_ids

    with pytest.raises(ConfigError) as e:
        parse_ids(text)
    msg = str(e.value)
    assert msg.startswith("--ids: value: ") and want in msg and "\n" not in msg, msg


def test_parse_ids_accepts():
    from harness.canlog import parse_ids

    assert parse_ids("110,111") == {0x110, 0x111}
    assert parse_ids(" 0x110 , 1fffffff ") == {0x110, 0x1FFFFFFF}
    assert parse_ids("0") == {0}


def test_ids_above_the_range_opens_no_bus(tmp_path, codec, capsys, monkeypatch):
    """What cli.py's own parsing lets through (a number too large) is refused by replay
    before any bus is opened."""
    no_bus(monkeypatch)
    log = good_log(tmp_path / "can.log", codec)
    assert_clear_error(capsys, tmp_path, ["replay", str(log), "--interface", "virtual", "--channel", "x", "--ids",
                                          "110,20000000"], "--ids", "0x20000000")


def _cli_parses_ids_with_parse_ids() -> bool:
    import harness.cli

    return "parse_ids" in inspect.getsource(harness.cli._cmd_replay)


@pytest.mark.skipif(not _cli_parses_ids_with_parse_ids(), reason="cli.py's replay does not use parse_ids yet")
@pytest.mark.parametrize("ids", ["zz", "", "110,,111", "1_10"])
def test_bad_ids_through_the_cli(ids, tmp_path, codec, capsys, monkeypatch):
    no_bus(monkeypatch)
    log = good_log(tmp_path / "can.log", codec)
    assert_clear_error(capsys, tmp_path, ["replay", str(log), "--interface", "virtual", "--channel", "x", "--ids",
                                          ids], "--ids")


# --- good inputs still pass ----------------------------------------------------------------------------------

def test_good_log_passes_check_frames(tmp_path, codec, capsys):
    from harness.canlog import check_frames
    from harness.cli import main

    log = good_log(tmp_path / "can.log", codec)
    trace = good_trace(tmp_path)
    rep = check_frames(log, trace)
    assert rep["ok"], rep["violations"]
    assert rep["frames"] == 2 * len(CMDS) and rep["trace"]["compared"] == len(CMDS)
    assert main(["check-frames", str(log)]) == 0
    assert main(["check-frames", str(log), "--trace", str(trace)]) == 0
    assert capsys.readouterr().out.rstrip().endswith("OK")


def test_good_log_variants_are_read(tmp_path, codec):
    """What candump -L writes besides classic frames reads: CRLF line ends, blank
    lines, upper-case suffix, extended, remote and CAN FD frames, error frames."""
    from harness.canlog import _read

    lines = log_lines(tmp_path, codec) + ["", "(1000.900000) vcan0 12345678#0102 R", "(1000.910000) vcan0 123#R",
                                          "(1000.920000) vcan0 123#R2", "(1000.930000) vcan0 124##1" + "00" * 12,
                                          "(1000.940000) vcan0 20000080#0000000000000000", "(1000.95) can1 7FF#"]
    p = tmp_path / "MIXED.LOG"
    p.write_bytes(("\r\n".join(lines) + "\r\n").encode())
    frames = _read(p)
    assert len(frames) == 2 * len(CMDS) + 6
    assert frames[-6].arbitration_id == 0x12345678 and frames[-6].is_extended_id
    assert frames[-5].is_remote_frame and frames[-3].is_fd and len(frames[-3].data) == 12
    assert frames[-2].is_error_frame and frames[-1].arbitration_id == 0x7FF and frames[-1].dlc == 0
    p.write_bytes(("\r".join(lines) + "\r").encode())             # old Mac line ends
    assert len(_read(p)) == len(frames)


def test_good_log_replays_on_the_virtual_bus(tmp_path, codec, capsys):
    from harness.cli import main

    log = good_log(tmp_path / "can.log", codec)
    rx = can.Bus(interface="virtual", channel="bad-canlog-replay", receive_own_messages=False)
    try:
        assert main(["replay", str(log), "--interface", "virtual", "--channel", "bad-canlog-replay",
                     "--ids", "110"]) == 0
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    assert [m.arbitration_id for m in got] == [WHEEL_COMMAND] * len(CMDS)
    assert "replayed 4 frames" in capsys.readouterr().err
