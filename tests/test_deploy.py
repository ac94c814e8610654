"""The robot's systemd units: their command lines are ones the harness accepts, with
the shipped defaults."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parents[1] / "configs" / "systemd"


def _unit(name: str) -> dict[str, list[str]]:
    text = (SYSTEMD / name).read_text().replace("\\\n", " ")
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        m = re.match(r"^(\w+)=(.*)$", line.strip())
        if m:
            out.setdefault(m.group(1), []).append(m.group(2))
    return out


def _defaults() -> dict[str, str]:
    env = {}
    for line in (SYSTEMD / "harness-robot.default").read_text().splitlines():
        if line and not line.startswith("#"):
            k, _, v = line.partition("=")
            env[k] = v
    return env


def _expand(cmd: str, env: dict) -> list[str]:
    words = shlex.split(re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], cmd))
    return words[1:] if words[0].startswith("-") else words


def test_robot_unit_runs_the_robot_driver_on_can0():
    from harness.cli import build_parser

    unit, env = _unit("harness-robot.service"), _defaults()
    argv = _expand(unit["ExecStart"][0], env)
    assert argv[0].endswith("/harness")
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run" and args.driver == "robot" and args.channel == "can0"
    assert args.interface == "socketcan" and args.camera == env["HARNESS_CAMERA"]
    assert args.calibration == env["HARNESS_CALIBRATION"]
    # all three of the paper's controllers: the occluder from the sonar ring (no depth
    # on the robot's camera), which the scenario must hear obstacles through
    from harness.scenario import load_scenario
    assert args.control == ["occluders=sonar"]
    sc = load_scenario(SYSTEMD.parents[1] / env["HARNESS_SCENARIO"])
    assert sc.sensors.sonar.model == "ring"
    # the paper's mission, heard through the ring: paper.yaml but for its name and sonar model
    from dataclasses import replace

    from harness.scenario import SCENARIO_DIR
    paper = load_scenario(SCENARIO_DIR / "paper.yaml")
    assert replace(sc, name=paper.name, path=paper.path, sensors=paper.sensors) == paper
    assert replace(sc.sensors, sonar=paper.sensors.sonar) == paper.sensors
    # SIGTERM is the clean stop (stop frames, exit 143); 1 is a mission that failed; a
    # crash of the harness (4), a bad input (2) or a driver error (3) fails the unit
    from harness.cli import INTERNAL_ERROR
    assert unit["KillSignal"] == ["SIGTERM"] and set(unit["SuccessExitStatus"][0].split()) == {"1", "143"}
    assert INTERNAL_ERROR not in (0, 1, 2, 3, 143)
    assert "harness-can0.service" in unit["After"][0]


def test_can0_unit_sets_the_bitrate():
    unit, env = _unit("harness-can0.service"), _defaults()
    starts = [_expand(c, env) for c in unit["ExecStart"]]
    up = next(w for w in starts if "bitrate" in w)
    assert up[:5] == ["/sbin/ip", "link", "set", "can0", "up"]
    assert int(up[up.index("bitrate") + 1]) == 500000


def _verify(folder: Path) -> tuple[int, str]:
    import subprocess

    units = sorted(str(p) for p in folder.glob("*.service"))
    proc = subprocess.run(["systemd-analyze", "verify", "--man=no", "--recursive-errors=no", *units],
                          capture_output=True, text=True, timeout=60)
    return proc.returncode, (proc.stdout + proc.stderr).strip()


def test_units_pass_systemd_analyze_verify(tmp_path):
    """systemd's own checker on the shipped units, installed where docs/guide-robot.md puts them
    (/opt/harness → this checkout, whose .venv/bin/harness exists): no warning at all.
    A unit with a mistyped key or value fails the same check. Without systemd-analyze
    a skip, except under `make test` and CI (.ci/system-packages installs it), where it fails."""
    import os
    import shutil
    import sys

    if shutil.which("systemd-analyze") is None:
        msg = "no systemd-analyze here: install the systemd package (.ci/system-packages does)"
        if os.environ.get("HARNESS_CI"):
            pytest.fail(msg)
        pytest.skip(msg)

    repo = SYSTEMD.parents[1]
    harness_bin = Path(sys.executable).parent / "harness"
    for p in SYSTEMD.glob("*.service"):
        text = p.read_text().replace("/opt/harness/.venv/bin/harness", str(harness_bin))
        (tmp_path / p.name).write_text(text.replace("/opt/harness", str(repo)))
    rc, out = _verify(tmp_path)
    assert rc == 0 and out == "", out
    broken = tmp_path / "broken"
    broken.mkdir()
    text = (tmp_path / "harness-robot.service").read_text()
    (broken / "harness-robot.service").write_text(text.replace("Restart=no", "Restart=sometimes"))
    rc, out = _verify(broken)
    assert "restart" in out.lower(), out
