"""Campaigns: strict families, draws as a pure function of (family, seed, index),
the same outcomes on any worker count and on Ray, resume after Ctrl-C, failures
that `harness run` reproduces, runs that raise or kill their worker, compare, and
the statistics against closed forms.

Over 500 lines on purpose: the campaign folder's contract (draws, resume, workers,
Ray, failures) is one capability, tested in one place."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.campaign import Campaign, Spec, draw_scenario, load_family, resolve_family
from harness.campaign.stats import upper_bound, wilson
from harness.cli import main
from harness.config import ConfigError
from tests.helpers import assert_figure

REPO = Path(__file__).resolve().parents[1]
FAMILIES = REPO / "configs" / "campaigns"
VARIES = {"wall_time_s", "tick_ms", "harness_ms", "attempts"}     # the only columns that may differ between two executions


def _rows(folder: Path) -> dict[int, dict]:
    with open(folder / "runs.csv", newline="") as fh:
        return {int(r["index"]): {k: v for k, v in r.items() if k not in VARIES} for r in csv.DictReader(fh)}


def _campaign(tmp, family="clutter", n=60, workers=2, backend="local", driver=None, seed=0, sensors=None,
              control=()):
    camp = Campaign(Spec(str(resolve_family(family)), seed, n, None, driver, sensors, control=control), tmp)
    return camp.run(workers, backend, quiet=True)


# -- families ----------------------------------------------------------------------
def _family(tmp_path, text: str) -> Path:
    p = tmp_path / "fam.yaml"
    p.write_text(f"name: t\nbase: {REPO / 'configs/scenarios/nominal.yaml'}\n" + text)
    return p


@pytest.mark.parametrize("text, key, why", [
    ("target: {x: 5.0, y: 0.0, colour: red}\n", "target.colour", "unknown key"),
    ("target: {x: {uniform: [7.0, 5.0]}, y: 0.0}\n", "target.x.uniform", "lo <= hi"),
    ("target: {x: {uniform: [5.0, 7.0], choice: [6.0]}, y: 0.0}\n", "target.x", "exactly one"),
    ("target: {x: 5.0, y: 0.0}\nobstacles: [{count: {choice: [1, 2.5]}}]\n", "obstacles[0].count", "whole"),
    ("target: {x: 5.0, y: 0.0}\nobstacles: [{count: 1, placement: absolute, x: 1.0}]\n", "obstacles[0].y",
     "required"),
    ("target: {x: 5.0, y: 0.0}\nobstacles: [{count: 2, gap_min: 1.0, gap_max: 0.5}]\n", "obstacles[0].gap_max",
     ">= gap_min"),
    ("target: {x: 5.0, y: 0.0, size: -0.3}\n", "target.size", "> 0"),
    ("target: {x: 5.0}\n", "target.y", "missing"),
])
def test_family_validation_names_file_key_and_reason(tmp_path, text, key, why):
    p = _family(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_family(p)
    assert e.value.path == str(p) and e.value.key == key and why in e.value.reason


def test_bad_family_exits_2_before_writing(tmp_path, capsys):
    p = _family(tmp_path, "target: {x: 5.0, y: 0.0, colour: red}\n")
    out = tmp_path / "out"
    assert main(["campaign", str(p), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "target.colour" in err
    assert not out.exists()


def test_occluders_from_the_sonar_need_the_ring_the_draws_hear_through(tmp_path, capsys):
    """paper_like's base (paper.yaml) takes each obstacle's exact model, its draws the
    ring (the family's ``sonar.model``): ``--control occluders=sonar`` is accepted and
    every drawn scenario has both. A family on exact models is refused, naming the key,
    before anything is written."""
    camp = Campaign(Spec(str(resolve_family("paper_like")), 0, 3, None, "kinematic",
                         control=("occluders=sonar",)), tmp_path / "a")
    sc = camp.base
    assert sc.control.occluders == "sonar" and sc.sensors.sonar.model == "ring"
    fam, base = load_family(resolve_family("paper_like"))
    drawn = [d.scenario for d in (draw_scenario(fam, base, 0, i) for i in range(10)) if d.scenario is not None]
    assert drawn and all(d.sensors.sonar.model == "ring" for d in drawn)
    p = tmp_path / "exact.yaml"
    p.write_text("name: exact\nextends: paper_like\nsonar: {model: exact}\n")
    out = tmp_path / "b"
    assert main(["campaign", str(p), "--control", "occluders=sonar", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "occluders" in err and "model is exact" in err
    assert not out.exists()


def test_draw_is_a_pure_function_of_family_seed_and_index():
    fam, base = load_family(resolve_family("clutter"))
    alone = draw_scenario(fam, base, 3, 17)
    for i in range(17):                                    # draws of other indices change nothing
        draw_scenario(fam, base, 3, i)
    again = draw_scenario(fam, base, 3, 17)
    assert alone == again
    assert draw_scenario(fam, base, 4, 17) != alone       # another campaign seed, another scenario


def test_family_digest_names_the_scenarios_not_the_backend():
    from dataclasses import replace

    from harness.campaign.family import family_digest

    fam, base = load_family(resolve_family("isolated"))
    on_pybullet = replace(base, driver="pybullet", sensors=replace(base.sensors, mode="geometric"))
    assert family_digest(fam, base) == family_digest(fam, on_pybullet)
    assert family_digest(fam, base) != family_digest(fam, replace(base, duration=60.0))
    assert family_digest(fam, base) != family_digest(replace(fam, duration=60.0), base)


def test_family_digest_counts_the_urdf_by_its_contents_not_its_place(tmp_path):
    """Two checkouts of the same files draw the same scenarios: ``compare`` must not
    call their family changed (the digest held the URDF's absolute path)."""
    from dataclasses import replace

    from harness.campaign.family import family_digest

    fam, base = load_family(resolve_family("isolated"))
    text = Path(base.robot.urdf).read_bytes()
    moved = tmp_path / "elsewhere" / "scout.urdf"
    moved.parent.mkdir()
    moved.write_bytes(text)
    edited = tmp_path / "scout.urdf"
    edited.write_bytes(text.replace(b"</robot>", b"<!-- another robot -->\n</robot>"))
    assert edited.read_bytes() != text
    at = lambda f: replace(base, path=str(tmp_path / "nominal.yaml"), robot=replace(base.robot, urdf=str(f)))
    assert family_digest(fam, at(moved)) == family_digest(fam, base)
    assert family_digest(fam, at(edited)) != family_digest(fam, base)


def _gaps(sc):
    c = sc.obstacles
    return [math.hypot(a.x - b.x, a.y - b.y) - a.radius - b.radius for i, a in enumerate(c) for b in c[i + 1:]]


def test_shipped_families_hold_their_spacing_promises():
    d_plus = load_family(FAMILIES / "isolated.yaml")[1].control.d_plus
    width = 2 * load_family(FAMILIES / "isolated.yaml")[1].robot.body_radius
    for name, check in (("isolated", lambda g: min(g, default=math.inf) > 2 * d_plus),
                        ("paper_like", lambda g: len(g) == 1 and g[0] > 2 * d_plus),
                        ("clutter", lambda g: min(g) < 2 * d_plus and min(g) >= width + 0.2 - 1e-9)):
        fam, base = load_family(FAMILIES / f"{name}.yaml")
        kept = [d.scenario for d in (draw_scenario(fam, base, 0, i) for i in range(150)) if d.scenario]
        assert len(kept) >= 30, name
        assert all(check(_gaps(sc)) for sc in kept), name
        if name == "clutter":     # every obstacle has a neighbour within 2 d+
            for sc in kept:
                for a in sc.obstacles:
                    assert min(math.hypot(a.x - b.x, a.y - b.y) - a.radius - b.radius
                               for b in sc.obstacles if b is not a) < 2 * d_plus


# -- running -------------------------------------------------------------------------
@pytest.mark.slow
def test_outcomes_do_not_depend_on_the_worker_count(tmp_path):
    s1 = _campaign(tmp_path / "w1", workers=1)
    s2 = _campaign(tmp_path / "w2", workers=2)
    a, b = _rows(tmp_path / "w1"), _rows(tmp_path / "w2")
    assert a == b and len(a) == 60
    assert s1["counts"] == s2["counts"]
    assert s1["counts"]["success"] > 0 and s1["counts"]["success"] < s1["rated_runs"]   # a mixed sample


@pytest.mark.pybullet
@pytest.mark.slow
def test_pybullet_workers_reuse_their_client_without_changing_outcomes(tmp_path):
    """Each worker resets one PyBullet connection between scenarios: with one worker
    every scenario follows another, with two the order differs; the rows must not."""
    _campaign(tmp_path / "w1", family="isolated", n=8, workers=1, driver="pybullet", sensors="geometric")
    _campaign(tmp_path / "w2", family="isolated", n=8, workers=2, driver="pybullet", sensors="geometric")
    a, b = _rows(tmp_path / "w1"), _rows(tmp_path / "w2")
    assert a == b and sum(r["outcome"] != "rejected" for r in a.values()) >= 3
    _check_timing(tmp_path / "w2", simulator=True)


def _check_timing(folder: Path, simulator: bool) -> None:
    """Each run's tick and harness time against the run's own wall time, the empty
    cells of rejected draws, and the summary's timing recomputed from runs.csv."""
    with open(folder / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    ran = [r for r in rows if r["outcome"] not in ("rejected", "error")]
    assert ran and all(r["tick_ms"] == r["harness_ms"] == "" for r in rows if r["outcome"] == "rejected")
    for r in ran:
        tick, steps, wall = (float(r[k]) for k in ("tick_ms", "steps", "wall_time_s"))
        assert 0 < tick * steps / 1e3 <= wall                     # the loop runs inside the run
        if simulator:              # PyBullet's calls (physics at least) are not the harness's
            assert 0 < float(r["harness_ms"]) < tick
        else:                      # the kinematic plant runs inside the loop: no split to make
            assert r["harness_ms"] == ""
    t = json.loads((folder / "summary.json").read_text())["timing"]
    assert t["runs"] == len(ran)
    if not simulator:
        assert "harness_share" not in t
        return
    tick = [float(r["tick_ms"]) for r in ran]
    own = [float(r["harness_ms"]) for r in ran]
    steps = [int(r["steps"]) for r in ran]
    assert t["harness_share"] == pytest.approx(sum(h * n for h, n in zip(own, steps))
                                               / sum(k * n for k, n in zip(tick, steps)), abs=1e-4)
    share = sorted(h / k for h, k in zip(own, tick))
    assert t["harness_share_per_run"]["min"] == pytest.approx(share[0], abs=1e-4)
    assert t["harness_share_per_run"]["max"] == pytest.approx(share[-1], abs=1e-4)


@pytest.mark.pybullet
@pytest.mark.slow
def test_workers_replaced_after_their_quota_give_the_same_outcomes(tmp_path, monkeypatch):
    """A worker process is replaced after WORKER_MAX_RUNS runs (PyBullet's mesh cache
    grows for the life of a process): with a quota of 3, one worker's 8 scenarios run
    in fresh processes, and the rows are those of one long-lived worker."""
    from harness.campaign import runner

    _campaign(tmp_path / "kept", family="isolated", n=8, workers=1, driver="pybullet", sensors="geometric")
    started = []
    real = runner._Worker.__init__

    def counting(self, ctx):
        started.append(1)
        real(self, ctx)

    monkeypatch.setattr(runner._Worker, "__init__", counting)
    monkeypatch.setattr(runner, "WORKER_MAX_RUNS", 3)
    _campaign(tmp_path / "fresh", family="isolated", n=8, workers=1, driver="pybullet", sensors="geometric")
    a, b = _rows(tmp_path / "kept"), _rows(tmp_path / "fresh")
    ran = sum(r["outcome"] != "rejected" for r in a.values())
    assert a == b and ran >= 4
    assert len(started) == math.ceil(ran / 3), (len(started), ran)


def test_a_campaign_refuses_wall_clock_backends(tmp_path, capsys):
    for driver in ("hil", "robot"):
        assert main(["campaign", "isolated", "--driver", driver, "--out", str(tmp_path / driver), "--quiet"]) == 2
        assert "simulated backends only" in capsys.readouterr().err
        assert not (tmp_path / driver).exists()


@pytest.mark.slow
def test_ray_backend_gives_the_local_outcomes_scenario_by_scenario(tmp_path):
    if os.environ.get("HARNESS_CI") != "1":
        pytest.importorskip("ray", reason="Ray is the [cluster] extra: pip install '.[cluster]'")
    _campaign(tmp_path / "local", n=16)
    s = _campaign(tmp_path / "ray", n=16, backend="ray")
    assert _rows(tmp_path / "local") == _rows(tmp_path / "ray")
    assert s["backend"] == "ray" and s["complete"]


@pytest.mark.slow
def test_failure_scenario_reproduces_through_harness_run(tmp_path, capsys):
    _campaign(tmp_path / "c")
    rows = _rows(tmp_path / "c")
    failed = [r for r in rows.values() if r["outcome"] not in ("success", "rejected")]
    assert failed
    r = failed[0]
    stem = tmp_path / "c" / "scenarios" / f"{int(r['index']):05d}"
    out = tmp_path / "again"
    assert main(["run", str(stem.with_suffix(".yaml")), "--out", str(out), "--quiet", "--no-plots"]) == 1
    assert (out / "trace.csv").read_text() == (stem.parent / f"{stem.name}.trace.csv").read_text()
    s = json.loads((out / "summary.json").read_text())
    from harness.campaign import outcome
    assert outcome(s) == r["outcome"]
    assert not (tmp_path / "c" / "scenarios" / f"{min(i for i, x in rows.items() if x['outcome'] == 'success'):05d}"
                ".yaml").exists()                     # successes keep no scenario file


@pytest.mark.pybullet
@pytest.mark.slow
def test_a_rendered_campaign_records_its_shadow_pass_and_holds_resumes_to_it(tmp_path, capsys):
    """The EGL renderer's shadow pass changes the images, so the outcomes can change:
    the campaign records what it asked for and what its runs did, refuses to resume
    with another, and a failure's reproduce line carries it (the same trace again)."""
    import drivers
    from harness.scenario import load_scenario

    probe = drivers.create("pybullet", load_scenario(REPO / "configs/scenarios/nominal.yaml"), sensors="rendered")
    probe.configure()
    egl, reason = probe.renderer.name == "egl", probe.renderer.reason
    probe.close()
    if not egl:
        pytest.skip(f"the EGL renderer does not load here: {reason}")
    fam = tmp_path / "short.yaml"          # isolated, 1.5 s a run: not converged, so a failure file
    fam.write_text((REPO / "configs/campaigns/isolated.yaml").read_text().replace(
        "base: ../scenarios/nominal.yaml", f"base: {REPO / 'configs/scenarios/nominal.yaml'}") + "duration: 1.5\n")
    args = ["campaign", str(fam), "--in-scope", "1", "--driver", "pybullet", "--sensors", "rendered",
            "--workers", "1", "--quiet"]
    on = tmp_path / "on"
    assert main(args + ["--shadow-pass", "on", "--out", str(on)]) == 0
    s = json.loads((on / "summary.json").read_text())
    assert s["shadow_pass"] == "on" and s["shadow_pass_this_invocation"] == {"on": 1}
    [f] = (on / "scenarios").glob("*.yaml")
    [line] = [x for x in f.read_text().splitlines() if x.startswith("# reproduce:")]
    assert line == f"# reproduce: harness run {f} --shadow-pass on"
    again = tmp_path / "again"
    assert main(["run", str(f), "--shadow-pass", "on", "--out", str(again), "--quiet", "--no-plots",
                 "--no-video"]) == 1
    assert (again / "trace.csv").read_text() == (on / "scenarios" / f"{f.stem}.trace.csv").read_text()
    capsys.readouterr()
    before = (on / "runs.csv").read_text()
    assert main(args + ["--shadow-pass", "off", "--out", str(on)]) == 2
    assert "shadow_pass 'on' there, 'off' here" in capsys.readouterr().err
    assert (on / "runs.csv").read_text() == before
    auto = tmp_path / "auto"               # the default: off where it can be switched (tests/test_shadow_pass.py)
    assert main(args + ["--out", str(auto)]) == 0
    s = json.loads((auto / "summary.json").read_text())
    assert s["shadow_pass"] == "auto" and s["shadow_pass_this_invocation"] == {"off": 1}
    [f] = (auto / "scenarios").glob("*.yaml")
    assert f"# reproduce: harness run {f}\n" in f.read_text()
    assert main(["campaign", "compare", str(on), str(auto)]) == 0
    assert "note: the EGL shadow pass asked for differs: 'on' in A, 'auto' in B" in capsys.readouterr().out
    assert main(args + ["--shadow-pass", "sometimes", "--out", str(tmp_path / "bad")]) == 2
    assert "--shadow-pass: must be one of auto, on, off, got 'sometimes'" in capsys.readouterr().err
    assert main(["campaign", "isolated", "--n", "2", "--driver", "kinematic", "--shadow-pass", "off",
                 "--out", str(tmp_path / "kin"), "--quiet"]) == 2
    assert "--shadow-pass: applies to a rendered camera's EGL renderer only" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists() and not (tmp_path / "kin").exists()


@pytest.mark.slow
def test_a_run_that_raises_is_recorded_not_fatal(tmp_path):
    s = _campaign(tmp_path, family="isolated", n=12, driver="tests.fake_drivers:RaisingDriver")
    rows = _rows(tmp_path)
    ran = {i: r for i, r in rows.items() if r["outcome"] != "rejected"}
    errors = {i for i, r in ran.items() if r["outcome"] == "error"}
    assert errors == {i for i in ran if i % 4 == 0} and errors
    assert all(ran[i]["outcome"] != "error" for i in ran if i % 4)
    for i in errors:
        assert "RuntimeError: simulated bug in a backend" in ran[i]["reason"]
        tb = (tmp_path / "scenarios" / f"{i:05d}.error.txt").read_text()
        assert "Traceback" in tb and "_advance" in tb
    assert s["counts"]["error"] == len(errors)
    with open(tmp_path / "runs.csv", newline="") as fh:
        timed = {int(r["index"]): (r["tick_ms"], r["harness_ms"]) for r in csv.DictReader(fh)}
    assert all(timed[i] == ("", "") for i in errors)          # a run that raised has no tick to time


def _ran_with(tmp_path: Path, driver: str) -> tuple[dict[int, dict], set[int]]:
    """An ``isolated`` campaign of 30 draws on a fake driver of tests/fake_drivers.py
    that misbehaves in scenario index 3 (mod 7): the in-scope rows, whole, and the
    indices it misbehaved in."""
    _campaign(tmp_path, family="isolated", n=30, driver=f"tests.fake_drivers:{driver}")
    with open(tmp_path / "runs.csv", newline="") as fh:
        ran = {int(r["index"]): r for r in csv.DictReader(fh) if r["outcome"] != "rejected"}
    return ran, {i for i in ran if i % 7 == 3}


@pytest.mark.slow
def test_a_worker_that_dies_is_replaced_and_its_scenario_retried_once(tmp_path):
    ran, died = _ran_with(tmp_path, "DyingDriver")
    assert died, "the sample must hold a scenario that kills its worker"
    for i in died:
        assert ran[i]["outcome"] == "error" and ran[i]["attempts"] == "2"
        assert "the worker died (exit code 7)" in ran[i]["reason"]
    others = [r for i, r in ran.items() if i not in died]     # ran once, to a controller outcome
    assert others and all(r["outcome"] not in ("error", "rejected") and r["attempts"] == "1" for r in others)
    assert sum(r["outcome"] == "success" for r in others) >= len(others) - 2
    assert not any(r["outcome"] == "collision" for r in others)


@pytest.mark.slow
def test_a_run_a_driver_error_cuts_short_is_an_error_not_a_control_failure(tmp_path):
    """A driver error ends the run early, with the periods that ran kept: the
    campaign records it as ``error`` naming the driver's message (it says nothing of
    the controller), and the other scenarios run on in the same worker."""
    ran, failed = _ran_with(tmp_path, "FailingDriver")
    assert failed, "the sample must hold a scenario whose driver fails"
    for i in failed:
        assert ran[i]["outcome"] == "error" and ran[i]["attempts"] == "1", ran[i]
        assert ran[i]["reason"] == ("driver error after 2 periods: DriverOperationError: fake: the connection "
                                    "to the world was lost"), ran[i]["reason"]
        assert (tmp_path / "scenarios" / f"{i:05d}.error.txt").exists()
    others = [r for i, r in ran.items() if i not in failed]
    assert others and all(r["outcome"] not in ("error", "rejected") for r in others)


def _stopped_midway(out: Path, sig: int, code: int, runs_first: int) -> list[str]:
    """Start the campaign, wait for its rejected rows and ``runs_first`` runs, stop it."""
    cmd = [sys.executable, "-m", "harness.cli", "campaign", "clutter", "--n", "70", "--workers", "1",
           "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        runs = out / "runs.csv"
        text = runs.read_text() if runs.exists() else ""
        if text.count("rejected") >= 40 and text.count("\n") - text.count("rejected") - 1 >= runs_first:
            break
        time.sleep(0.005)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "resumes" in err and "Traceback" not in err
    return cmd


def test_a_stop_signal_waits_until_a_worker_has_started():
    """SIGTERM during a worker's start is held until the start is complete (cut short,
    the child died printing an EOFError, seen in CI); SIGINT is ignored meanwhile, so
    that the child inherits 'ignored' through exec."""
    from harness.campaign.runner import _start_quietly

    class Stop(Exception):
        pass

    def on_term(sig, frame):
        raise Stop

    steps = []

    class Proc:
        def start(self):
            steps.append(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)
            os.kill(os.getpid(), signal.SIGTERM)            # arrives mid-start
            time.sleep(0.01)
            steps.append("started")

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        with pytest.raises(Stop):
            _start_quietly(Proc())
    finally:
        signal.signal(signal.SIGTERM, old)
    assert steps == [True, "started"]
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN


@pytest.mark.slow
def test_sigterm_stops_a_campaign_like_ctrl_c(tmp_path):
    # stopped as the first worker starts (the rejected rows come first): no traceback from its start
    _stopped_midway(tmp_path, signal.SIGTERM, 143, runs_first=0)
    assert json.loads((tmp_path / "summary.json").read_text())["complete"] is False
    assert 40 <= len(_rows(tmp_path)) < 70


@pytest.mark.slow
def test_ctrl_c_keeps_finished_runs_and_the_same_command_resumes(tmp_path):
    out = tmp_path / "c"
    cmd = _stopped_midway(out, signal.SIGINT, 130, runs_first=3)
    first = _rows(out)
    assert 40 <= len(first) < 70
    assert json.loads((out / "summary.json").read_text())["complete"] is False
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    with open(out / "runs.csv", newline="") as fh:
        indices = [int(r["index"]) for r in csv.DictReader(fh)]
    assert sorted(indices) == list(range(70))                         # each index once: none redone, none lost
    final = _rows(out)
    assert all(final[i] == r for i, r in first.items())
    _campaign(tmp_path / "straight", n=70, workers=2)
    assert final == _rows(tmp_path / "straight")                       # as if never interrupted
    assert json.loads((out / "summary.json").read_text())["complete"] is True


def test_a_folder_of_another_campaign_is_refused(tmp_path, capsys):
    _campaign(tmp_path, n=4)
    before = (tmp_path / "runs.csv").read_text()
    assert main(["campaign", "clutter", "--n", "4", "--seed", "1", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "another campaign" in err and "seed 0 there, 1 here" in err
    assert (tmp_path / "runs.csv").read_text() == before


@pytest.mark.slow
def test_compare_lists_changes_and_fails_on_a_new_collision(tmp_path, capsys):
    _campaign(tmp_path / "a")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    rows = list(csv.DictReader(open(tmp_path / "b" / "runs.csv", newline="")))
    hit = next(r for r in rows if r["outcome"] == "success")
    hit["outcome"] = "collision"                      # B: one success became a collision
    # B written as runs.csv was before its timing and robustness columns: a campaign of
    # before a change compares
    before = [k for k in rows[0] if k not in ("tick_ms", "harness_ms", "robustness", "rho_clearance",
                                              "rho_convergence", "rho_visibility")]
    with open(tmp_path / "b" / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, before, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    assert main(["campaign", "compare", str(tmp_path / "a"), str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main(["campaign", "compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    out = capsys.readouterr().out
    assert f"#{hit['index']}" in out and "REGRESSION" in out and "1 of" in out
    _campaign(tmp_path / "c", n=4, seed=5)
    assert main(["campaign", "compare", str(tmp_path / "a"), str(tmp_path / "c")]) == 2


@pytest.mark.slow
def test_summary_splits_and_plots(tmp_path):
    # the paper's occlusion avoidance alone: failures to draw (the shipped `both` fails
    # none of these 40 draws, and a gallery of no failures is not drawn)
    s = _campaign(tmp_path, n=40, control=("occlusion=avoid",))
    assert s["drawn"] == 40 and s["in_scope"] + s["counts"]["rejected"] == 40
    n = s["rated_runs"]
    assert sum(g["runs"] for g in s["by_obstacle_count"].values()) == n
    assert s["by_spacing"]["below_2dplus"]["runs"] == n                # clutter: every layout below 2 d+
    rows = _rows(tmp_path).values()                # the counts, from runs.csv itself
    assert s["success"]["k"] == sum(r["outcome"] == "success" for r in rows)
    assert s["success"]["n"] == sum(r["outcome"] not in ("rejected", "error") for r in rows) == n
    assert s["collisions"]["k"] == sum(r["outcome"] == "collision" for r in rows)
    for k, g in s["by_obstacle_count"].items():
        assert g["runs"] == sum(r["obstacles"] == k and r["outcome"] != "rejected" for r in rows)
    _check_timing(tmp_path, simulator=False)
    for name in ("success_rate.png", "clearance.png", "failures.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert_figure(tmp_path / "plots" / name)


# -- statistics against closed forms ---------------------------------------------------
def test_wilson_interval_matches_its_closed_form():
    # 16 of 16: the lower bound is n / (n + z²)
    z = 1.959963984540054
    assert wilson(16, 16)[0] == pytest.approx(16 / (16 + z * z), abs=1e-12)
    # 0 of 20: the upper bound is z² / (n + z²)
    assert wilson(0, 20)[1] == pytest.approx(z * z / (20 + z * z), abs=1e-12)


def test_upper_bound_is_the_exact_clopper_pearson_bound():
    for n in (16, 205, 1000):
        assert upper_bound(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)     # (1 − p)^n = 0.05
    for k, n in ((12, 205), (3, 40)):
        p = upper_bound(k, n)
        cdf = sum(math.comb(n, i) * p ** i * (1 - p) ** (n - i) for i in range(k + 1))
        assert cdf == pytest.approx(0.05, abs=1e-9)


@pytest.mark.slow
def test_a_line_cut_by_a_crash_is_redone_on_resume(tmp_path):
    _campaign(tmp_path / "c", n=30)
    runs = tmp_path / "c" / "runs.csv"
    whole = _rows(tmp_path / "c")
    data = runs.read_bytes()
    runs.write_bytes(data[:-12])                       # the last row half written
    _campaign(tmp_path / "c", n=30)
    with open(runs, newline="") as fh:
        rows = list(csv.reader(fh))
    assert all(len(r) == len(rows[0]) for r in rows)   # no row glued onto the fragment
    assert sorted(int(r[0]) for r in rows[1:]) == list(range(30))
    assert _rows(tmp_path / "c") == whole


@pytest.mark.slow
def test_a_worker_that_dies_once_is_retried_and_its_run_kept(tmp_path, monkeypatch):
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("HARNESS_TEST_MARKERS", str(markers))
    _campaign(tmp_path / "c", family="isolated", n=30, driver="tests.fake_drivers:DiesOnceDriver")
    with open(tmp_path / "c" / "runs.csv", newline="") as fh:
        ran = {int(r["index"]): r for r in csv.DictReader(fh) if r["outcome"] != "rejected"}
    died = {i for i in ran if i % 7 == 3}
    assert died and {int(m.name) for m in markers.iterdir()} == died
    assert all(ran[i]["outcome"] == "success" and ran[i]["attempts"] == "2" for i in died)
    assert all(r["attempts"] == "1" for i, r in ran.items() if i not in died)


@pytest.mark.slow
def test_a_run_past_its_timeout_is_killed_retried_then_recorded(tmp_path):
    camp = Campaign(Spec(str(resolve_family("isolated")), 0, 12, None, "tests.fake_drivers:HangingDriver"),
                    tmp_path)
    camp.run(2, quiet=True, timeout_s=2.0)
    ran = {i: r for i, r in _rows(tmp_path).items() if r["outcome"] != "rejected"}
    hung = {i for i in ran if i % 5 == 1}
    assert hung
    for i in hung:
        assert ran[i]["outcome"] == "error" and "still running after 2 s" in ran[i]["reason"]
    # the others ran to their end (their outcome is the controller's: success or a failure class)
    assert all(ran[i]["outcome"] not in ("error", "rejected") for i in ran if i not in hung)


def test_a_folder_whose_runs_came_from_other_code_is_refused(tmp_path, monkeypatch, capsys):
    import harness.campaign.campaign as C

    _campaign(tmp_path, n=4)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    monkeypatch.setattr(C, "code_digest", lambda: "0" * 16)
    assert main(["campaign", "clutter", "--n", "4", "--out", str(tmp_path), "--quiet"]) == 2
    assert "the code changed" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_two_campaigns_cannot_share_a_folder(tmp_path):
    from harness.campaign.campaign import CampaignError, _lock

    tmp_path.mkdir(exist_ok=True)
    held = _lock(tmp_path)
    try:
        with pytest.raises(CampaignError, match="another campaign is running"):
            _campaign(tmp_path, n=4)
    finally:
        held.close()
    assert not (tmp_path / "runs.csv").exists()


@pytest.mark.parametrize("damage, where", [
    ("campaign.json", "not a readable campaign.json"),
    ("runs.csv", "line 3"),
    ("runs.csv header", "line 1: not a runs.csv of this version"),
])
def test_a_damaged_folder_exits_2_and_is_left_as_it_was(tmp_path, capsys, damage, where):
    _campaign(tmp_path, n=6)
    p = tmp_path / damage.split()[0]
    lines = p.read_text().splitlines(keepends=True)
    if damage == "campaign.json":
        p.write_text("{not json")
    elif damage == "runs.csv":
        lines[2] = lines[2].replace(",", ";", 3)          # a row with too few fields
        p.write_text("".join(lines))
    else:
        lines[0] = lines[0].replace(",harness_ms", "")     # neither this version's header nor the one before
        p.write_text("".join(lines))
    before = {q.name: q.read_bytes() for q in tmp_path.iterdir() if q.is_file()}
    assert main(["campaign", "clutter", "--n", "6", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert where in err and str(p) in err and "Traceback" not in err
    assert {q.name: q.read_bytes() for q in tmp_path.iterdir() if q.is_file()} == before


def test_ray_backend_without_ray_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)        # import ray raises ImportError
    out = tmp_path / "c"
    assert main(["campaign", "isolated", "--n", "10", "--backend", "ray", "--out", str(out), "--quiet"]) == 2
    assert "pip install '.[cluster]'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_control_overrides_run_the_same_scenarios_with_another_controller(tmp_path, capsys):
    """``--control clutter=paper``: the same drawn scenarios (comparable scenario by
    scenario), run by the paper's law alone; the folder remembers its controller
    (resuming with another is refused), the failure files carry it, and a bad key or
    value exits 2 before anything is written."""
    a, b = tmp_path / "barrier", tmp_path / "paper"
    args = ["campaign", "clutter", "--n", "24", "--driver", "kinematic", "--quiet"]
    assert main(args + ["--out", str(a)]) in (0, 1)
    assert main(args + ["--control", "clutter=paper", "--out", str(b)]) in (0, 1)
    ma, mb = (json.loads((f / "campaign.json").read_text()) for f in (a, b))
    assert ma["family_digest"] == mb["family_digest"] and mb["control"] == {"clutter": "paper"} and ma["control"] == {}
    ra, rb = _rows(a), _rows(b)
    assert {i: r["scenario_seed"] for i, r in ra.items()} == {i: r["scenario_seed"] for i, r in rb.items()}
    for f in (b / "scenarios").glob("*.yaml"):
        assert "clutter: paper" in f.read_text()
    capsys.readouterr()
    assert main(["campaign", "compare", str(a), str(b)]) in (0, 1)
    before = (b / "runs.csv").read_text()
    assert main(args + ["--out", str(b)]) == 2                   # resuming with another controller
    assert "control" in capsys.readouterr().err and (b / "runs.csv").read_text() == before
    for bad, why in (("clutter=wall", "must be one of"), ("gain=3", "unknown key"), ("clutter", "KEY=VALUE")):
        assert main(args + ["--control", bad, "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err
        assert "--control" in err and why in err and "Traceback" not in err, err
        assert not (tmp_path / "bad").exists()


def test_blocked_is_its_own_outcome():
    from harness.campaign.runner import outcome
    base = {"success": False, "collision": False, "occluded_steps": 0, "out_of_view_steps": 0, "lost_steps": 0,
            "stopped_by": "blocked"}
    assert outcome(base) == "blocked"
    assert outcome({**base, "collision": True}) == "collision"
    assert outcome({**base, "stopped_by": "duration"}) == "not_converged"
