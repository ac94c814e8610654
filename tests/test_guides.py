"""The commands of the task guides (docs/guide-campaign.md, docs/guide-vcan.md,
docs/guide-faults.md, docs/guide-robot.md) and of the README's task sections, read from those files at test
time and run as a user types them, each checked for its exit status and for the files
the guide says it writes. A command the test does not know how to run fails the test,
so a guide cannot change without its test following.

What differs from the user's command, and why:

- Every ``harness`` is this checkout's (``python -m harness`` with the checkout on
  ``PYTHONPATH``), run in a temporary folder that stands for the user's working
  directory (``configs/`` and ``urdf/`` linked in where a command names them by path).
- Campaigns are scaled down (a 1,000-run campaign is hours): a size option
  (``--n N``, ``--in-scope N``, or none, which means ``--n 100``) becomes ``--in-scope
  2`` (``--n 2`` of clutter draws two layouts the scope check rejects, and runs no
  scenario), ``--workers`` at most 2, ``--quiet``; the guide's campaigns each get an
  ``--out`` of their own (two of them would share ``results/campaigns/clutter``), and
  ``--address`` (a Ray cluster) is dropped: Ray then starts a local instance.
- The vcan guide runs where vcan0 exists, else in the socketcan group's VM, with a
  shorter mission there (see ``VM_RUN_OPTIONS`` and ``test_vcan_guide_runs_top_to_bottom``).
- The robot guide's install, can0 and systemd steps need root, a CAN adapter and the
  robot; its step 3 runs on the robot's fakes (see ``test_robot_guide_check_before_driving``).

Not run here: the quick start's ``make test`` (CI runs exactly that) and the set-up half of
``make run`` (``make test``'s too; its mission is run); the README's "Check the motor
frames" block, the vcan guide's commands with their defaults (``--interface``, ``--out``,
every identifier replayed), which would boot the VM's slow mission a second time.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.socketcan_vm import INSIDE, REPO

PY = sys.executable
DOCS = REPO / "docs"
slow = pytest.mark.slow
pybullet = pytest.mark.pybullet


# -- reading the guides ----------------------------------------------------------------------

def sh_blocks(text: str, where: str) -> list[str]:
    """The text of every fenced ```sh block of Markdown ``text`` (indented ones too, as in
    a numbered list), dedented."""
    blocks = []
    for m in re.finditer(r"^( *)```sh\n(.*?)^ *```", text, re.S | re.M):
        indent = len(m.group(1))
        blocks.append("".join(line[indent:] if line[:indent].isspace() else line
                              for line in m.group(2).splitlines(keepends=True)))
    assert blocks, f"{where}: no ```sh block"
    return blocks


def guide_blocks(path: Path) -> list[str]:
    return sh_blocks(path.read_text(), str(path))


def readme_blocks(heading: str) -> list[str]:
    """The sh blocks of the README's section ``heading``, up to the next heading of its
    level or above."""
    text = (REPO / "README.md").read_text()
    level = len(heading) - len(heading.lstrip("#"))
    start = text.index(f"\n{heading}\n") + len(heading) + 2
    end = re.search(rf"^#{{1,{level}}} ", text[start:], re.M)
    return sh_blocks(text[start:start + end.start()] if end else text[start:], f"README.md, {heading}")


def command_lines(block: str) -> list[str]:
    """A block's commands as lines: continuations (``\\`` at the end) joined, blank and
    comment-only lines dropped, a trailing comment kept (the shell drops it)."""
    text = block.replace("\\\n", " ")
    return [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def words(line: str) -> list[str]:
    return shlex.split(line, comments=True)


def _env() -> dict[str, str]:
    pp = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{pp}" if pp else str(REPO))


def harness(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """``harness ARGV`` as the user types it (``argv[0]`` is "harness"), from ``cwd``."""
    assert argv[0] == "harness", argv
    t0 = time.monotonic()
    done = subprocess.run([PY, "-m", "harness", *argv[1:]], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    print(f"{time.monotonic() - t0:6.1f} s  {shlex.join(argv)}  -> exit {done.returncode}")
    return done


def _ok(done: subprocess.CompletedProcess, argv: list[str]) -> None:
    assert done.returncode == 0, f"{shlex.join(argv)}: exit {done.returncode}\n{done.stdout[-3000:]}\n" \
                                 f"{done.stderr[-3000:]}"


def _checkout_dir(tmp: Path) -> Path:
    """A working directory that has the checkout's configs/ and urdf/ (as /opt/harness or a
    clone has), and nothing else: results/ lands in it."""
    work = tmp / "work"
    work.mkdir(parents=True)
    for d in ("configs", "urdf"):
        (work / d).symlink_to(REPO / d, target_is_directory=True)
    return work


# -- campaigns ----------------------------------------------------------------------------------

def _opt(argv: list[str], name: str) -> str | None:
    return argv[argv.index(name) + 1] if name in argv else None


def _drop(argv: list[str], name: str) -> list[str]:
    if name not in argv:
        return argv
    i = argv.index(name)
    return argv[:i] + argv[i + 2:]


def scaled_campaign(argv: list[str], out: str | None = None) -> list[str]:
    """A ``harness campaign FAMILY ...`` command scaled down (see the module's docstring);
    ``out``: its ``--out`` (kept as written when None)."""
    assert argv[:2] == ["harness", "campaign"] and argv[2] != "compare", argv
    a = _drop(_drop(argv, "--n"), "--in-scope")
    a = _drop(a, "--address")
    workers = _opt(a, "--workers")
    a = _drop(a, "--workers") + ["--in-scope", "2", "--workers", str(min(int(workers or 2), 2))]
    if out is not None:
        a = _drop(a, "--out") + ["--out", out]
    return a if "--quiet" in a else a + ["--quiet"]


OUTCOMES = ("success", "collision", "blocked", "occluded", "lost", "not_converged", "error", "rejected")


def check_campaign_folder(out: Path, argv: list[str]) -> dict:
    """What guide-campaign.md's "Results" says a campaign folder holds, for ``argv``."""
    meta = json.loads((out / "campaign.json").read_text())
    s = json.loads((out / "summary.json").read_text())
    rows = list(csv.DictReader(open(out / "runs.csv", newline="")))
    assert s["complete"] is True and s["family"] == argv[2] and s["requested_in_scope"] == 2, s
    for opt, key in (("--driver", "driver"), ("--sensors", "sensors"), ("--seed", "seed")):
        if opt in argv:
            assert str(s[key]) == _opt(argv, opt), (opt, s[key])
    assert s["backend"] == (_opt(argv, "--backend") or "local") and meta["family"] == argv[2]
    assert sorted(s["counts"]) == sorted(OUTCOMES) and sum(s["counts"].values()) == len(rows), (s["counts"], rows)
    in_scope = [r for r in rows if r["outcome"] != "rejected"]
    assert len(in_scope) == 2 and all(r["outcome"] in OUTCOMES for r in rows), rows
    assert set(s["success"]) == {"k", "n", "rate", "wilson95"} and "upper95" in s["collisions"], s
    assert s["success"]["n"] == sum(r["outcome"] != "error" for r in in_scope)
    assert {"above_2dplus", "below_2dplus", "single_obstacle_or_none"} <= set(s["by_spacing"]), s["by_spacing"]
    for r in in_scope:                                      # the failures, each reproducible
        stem = out / "scenarios" / f"{int(r['index']):05d}"
        if r["outcome"] == "error":
            assert stem.with_suffix(".error.txt").is_file(), r
        elif r["outcome"] != "success":
            assert stem.with_suffix(".yaml").is_file() and Path(f"{stem}.trace.csv").is_file(), r
    plots = {p.name for p in (out / "plots").iterdir()}
    want = {"success_rate.png", "clearance.png"} | ({"failures.png"} if s["success"]["k"] < len(in_scope) else set())
    assert want <= plots, plots
    return s


def check_sweep_folder(out: Path, argv: list[str], stdout: str) -> None:
    """``--sweep``: a campaign per level in OUT/level-<i>/, and OUT/sweep.json, sweep.md
    (also printed) and sweep.png, per level the values its sweeps zip together."""
    sweeps = {k: [float(x) for x in v.split(",")] for k, _, v in
              (s.partition("=") for opt, s in zip(argv, argv[1:]) if opt == "--sweep")}
    (n,) = {len(v) for v in sweeps.values()}            # zipped sweeps: one length
    sw = json.loads((out / "sweep.json").read_text())
    assert (out / "sweep.png").is_file()
    table = (out / "sweep.md").read_text().strip()
    assert table in stdout, (table, stdout)
    assert [lv["level"] for lv in sw["levels"]] == list(range(n)) and sw["keys"] == list(sweeps), sw["keys"]
    level_args = list(argv)
    while "--sweep" in level_args:
        level_args = _drop(level_args, "--sweep")
    for i, lv in enumerate(sw["levels"]):
        assert lv["values"] == {k: v[i] for k, v in sweeps.items()}, lv["values"]
        s = check_campaign_folder(out / f"level-{i}", level_args)
        assert lv["success"] == s["success"] and lv["n"] == 2, (lv, s["success"])
    assert not (out / f"level-{n}").exists()


def _run_campaign_block(lines: list[str], work: Path, own_out: bool) -> list[str]:
    """Every line of a campaign block, in order, from ``work``; ``own_out``: each campaign
    into a folder of its own. Returns the commands run."""
    ran = []
    for k, line in enumerate(lines):
        argv = words(line)
        assert argv[:2] == ["harness", "campaign"], f"not a campaign command; the test runs no other: {line}"
        if argv[2] == "compare":
            _compare(argv, lines[:k], work)
            ran.append(shlex.join(argv))
            continue
        out = f"c{k}" if own_out else None
        a = scaled_campaign(argv, out)
        done = harness(a, work)
        _ok(done, a)
        dest = work / (out or _opt(a, "--out") or f"results/campaigns/{argv[2]}{'-sweep' if '--sweep' in a else ''}")
        if "--sweep" in a:
            check_sweep_folder(dest, a, done.stdout)
        else:
            s = check_campaign_folder(dest, a)
            assert f"success {s['success']['k']} of {s['success']['n']}" in done.stdout, done.stdout
        ran.append(shlex.join(a))
    return ran


def _compare(argv: list[str], before: list[str], work: Path) -> None:
    """``harness campaign compare A B``. Where A or B is not a folder an earlier line of the
    block wrote, it is made by the block's first campaign of A's family (the guide's "run
    the baseline and the change on the same family, seed and backend", with no change
    between them: then no scenario may change outcome)."""
    a_dir, b_dir = argv[3:5]
    family = Path(a_dir).name.split("-")[0]
    made = False
    for d in (a_dir, b_dir):
        if not (work / d / "campaign.json").exists():
            src = next(words(ln) for ln in before if words(ln)[2] == family)
            a = scaled_campaign(src, d)
            _ok(harness(a, work), a)
            made = True
    done = harness(argv, work)
    _ok(done, argv)
    family = json.loads((work / a_dir / "campaign.json").read_text())["family"]
    changed = re.search(rf"^{family} seed \d+: {re.escape(a_dir)} .*→ {re.escape(b_dir)} .*: (\d+) of (\d+) "
                        r"common scenarios changed outcome", done.stdout, re.M)
    assert changed and int(changed.group(2)) >= 2, done.stdout
    if made:
        assert changed.group(1) == "0", done.stdout


@slow
@pybullet
def test_campaign_guide_commands(tmp_path):
    """Every command of docs/guide-campaign.md's sh blocks, scaled down (the module's
    docstring), each campaign writing what "Results" lists."""
    if os.environ.get("HARNESS_CI") != "1":
        pytest.importorskip("ray", reason="the guide's --backend ray: the [cluster] extra")
    lines = [ln for b in guide_blocks(DOCS / "guide-campaign.md") for ln in command_lines(b)]
    ran = _run_campaign_block(lines, _checkout_dir(tmp_path), own_out=True)
    assert len(ran) == len(lines) >= 6, ran
    drivers = {_opt(words(ln), "--driver") for ln in lines}
    assert {"pybullet", None} <= drivers and any("--backend ray" in ln for ln in lines)


@slow
def test_readme_campaign_commands(tmp_path):
    """The README's "Run a campaign" block, top to bottom in one folder, as written but
    scaled down: its compare line compares the two campaigns the block wrote."""
    lines = command_lines(readme_blocks("### Run a campaign")[0])
    ran = _run_campaign_block(lines, _checkout_dir(tmp_path), own_out=False)
    assert len(ran) == len(lines) >= 5, ran


# -- runs ------------------------------------------------------------------------------------------

def check_run_folder(out: Path, argv: list[str]) -> dict:
    """What the README says a run writes: summary.json, trace.csv, plots/ (the paper's
    figures 5-7), camera.mp4 where a camera was rendered."""
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] is True, s
    rows = list(csv.DictReader(open(out / "trace.csv", newline="")))
    assert len(rows) == s["steps"], (len(rows), s["steps"])
    assert {p.name for p in (out / "plots").iterdir()} >= {"trajectory.png", "controls.png", "mu_distances.png"}
    if "--driver" in argv:
        assert s["driver"] == _opt(argv, "--driver"), s["driver"]
    if s["driver"] == "pybullet":
        assert s["driver_info"]["sensors"] == "rendered" and (out / "camera.mp4").stat().st_size > 0, s["driver_info"]
    for kv in (v for k, v in zip(argv, argv[1:]) if k == "--control"):
        key, _, value = kv.partition("=")
        assert float(s["control"][key]) == float(value), (key, s["control"][key])
    return s


@slow
@pybullet
def test_readme_mission_commands_and_make_run(tmp_path):
    """The README's "Run a mission" block as written, and the command of ``make run`` (the
    quick start's; its venv set-up is ``make test``'s too): each exits 0 and writes
    results/<scenario>/."""
    work = _checkout_dir(tmp_path)
    for line in command_lines(readme_blocks("### Run a mission")[0]):
        argv = words(line)
        assert argv[:2] == ["harness", "run"], line
        _ok(done := harness(argv, work), argv)
        check_run_folder(work / "results" / Path(argv[2]).stem, argv)
        assert "SUCCESS" in done.stdout
    recipe = re.search(r"^run: .*\n\t(.*)$", (REPO / "Makefile").read_text(), re.M).group(1)
    argv = words(recipe)
    assert argv[0] == "$(BIN)/harness", recipe
    argv[0] = "harness"
    work = _checkout_dir(tmp_path / "make-run")
    _ok(harness(argv, work), argv)
    s = check_run_folder(work / "results" / "paper", argv)
    assert s["driver"] == "pybullet"


# -- the robot --------------------------------------------------------------------------------------

ROBOT_RUN = """
import sys
from drivers.robot.fakes import FakeNodes
from harness import cli
with FakeNodes({channel!r}, "virtual", {urdf!r}, {circles!r}):
    rc = cli.main({argv!r})
sys.exit(rc)
"""


def robot_step3(path: Path) -> list[list[str]]:
    """The commands of the robot guide's step 3, which are inline code in its text."""
    text = path.read_text()
    step = re.search(r"^3\. \*\*Check before driving\.\*\*(.*?)^\d\. ", text, re.S | re.M).group(1)
    return [words(" ".join(c.split())) for c in re.findall(r"`(harness [^`]+)`", step)]


@slow
@pybullet
def test_robot_guide_check_before_driving(tmp_path):
    """docs/guide-robot.md, step 3, on the robot's fakes: the mission from the terminal
    with a recorded video as the camera and the motor and sonar nodes on python-can's
    in-process bus (``--interface virtual`` added: the robot's can0 is SocketCAN,
    python-can's default there), stopped with Ctrl-C as the guide says (the still
    camera never lets it converge; the mission runs 120 s), then the guide's
    check-frames, which must report no violation.

    Not run: step 1 (apt-get, useradd, the clone, ``make setup-robot``, install,
    systemctl: root and the robot's PC; the core install is tests/test_package.py's,
    which runs the systemd unit's exact command on it), step 2 (can0 and candump need
    a CAN adapter), steps 4 and 5 (systemctl, journalctl: the unit, which
    tests/test_package.py runs)."""
    import can

    from drivers.base import staged_path
    from drivers.robot.fakes import calibration_path, record_camera_video
    from harness.scenario import load_scenario

    (run, check) = robot_step3(DOCS / "guide-robot.md")
    assert run[:2] == ["harness", "run"] and check[:2] == ["harness", "check-frames"], (run, check)
    work = _checkout_dir(tmp_path)
    sc = load_scenario(work / run[2])
    # the camera: the start view for the whole mission (its duration at 10 frames a
    # second; a period is 150 ms), so that the stream outlasts a slow machine's start
    video = record_camera_video(sc, tmp_path / "camera.avi", frames=int(10 * sc.duration) + 10, fps=10.0)
    # the sonar node's obstacles: the scenario's, in the robot's frame at the start
    st, cos, sin = sc.start, math.cos(sc.start.theta), math.sin(sc.start.theta)
    circles = [(cos * (o.x - st.x) + sin * (o.y - st.y), -sin * (o.x - st.x) + cos * (o.y - st.y), o.radius)
               for o in sc.obstacles]
    channel = f"guide-{os.getpid()}"
    argv = list(run[1:])
    for opt, value in (("--channel", channel), ("--camera", str(video)),
                       ("--calibration", str(calibration_path(video)))):
        assert opt in argv, (opt, run)
        argv[argv.index(opt) + 1] = value
    assert "--interface" not in argv, run
    argv += ["--interface", "virtual"]
    script = ROBOT_RUN.format(channel=channel, urdf=sc.robot.urdf, circles=circles, argv=argv)
    proc = subprocess.Popen([PY, "-c", script], cwd=work, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    out = work / "results" / Path(run[2]).stem
    log = out / "can.log"
    t0 = time.monotonic()
    try:
        while not (staged_path(log).exists() and staged_path(log).read_text().count(" 110#") >= 10):
            assert proc.poll() is None and time.monotonic() - t0 < 120, proc.communicate()
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)                 # Ctrl-C
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr, stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["driver"] == "robot" and s["stopped_by"] == "interrupted" and s["steps"] >= 10, s
    assert s["lost_steps"] == 0 and s["can"]["sonar_frames"] > 0 and s["can"]["log_complete"] is True, s["can"]
    # Ctrl-C sent stop frames: the last command of each identifier is mode 0, all zero
    from drivers.can.codec import PAN_COMMAND, WHEEL_COMMAND, Codec
    codec = Codec()
    last = {m.arbitration_id: codec.decode(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))
            if m.arbitration_id in (WHEEL_COMMAND, PAN_COMMAND)}
    assert last[WHEEL_COMMAND]["Mode"] == 0 and last[PAN_COMMAND]["Mode"] == 0, last
    assert last[WHEEL_COMMAND]["LeftWheelVelocity"] == last[WHEEL_COMMAND]["RightWheelVelocity"] == 0
    assert last[PAN_COMMAND]["PanVelocity"] == 0
    done = harness(check, work)
    _ok(done, check)                                     # "must report no violation"
    rep = json.loads(harness(check + ["--json"], work).stdout)
    assert rep["violations"] == [] and rep["trace"]["compared"] >= 10 and rep["trace"]["mismatched"] == 0, rep


# -- the virtual CAN bus ------------------------------------------------------------------------------

# Inside the emulated VM (no KVM, Python about 50x slower) the run takes the lead and
# feedback age the socketcan group's runs take (tests/test_socketcan.py, LEAD), and the
# group's 20 s mission instead of the paper mission: measured there, the paper mission
# ran 134 s of mission time in 267 s of wall time and failed (its CAN receiving thread
# fell 9.1 s behind the bus's 300 feedback frames a second, then a collision and an
# overrun), and its replay took 165 s. Everything else on the guide's lines is as written.
VM_RUN_OPTIONS = ["--can-lead-ms", "75", "--feedback-timeout-ms", "10000"]
VM_MISSION_S = 20.0


def vcan_script(lines: list[str], work: Path, status: Path, inside: bool,
                mission: Path | None = None) -> tuple[str, dict[int, str]]:
    """The guide's block as a bash script run from ``work``: each foreground command
    followed by a line that appends its index, exit status and the time to ``status``;
    ``harness`` this checkout's (a shim first on PATH); ``sudo`` a no-op inside the VM
    (root there), and where vcan0 already exists outside it the lines that create it
    are left out (they need root). ``inside``: the VM's run (``mission`` its scenario, see
    VM_RUN_OPTIONS). Returns the script and the commands it runs, by index."""
    shim = work.parent / "bin"
    shim.mkdir()
    (shim / "harness").write_text(f"#!/bin/sh\nexec {shlex.quote(PY)} -m harness \"$@\"\n")
    (shim / "harness").chmod(0o755)
    out = ["set -u", f"cd {shlex.quote(str(work))}", f"export PATH={shlex.quote(str(shim))}:$PATH",
           f"export PYTHONPATH={shlex.quote(_env()['PYTHONPATH'])}", 'sudo() { "$@"; }',
           f'echo "start 0 $(date +%s.%N)" >> {status}']
    ran = {}
    for k, line in enumerate(lines):
        if words(line)[0] == "sudo" and not inside:
            continue
        if inside and words(line)[:2] == ["harness", "run"]:
            w = words(line)
            line = shlex.join([*w[:2], str(mission), *w[3:], *VM_RUN_OPTIONS])
        out.append(line)
        ran[k] = line
        if not line.rstrip().endswith("&"):
            out.append(f'echo "{k} $? $(date +%s.%N)" >> {status}')
    out += ["wait", f'echo "wait $? $(date +%s.%N)" >> {status}']
    return "\n".join(out) + "\n", ran


@pytest.mark.socketcan
@slow
def test_vcan_guide_runs_top_to_bottom(tmp_path):
    """docs/guide-vcan.md's block, run by bash from an empty folder (its results/ there):
    vcan0 made, the motor node in the background, the paper mission through the bus,
    check-frames, the replay into candump, the kill. Where this kernel has no vcan0 it
    runs in the socketcan group's VM (tests/test_socketcan.py::test_socketcan_suite: one
    boot for the group), whose vcan0 the test deletes first so that the guide's step 1
    makes it again; the run there takes the group's emulation options and its short
    mission (VM_RUN_OPTIONS), and check-frames may fail there on the emulation's timing
    alone, as the group's HIL run does (and on nothing else)."""
    from tests.test_socketcan import _figures, _frames_carry_the_trace, _phase_lock_under_emulation, _scenario, _streams

    (block,) = guide_blocks(DOCS / "guide-vcan.md")
    lines = command_lines(block)
    work = tmp_path / "work"
    work.mkdir()
    status = tmp_path / "status.txt"
    script, ran = vcan_script(lines, work, status, INSIDE, _scenario(tmp_path, VM_MISSION_S) if INSIDE else None)
    (tmp_path / "guide.sh").write_text(script)
    if INSIDE:
        subprocess.run(["ip", "link", "del", "vcan0"], check=True)
    try:
        done = subprocess.run(["bash", str(tmp_path / "guide.sh")], capture_output=True, text=True, timeout=900)
    finally:
        if INSIDE and subprocess.run(["ip", "link", "show", "vcan0"], capture_output=True).returncode:
            subprocess.run("ip link add dev vcan0 type vcan && ip link set up vcan0", shell=True, check=True)
    said = f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    rows = [ln.split() for ln in status.read_text().splitlines()]
    rc = {r[0]: int(r[1]) for r in rows}
    t = [float(r[2]) for r in rows]
    _figures({"vcan_guide_steps_s": {(ran[int(r[0])] if r[0].isdigit() else r[0])[:60]: round(b - a, 1)
                                     for r, a, b in zip(rows[1:], t, t[1:])}})
    cmd = {k: words(line) for k, line in ran.items()}
    step = {name: next(str(k) for k, w in cmd.items() if w[:2] == ["harness", name])
            for name in ("run", "check-frames", "replay")}
    assert rc["wait"] == 0 and set(rc) >= {str(k) for k, ln in ran.items() if not ln.rstrip().endswith("&")}, said
    for k, line in ran.items():                        # every command exits 0 (check-frames: below)
        if str(k) in rc and str(k) != step["check-frames"]:
            assert rc[str(k)] == 0, f"{line}: exit {rc[str(k)]}\n{said}"
    out = work / _opt(cmd[int(step["run"])], "--out")
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["driver"] == "hil" and s["lost_steps"] == 0, s
    assert s["driver_info"]["schedule"] == "kernel broadcast manager", s["driver_info"]
    rep = json.loads(subprocess.run([PY, "-m", "harness", *cmd[int(step["check-frames"])][1:], "--json"], cwd=work,
                                    env=_env(), capture_output=True, text=True).stdout)
    _frames_carry_the_trace(rep)
    if INSIDE:
        _phase_lock_under_emulation(rep, rc[step["check-frames"]])
    else:
        assert rc[step["check-frames"]] == 0 and rep["violations"] == [], rep["violations"]
    # candump saw the replay: the log's command frames, identifier by identifier
    dump = next(Path(w[w.index(">") + 1]) for w in cmd.values() if w[0] == "candump")
    replay = cmd[int(step["replay"])]
    ids = tuple(int(x, 16) for x in _opt(replay, "--ids").split(","))
    want = _streams(work / replay[2], ids)
    assert all(want.values()) and _streams(work / dump, ids) == want
    # the node's report, written when the kill stopped it: it took the mission's commands
    # (two a period, a few refused as repeats where the loop ran late), none malformed
    node = json.loads((work / _opt(next(w for w in cmd.values() if w[:2] == ["harness", "motor-node"]),
                                   "--report")).read_text())
    assert node["accepted"] >= s["steps"] and node["rejected"]["crc"] == node["rejected"]["dlc"] == 0, node


@slow
def test_faults_guide_and_readme_block(tmp_path):
    """docs/guide-faults.md's block from an empty folder, as typed: three faults, the
    table, check-frames on the faulted side (exit 1: its gap is a violation), the
    whole shipped plan (exit 0: every verdict as expected); the README's "Inject CAN
    faults" command is that last one."""
    (block,) = guide_blocks(DOCS / "guide-faults.md")
    lines = command_lines(block)
    (readme,) = readme_blocks("### Inject CAN faults, one verdict each")
    assert [words(ln) for ln in command_lines(readme)] == [words(lines[-1])]
    want = {"check-frames": 1}
    for line in lines:
        w = words(line)
        if w[0] == "cat":
            text = (tmp_path / w[1]).read_text()
            assert text.startswith("| fault |") and text.count("| pass |") == 3, text
            continue
        done = harness(w, tmp_path, timeout=900)
        assert done.returncode == want.get(w[1], 0), f"{line}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        if w[1] == "check-frames":
            assert "outside the cycle-time window" in done.stdout
    rep = json.loads((tmp_path / "results" / "faults" / "bench" / "faults.json").read_text())
    assert rep["failed"] == 0 and rep["passed"] == len(rep["faults"]) >= 26, rep
    assert (tmp_path / "results" / "faults" / "bench" / "faults.md").read_text().count("| pass |") == rep["passed"]
    for v in rep["faults"]:
        assert (tmp_path / "results" / "faults" / "bench" / v["name"] / "node.can.log").is_file()


# -- falsification ---------------------------------------------------------------------------------

def scaled_falsify(argv: list[str]) -> list[str]:
    """A ``harness falsify`` command scaled down: ``--budget 20`` (the first batch then
    holds every run: the same draws as ``--random``'s), 2 workers, 2 shrinking re-runs,
    ``--quiet``."""
    a = _drop(_drop(_drop(argv, "--budget"), "--workers"), "--shrink-runs")
    return a + ["--budget", "20", "--workers", "2", "--shrink-runs", "2", "--quiet"]


def _run_falsify_block(lines: list[str], work: Path) -> None:
    """Each line from ``work``: a search writes the folder guide-falsify.md lists and
    prints its falsify.md; ``harness run`` of a shrunk failure fails again (exit 1)."""
    for line in lines:
        argv = words(line)
        if argv[:2] == ["harness", "run"]:
            done = harness(argv, work)
            assert done.returncode == 1, f"{line}: a shrunk failure must fail again\n{done.stdout[-2000:]}"
            continue
        assert argv[:2] == ["harness", "falsify"], f"not a falsify or run command; the test runs no other: {line}"
        a = scaled_falsify(argv)
        done = harness(a, work)
        _ok(done, a)
        out = work / (_opt(a, "--out") or f"results/falsify/{argv[2]}{'-random' if '--random' in a else ''}")
        rep = json.loads((out / "falsify.json").read_text())
        assert rep["runs"] == 20 and rep["search"] == ("random" if "--random" in a else "cross-entropy"), rep
        assert (out / "falsify.md").read_text() == done.stdout and (out / "progress.png").is_file()
        rows = list(csv.DictReader(open(out / "runs.csv", newline="")))
        assert len(rows) == rep["draws"] and json.loads((out / "search.json").read_text())["budget"] == 20
        for f in rep["failures"]:                      # paths as the command was given them: from work
            assert (work / f["scenario"]).is_file()
        for c in rep["clusters"]:
            assert (work / c["shrunk"]["file"]).is_file()


@slow
def test_falsify_guide_commands(tmp_path):
    """docs/guide-falsify.md's block, scaled down, top to bottom in one folder: the
    search finds a failure in its 20 runs (seed 0 does) and its shrunk scenario fails
    again under harness run."""
    (block,) = guide_blocks(DOCS / "guide-falsify.md")
    lines = command_lines(block)
    assert any(words(ln)[:2] == ["harness", "run"] for ln in lines)
    _run_falsify_block(lines, _checkout_dir(tmp_path))


@slow
def test_readme_falsify_block(tmp_path):
    """The README's "Search for failures" block, scaled down as the guide's."""
    (block,) = readme_blocks("### Search for failures")
    lines = command_lines(block)
    assert lines and all(words(ln)[:2] == ["harness", "falsify"] for ln in lines)
    _run_falsify_block(lines, _checkout_dir(tmp_path))
