"""Every bad input gets one clear line and exit 2, and nothing a user already
has is damaged. Each bad input is made here, in the test, from the shipped files (a
key removed, a value changed, bytes corrupted, an option mistyped), and each is
checked the same way (``_rejected``): the exit code, exactly one stderr line that
starts ``harness`` and names the file and key or the option, no traceback, and the
whole work folder, an earlier run's results included, byte for byte as it was.
Malformed URDFs and CAN logs have their own modules (test_bad_urdf.py,
test_bad_canlog.py); they check the same things.

Over 500 lines on purpose: one short test per bad input, all through the one
``_rejected`` check."""

from __future__ import annotations

import json
import shutil
import stat
from pathlib import Path

import pytest
import yaml

from harness import cli

REPO = Path(__file__).resolve().parents[1]


# ---- the work folder: the shipped configs and URDF, and one earlier good run ----------

@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    """An earlier run's results folder (kinematic paper mission), made once."""
    out = tmp_path_factory.mktemp("earlier") / "results"
    assert cli.main(["run", str(REPO / "configs/scenarios/paper.yaml"), "--driver", "kinematic", "--out", str(out),
                     "--quiet", "--no-video"]) == 0
    # as a HIL run leaves it: its CAN log too (a failed start once truncated it)
    (out / "can.log").write_text("(0.000000) vcan0 010#0000000000000000\n")
    return out


@pytest.fixture
def ws(tmp_path, good_run) -> Path:
    """A copy of configs/ and urdf/, and of the earlier run under results/good."""
    shutil.copytree(REPO / "configs", tmp_path / "configs")
    shutil.copytree(REPO / "urdf", tmp_path / "urdf")
    shutil.copytree(good_run, tmp_path / "results" / "good")
    return tmp_path


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else "dir") for p in sorted(root.rglob("*"))}


def _rejected(argv: list[str], ws: Path, capsys, *names: str, code: int = 2) -> str:
    """Run ``harness argv`` in the work folder: exit ``code``, one stderr line naming
    ``names``, no traceback, the folder unchanged. Returns the line."""
    before = _tree(ws)
    capsys.readouterr()
    try:
        rc = cli.main(argv)
    except SystemExit as exc:          # argparse
        rc = exc.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == code, err
    assert len(lines) == 1, err
    assert lines[0].startswith("harness") and "error" in lines[0], err
    assert "Traceback" not in err
    for n in names:
        assert n in lines[0], (n, lines[0])
    assert _tree(ws) == before, "the work folder changed"
    return lines[0]


def _run(ws: Path, scenario: Path, *extra: str) -> list[str]:
    return ["run", str(scenario), "--out", str(ws / "results" / "good"), "--quiet", "--no-video", "--no-plots",
            *extra]


def _scenario(ws: Path, edit=None, text: str | None = None, raw: bytes | None = None, name="bad.yaml") -> Path:
    """configs/scenarios/<name>: the paper mission edited (``edit(doc)`` on its YAML),
    or the given text or bytes."""
    path = ws / "configs" / "scenarios" / name
    if raw is not None:
        path.write_bytes(raw)
    elif text is not None:
        path.write_text(text)
    else:
        doc = yaml.safe_load((ws / "configs/scenarios/paper.yaml").read_text())
        edit(doc)
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _set(key: str, value):
    def edit(doc):
        d = doc
        *parents, last = key.split(".")
        for k in parents:
            d = d[k]
        d[last] = value
    return edit


def _drop(key: str):
    def edit(doc):
        d = doc
        *parents, last = key.split(".")
        for k in parents:
            d = d[k]
        del d[last]
    return edit


# ---- scenario files -------------------------------------------------------------------

SCENARIO_VALUES = [
    ("seed", -1, "seed"), ("seed", 1.5, "seed"), ("seed", "zero", "seed"),
    ("duration", 1.0e308, "duration"), ("duration", float("nan"), "duration"), ("duration", 0.01, "duration"),
    ("Ts", 0.0, "Ts"), ("Ts", -0.15, "Ts"), ("Ts", "fast", "bad.yaml: Ts: must be a number"),
    ("name", "../../x", "name"), ("name", "", "name"), ("name", "a/b", "name"), ("name", "..", "name"),
    ("name", 7, "name"),
    ("target.size", -0.3, "target.size"),
    ("target.position", [6.0, 0.0], "bad.yaml: target.position: must have exactly 3 items"),
    ("camera.fx", 0.0, "camera"), ("camera.width", 640.5, "bad.yaml: camera.width: must be an integer"),
    ("start.theta", "north", "start.theta"), ("obstacles", "two", "obstacles"),
    ("sensors", {"mode": "lidar"}, "sensors.mode"), ("success_px", 0.0, "success_px"),
    ("control", "../missing.yaml", "missing.yaml: <root>: file not found"),
    ("robot", "../missing.yaml", "missing.yaml: <root>: file not found"),
]


@pytest.mark.parametrize("key,value,named", SCENARIO_VALUES, ids=[f"{k}={v!r}" for k, v, _ in SCENARIO_VALUES])
def test_a_bad_scenario_value(ws, capsys, key, value, named):
    sc = _scenario(ws, _set(key, value))
    # a missing included file is named itself, not the scenario that includes it
    names = [named] if "missing.yaml" in named else ["bad.yaml", named]
    _rejected(_run(ws, sc, "--driver", "kinematic"), ws, capsys, *names)


SCENARIO_DOCS = {
    "unknown key": (_set("speed", 1.0), ["bad.yaml: speed: unknown key"]),
    "unknown nested key": (_set("target.shape", "round"), ["bad.yaml: target.shape: unknown key"]),
    "missing key": (_drop("target"), ["bad.yaml: target: missing required key"]),
    "obstacle without radius": (lambda d: d["obstacles"][0].pop("radius"), ["bad.yaml", "obstacles[0].radius"]),
    "obstacle radius zero": (lambda d: d["obstacles"][0].update(radius=0.0), ["bad.yaml", "radius"]),
}


@pytest.mark.parametrize("case", list(SCENARIO_DOCS))
def test_a_bad_scenario_document(ws, capsys, case):
    edit, named = SCENARIO_DOCS[case]
    _rejected(_run(ws, _scenario(ws, edit), "--driver", "kinematic"), ws, capsys, *named)


SCENARIO_TEXTS = {
    "Ts twice": ("Ts: 0.15\n", ["bad.yaml", "Ts", "twice", "lines"]),
    "unclosed bracket": ("camera: {fx: 500.0\n", ["bad.yaml", "invalid YAML", "line"]),
    "tab indentation": ("\tname: x\n", ["bad.yaml", "invalid YAML"]),
    "a list, not a mapping": ("- 1\n- 2\n", ["bad.yaml", "mapping"]),
    "empty": ("", ["bad.yaml", "mapping"]),
    "a python tag": ("!!python/object/apply:os.system [ls]\n", ["bad.yaml", "invalid YAML"]),
}


@pytest.mark.parametrize("case", list(SCENARIO_TEXTS))
def test_a_malformed_scenario_file(ws, capsys, case):
    text, named = SCENARIO_TEXTS[case]
    if case == "Ts twice":
        text = (ws / "configs/scenarios/paper.yaml").read_text() + text
    _rejected(_run(ws, _scenario(ws, text=text), "--driver", "kinematic"), ws, capsys, *named)


def test_a_scenario_with_bytes_that_are_not_utf8(ws, capsys):
    raw = (ws / "configs/scenarios/paper.yaml").read_bytes().replace(b"section IV", b"section \xff\xfe")
    line = _rejected(_run(ws, _scenario(ws, raw=raw), "--driver", "kinematic"), ws, capsys, "bad.yaml", "UTF-8")
    assert "0xff" in line


def test_a_binary_scenario_file(ws, capsys):
    raw = bytes(range(256)) * 8
    _rejected(_run(ws, _scenario(ws, raw=raw), "--driver", "kinematic"), ws, capsys, "bad.yaml")


@pytest.mark.parametrize("what", ["missing", "folder"])
def test_a_scenario_that_is_not_a_file(ws, capsys, what):
    path = ws / "configs" / "scenarios" / "nothere.yaml"
    if what == "folder":
        path.mkdir()
    _rejected(_run(ws, path, "--driver", "kinematic"), ws, capsys, "nothere.yaml")


def test_exponent_floats_are_numbers_as_in_yaml_1_2(ws, capsys):
    """``fx: 5e2`` was read as the string '5e2' (YAML 1.1) and rejected."""
    from harness.scenario import load_scenario

    sc = _scenario(ws, text=(ws / "configs/scenarios/paper.yaml").read_text()
                   .replace("fx: 500.0", "fx: 5e2").replace("size: 0.30", "size: 3e-1"), name="exp.yaml")
    loaded = load_scenario(sc)
    assert loaded.camera.fx == 500.0 and loaded.target.size == 0.3


# ---- included files: the error names the file that holds the bad value ----------------

INCLUDED = {
    "robot.yaml: negative v_max": ("robot.yaml", lambda t: t.replace("v_max: 0.5", "v_max: -0.5"), "limits.v_max"),
    "robot.yaml: a key twice": ("robot.yaml", lambda t: t + "urdf: ../urdf/scout.urdf\n", "urdf"),
    "robot.yaml: unknown key": ("robot.yaml", lambda t: t + "mass: 12\n", "mass"),
    "robot.yaml: URDF missing": ("robot.yaml", lambda t: t.replace("../urdf/scout.urdf", "../urdf/none.urdf"),
                                 "urdf: URDF file not found: ", "none.urdf"),
    "robot.yaml: not UTF-8": ("robot.yaml", lambda t: t.replace("cart", "cart\udcff"), "UTF-8"),
    "controller.yaml: unknown key": ("controller.yaml", lambda t: t + "lambda_xx: 1\n", "lambda_xx"),
    "controller.yaml: a gain twice": ("controller.yaml", lambda t: t + "lambda_vs: 0.5\n", "lambda_vs"),
    "controller.yaml: bad occlusion mode": ("controller.yaml", lambda t: t + "occlusion: maybe\n", "occlusion"),
    "controller.yaml: negative gain": ("controller.yaml", lambda t: t.replace("lambda_vs: 0.3", "lambda_vs: -0.3"),
                                       "lambda_vs"),
}


@pytest.mark.parametrize("case", list(INCLUDED))
def test_a_bad_included_file_is_named(ws, capsys, case):
    name, edit, *named = INCLUDED[case]
    path = ws / "configs" / name
    text = edit(path.read_text())
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    _rejected(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "kinematic"), ws, capsys, name, *named)


# ---- --out, options, the GUI ----------------------------------------------------------

def test_out_is_a_file(ws, capsys):
    (ws / "afile").write_text("mine\n")
    _rejected(["run", str(ws / "configs/scenarios/paper.yaml"), "--out", str(ws / "afile"), "--driver", "kinematic"],
              ws, capsys, "--out", "afile", "is a file")


@pytest.mark.parametrize("command", ["run", "campaign"])
@pytest.mark.parametrize("empty", ["", "  "])
def test_an_empty_out_is_refused_not_taken_for_the_default(ws, capsys, command, empty):
    """``--out "$UNSET"``: refused before anything runs; nothing lands in results/."""
    target = str(ws / "configs/scenarios/paper.yaml") if command == "run" else "isolated"
    _rejected([command, target, "--out", empty, "--driver", "kinematic"], ws, capsys, "--out", "empty path")


def test_a_can_bus_without_a_channel_says_none_was_given(monkeypatch):
    from drivers.can.bus import open_bus
    from drivers.errors import DriverConfigurationError
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.setenv("HOME", "/nonexistent")          # no ~/.canrc naming one
    with pytest.raises(DriverConfigurationError, match="no CAN channel given: pass --channel"):
        open_bus(None, "socketcan")
    # refused before opening: SocketCAN would open with no channel, bound to every interface
    import can
    opened = []
    monkeypatch.setattr(can, "Bus", lambda **kw: opened.append(kw))
    with pytest.raises(DriverConfigurationError, match="no CAN channel given"):
        open_bus(None, "socketcan")
    assert opened == []
    monkeypatch.setenv("CAN_CHANNEL", "vcan7")           # python-can's configuration names one
    open_bus(None, "socketcan")
    assert opened[-1]["channel"] == "vcan7"


def test_out_below_a_file(ws, capsys):
    (ws / "afile").write_text("mine\n")
    _rejected(["run", str(ws / "configs/scenarios/paper.yaml"), "--out", str(ws / "afile" / "sub" / "run"),
               "--driver", "kinematic"], ws, capsys, "--out", "afile")


def test_out_not_writable(ws, capsys, monkeypatch):
    import os

    locked = ws / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if os.access(locked, os.W_OK):
        # root may write anywhere: answer as the folder's mode bits answer the robot's
        # unprivileged user (the harness asks os.access)
        real = os.access
        monkeypatch.setattr(os, "access", lambda path, mode: (real(path, mode) and not (
            Path(path) == locked and mode & os.W_OK and not locked.stat().st_mode & stat.S_IWUSR)))
    try:
        _rejected(["run", str(ws / "configs/scenarios/paper.yaml"), "--out", str(locked / "run"),
                   "--driver", "kinematic"], ws, capsys, "--out", "not writable")
    finally:
        locked.chmod(0o700)


OPTIONS = {
    "--physics-hz 0": (["--driver", "pybullet", "--physics-hz", "0"], ["--physics-hz", "> 0"]),
    "--physics-hz -240": (["--driver", "pybullet", "--physics-hz", "-240"], ["--physics-hz"]),
    "--physics-hz 7 (does not divide Ts)": (["--driver", "pybullet", "--physics-hz", "7", "--sensors", "geometric"],
                                            ["physics", "7"]),
    "--physics-hz x": (["--driver", "pybullet", "--physics-hz", "x"], ["--physics-hz"]),
    "--renderer vulkan": (["--driver", "pybullet", "--renderer", "vulkan"], ["--renderer"]),
    "--sensors lidar": (["--driver", "pybullet", "--sensors", "lidar"], ["--sensors"]),
    "--sensor-timeout-ms 0": (["--driver", "robot", "--sensor-timeout-ms", "0"], ["--sensor-timeout-ms"]),
    "--sensor-timeout-ms -5": (["--driver", "robot", "--sensor-timeout-ms", "-5"], ["--sensor-timeout-ms"]),
    "--can-lead-ms -5": (["--driver", "hil", "--can-lead-ms", "-5"], ["--can-lead-ms", ">= 0"]),
    "--can-lead-ms nan": (["--driver", "hil", "--can-lead-ms", "nan"], ["--can-lead-ms"]),
    "--bitrate 0": (["--driver", "hil", "--bitrate", "0"], ["--bitrate"]),
    "--feedback-timeout-ms 0": (["--driver", "hil", "--feedback-timeout-ms", "0"], ["--feedback-timeout-ms"]),
    "--feedback-timeout-ms 20 (under 3 feedback periods)": (["--driver", "hil", "--interface", "virtual",
                                                             "--feedback-timeout-ms", "20"],
                                                            ["--feedback-timeout-ms 20", "at least 30"]),
    "--gui with the kinematic backend": (["--driver", "kinematic", "--gui"], ["--gui", "pybullet"]),
    "--driver nosuch": (["--driver", "nosuch"], ["nosuch"]),
    "--control bogus=1": (["--driver", "kinematic", "--control", "bogus=1"], ["bogus"]),
    "--control occlusion=maybe": (["--driver", "kinematic", "--control", "occlusion=maybe"], ["occlusion"]),
    "--control without =": (["--driver", "kinematic", "--control", "occlusion"], ["--control"]),
    "--control a key twice": (["--driver", "kinematic", "--control", "estimator={a: 1, a: 2}"], ["twice"]),
}


# the one the PyBullet backend itself refuses (the others are refused before it is imported)
NEEDS_PYBULLET = {"--physics-hz 7 (does not divide Ts)"}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.pybullet) if c in NEEDS_PYBULLET else c
                                  for c in OPTIONS])
def test_a_bad_option(ws, capsys, case):
    extra, named = OPTIONS[case]
    _rejected(_run(ws, ws / "configs/scenarios/paper.yaml", *extra), ws, capsys, *named)


@pytest.mark.pybullet
def test_gui_without_a_display_is_an_error_not_exit_1(ws, capsys, monkeypatch):
    """PyBullet's GUI ended the process with exit 1, "mission failed"."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _rejected(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "pybullet", "--gui", "--sensors",
                   "geometric"), ws, capsys, "--gui", "DISPLAY")


def test_hil_without_an_interface_uses_socketcan_and_says_the_kernel_lacks_it(ws, capsys, monkeypatch):
    """One rule with motor-node: python-can's configuration, else SocketCAN on Linux;
    where the kernel has no SocketCAN, that is said in words (it said
    'Unknown interface type "None"'). Nothing is created, can.log of the earlier run
    is intact."""
    import socket

    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.setenv("HOME", str(ws))           # no ~/.canrc
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        pytest.skip("this kernel has SocketCAN (the VM tests cover the bus)")
    except OSError:
        pass
    _rejected(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "hil", "--channel", "vcan0", "--world",
                   "kinematic"), ws, capsys, "vcan0", "SocketCAN")


@pytest.mark.slow
def test_a_hil_run_that_fails_at_start_leaves_the_earlier_folder_intact(ws, capsys):
    """No motor node on the bus: the run fails at start-up (exit 3). It used to open
    can.log first, truncating the earlier run's while its summary and trace stayed."""
    _rejected(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "hil", "--interface", "virtual",
                   "--channel", "nobody-here", "--world", "kinematic"), ws, capsys, code=3)


@pytest.mark.parametrize("failure", ["a bad scenario", pytest.param("no motor node", marks=pytest.mark.slow)])
def test_a_refused_or_failed_start_into_a_fresh_folder_creates_nothing(ws, capsys, failure):
    fresh = ["--out", str(ws / "fresh" / "run"), "--quiet"]
    if failure == "a bad scenario":
        _rejected(["run", str(_scenario(ws, _set("Ts", -1.0))), *fresh, "--driver", "kinematic"], ws, capsys,
                  "bad.yaml", "Ts")
    else:
        _rejected(["run", str(ws / "configs/scenarios/paper.yaml"), *fresh, "--driver", "hil", "--interface",
                   "virtual", "--channel", "nobody-here", "--world", "kinematic"], ws, capsys, code=3)
    assert not (ws / "fresh").exists()


# ---- the board emulators and the log tools --------------------------------------------

NODES = {
    "motor-node --watchdog-ms 0": (["motor-node", "--channel", "x", "--interface", "virtual", "--watchdog-ms", "0"],
                                   ["--watchdog-ms"]),
    "motor-node --feedback-ms 0": (["motor-node", "--channel", "x", "--interface", "virtual", "--feedback-ms", "0"],
                                   ["--feedback-ms"]),
    "motor-node --feedback-ms -1": (["motor-node", "--channel", "x", "--interface", "virtual", "--feedback-ms",
                                     "-1"], ["--feedback-ms"]),
    "motor-node feedback slower than the watchdog": (["motor-node", "--channel", "x", "--interface", "virtual",
                                                      "--feedback-ms", "500"], ["--feedback-ms", "--watchdog-ms"]),
    "motor-node without --channel": (["motor-node"], ["--channel"]),
    "sonar-node --period-ms 0": (["sonar-node", "--channel", "x", "--interface", "virtual", "--period-ms", "0"],
                                 ["--period-ms"]),
    "sonar-node --obstacle 1,2": (["sonar-node", "--channel", "x", "--interface", "virtual", "--obstacle", "1,2"],
                                  ["1,2"]),
    "check-frames --period-ms 0": (["check-frames", "LOG", "--period-ms", "0"], ["--period-ms"]),
    "check-frames --period-ms nan": (["check-frames", "LOG", "--period-ms", "nan"], ["--period-ms"]),
    "replay --ids zz": (["replay", "LOG", "--channel", "x", "--interface", "virtual", "--ids", "zz"], ["--ids", "zz"]),
}


@pytest.mark.parametrize("case", list(NODES))
def test_a_bad_tool_option(ws, capsys, case):
    argv, named = NODES[case]
    log = str(ws / "results" / "good" / "can.log")
    _rejected([log if a == "LOG" else a for a in argv], ws, capsys, *named)


# ---- crashes, interrupts, file modes --------------------------------------------------

def test_a_crash_mid_run_is_exit_4_with_its_traceback_and_the_periods_kept(ws, capsys, monkeypatch):
    """Any exception that escaped was exit 1, which the robot's unit takes for a
    mission that failed cleanly."""
    from harness.control.controller import Controller

    real, calls = Controller.step, []

    def step(self, inp):
        calls.append(1)
        if len(calls) == 20:
            raise RuntimeError("a bug in the harness")
        return real(self, inp)

    monkeypatch.setattr(Controller, "step", step)
    out = ws / "crash"
    rc = cli.main(["run", str(ws / "configs/scenarios/paper.yaml"), "--out", str(out), "--quiet", "--no-video",
                   "--no-plots", "--driver", "kinematic"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == cli.INTERNAL_ERROR == 4
    assert err[-1] == f"harness: internal error: RuntimeError: a bug in the harness; traceback in {out}/traceback.txt"
    assert "Traceback" not in "\n".join(err)
    tb = (out / "traceback.txt").read_text()
    assert tb.startswith("Traceback") and "a bug in the harness" in tb and "def step" not in tb
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "internal error" and s["steps"] == 19 and not s["success"]
    assert len((out / "trace.csv").read_text().splitlines()) == 1 + 19


@pytest.mark.pybullet
def test_a_pybullet_failure_mid_run_is_a_driver_error_not_a_crash(ws, capsys, monkeypatch):
    """PyBullet refusing a call inside a period (here the render, as when the GUI
    window is closed or the connection lost) ends the run as a driver error naming
    the call: exit 3, the periods that ran kept, no traceback file."""
    import pybullet

    from drivers.pybullet.camera import Renderer

    real, calls = Renderer.render, []

    def render(self, *a, **k):
        calls.append(1)
        if len(calls) == 7:      # one render a period, after one at activation: period 6's
            raise pybullet.error("Not connected to physics server.")
        return real(self, *a, **k)

    monkeypatch.setattr(Renderer, "render", render)
    out = ws / "lost"
    rc = cli.main(["run", str(ws / "configs/scenarios/paper.yaml"), "--out", str(out), "--quiet", "--no-video",
                   "--no-plots", "--driver", "pybullet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3, err
    assert err[-1] == "harness: driver error: pybullet: read failed: Not connected to physics server.", err
    assert not (out / "traceback.txt").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 5 and not s["success"], s["steps"]
    assert len((out / "trace.csv").read_text().splitlines()) == 1 + 5


def test_a_crash_before_the_run_writes_its_traceback_elsewhere(ws, capsys, monkeypatch, tmp_path):
    import tempfile

    import harness.run

    def boom(*a, **k):
        raise RuntimeError("broken before the start")

    monkeypatch.setattr(harness.run, "build", boom)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    before = _tree(ws / "results")
    rc = cli.main(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "kinematic"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 4 and len(err) == 1 and "broken before the start" in err[0]
    tb = list((tmp_path / "tmp").glob("harness-traceback-*.txt"))
    assert len(tb) == 1 and str(tb[0]) in err[0] and "RuntimeError" in tb[0].read_text()
    assert _tree(ws / "results") == before


def test_an_interrupt_before_the_start_does_not_claim_outputs(ws, capsys, monkeypatch):
    """On SIGTERM before anything ran it said 'robot commanded to zero, outputs written'."""
    import harness.run

    def stop(*a, **k):
        raise cli.Terminated()

    monkeypatch.setattr(harness.run, "build", stop)
    before = _tree(ws)
    rc = cli.main(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "kinematic"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 143 and len(err) == 1 and "nothing was written" in err[0] and "outputs written" not in err[0]
    assert _tree(ws) == before


def test_every_output_file_has_one_mode(ws, capsys):
    """summary.json and trace.csv were 0600 (mkstemp's), the plots 0644."""
    import os

    out = ws / "modes"
    old = os.umask(0o022)
    try:
        assert cli.main(["run", str(ws / "configs/scenarios/paper.yaml"), "--out", str(out), "--quiet",
                         "--no-video", "--driver", "kinematic"]) == 0
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.rglob("*") if p.is_file()}
    assert {"summary.json", "trace.csv"} <= set(modes) and len(modes) > 3
    assert set(modes.values()) == {0o644}, modes


def test_a_new_run_into_an_earlier_folder_leaves_one_run(ws, capsys):
    """The earlier run's can.log (a HIL run's) is not this kinematic run's: it goes, so
    the folder does not mix two runs."""
    good = ws / "results" / "good"
    assert (good / "can.log").exists()
    assert cli.main(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "kinematic")) == 0
    assert not (good / "can.log").exists() and not list(good.glob(".*partial*"))
    assert json.loads((good / "summary.json").read_text())["success"] is True


def test_a_new_run_keeps_the_users_files_and_drops_the_earlier_plots(ws, capsys, monkeypatch):
    """A file of the user's in the folder stays; a run without plots removes the earlier
    run's; a backend that fails to import (any exception) does not break the run."""
    from drivers import registry
    good = ws / "results" / "good"
    assert (good / "plots" / "trajectory.png").exists()
    (good / "notes.txt").write_text("mine\n")
    (ws / "broken_plugin.py").write_text("raise RuntimeError('this plugin cannot start')\n")
    monkeypatch.syspath_prepend(str(ws))
    monkeypatch.setitem(registry._extra, "broken", "broken_plugin:Driver")
    assert cli.main(_run(ws, ws / "configs/scenarios/paper.yaml", "--driver", "kinematic", "--no-plots")) == 0
    assert (good / "notes.txt").read_text() == "mine\n"
    assert not (good / "plots").exists() and not (good / "can.log").exists()


def test_a_run_into_a_fresh_folder_loads_no_other_backend(ws, monkeypatch):
    """Which earlier outputs to remove is asked of the backends only for a file that is
    there: a fresh folder's run looks up its own backend alone."""
    import drivers
    from harness.run import run_scenario
    from harness.scenario import load_scenario
    seen = []
    real = drivers.get_driver_class
    monkeypatch.setattr(drivers, "get_driver_class", lambda name: seen.append(name) or real(name))
    sc = load_scenario(ws / "configs/scenarios/paper.yaml")
    run_scenario(sc, "kinematic", ws / "results" / "fresh", plots=False, video=False)
    assert set(seen) == {"kinematic"}, seen
    run_scenario(sc, "kinematic", ws / "results" / "fresh", plots=False, video=False)    # the run's own files
    assert set(seen) == {"kinematic"}, seen


def test_a_perception_fault_stops_the_robot_for_that_period_and_the_run_goes_on():
    """An OpenCV error inside the detector is contained as the controller's numerical
    faults are: that period's command is zero with the fault named, the next period
    runs normally."""
    import cv2
    import numpy as np

    from drivers.base import Observation
    from harness.perception import Perception
    from harness.run import make_controller
    from harness.scenario import load_scenario

    sc = load_scenario(REPO / "configs/scenarios/paper.yaml")
    perception = Perception(sc.camera, sc.target.size, sc.robot.camera_height)
    calls = []

    def detect(image):
        calls.append(1)
        if len(calls) == 1:
            raise cv2.error("OpenCV(4.x) detectMarkers: a broken frame")
        return None

    perception.detector.detect = detect
    controller = make_controller(sc)
    image = np.zeros((480, 640, 3), np.uint8)
    obs = Observation(0.0, 0.0, 0.0, image=image, depth_image=np.ones((480, 640), np.float32))
    _, inp = perception(obs)
    out = controller.step(inp)
    assert "perception fault" in inp.fault and "a broken frame" in out.fault
    assert np.array_equal(out.command, np.zeros(3))
    _, inp2 = perception(obs)
    assert inp2.fault is None and controller.step(inp2).fault is None


def test_bench_worker_memory_needs_runs_past_the_warm_up(capsys):
    from harness.tools.bench import WORKER_MEMORY_WARMUP
    from harness.cli import main

    assert main(["bench", "--worker-memory", str(WORKER_MEMORY_WARMUP + 1)]) == 2
    err = capsys.readouterr().err
    assert f"--worker-memory {WORKER_MEMORY_WARMUP + 1}" in err and f"more than {WORKER_MEMORY_WARMUP + 1}" in err
