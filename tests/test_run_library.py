"""The run as a library call: no files without an output folder, trace.csv streamed
as the run goes, plots independent of the runner, and backend-declared options."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import drivers.registry
from harness import run as R
from harness.cli import main
from harness.scenario import SCENARIO_DIR, load_scenario
from tests.fake_drivers import OptionDriver


def test_simulate_writes_nothing_and_returns_a_typed_result(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(SCENARIO_DIR / "obstacle_only.yaml")
    res = R.simulate(sc, "kinematic", trace=True)
    assert list(tmp_path.iterdir()) == []
    rows = res.trace.rows()
    assert res.success and res.summary["steps"] == len(rows) == len(res.trajectory)
    # the trajectory is the truth of each period: the trace's x, y columns
    xi, yi = R.TRACE_COLUMNS.index("x"), R.TRACE_COLUMNS.index("y")
    assert [float(r[xi]) for r in rows] == [round(v, 9) for v in res.trajectory[:, 0]]
    assert [float(r[yi]) for r in rows] == [round(v, 9) for v in res.trajectory[:, 1]]
    # the rows in memory are the rows harness run writes
    R.run_scenario(sc, "kinematic", tmp_path / "o", plots=False)
    import csv
    with open(tmp_path / "o" / "trace.csv", newline="") as fh:
        assert list(csv.reader(fh))[1:] == rows


def test_trace_streams_to_disk_while_the_run_goes(tmp_path):
    sc = load_scenario(SCENARIO_DIR / "nominal.yaml")
    run = R.build(sc, "kinematic", out=tmp_path)
    on_disk = []

    def look(obs, seen, inp, out, gt):
        tmp = list(tmp_path.glob(".trace.csv.*"))
        on_disk.append(len(tmp[0].read_text().splitlines()) - 1 if tmp else -1)

    run.observers.append(look)
    res, exc = R.execute(run)
    assert exc is None
    assert on_disk == list(range(1, res.summary["steps"] + 1))      # every finished period flushed
    assert not (tmp_path / "trace.csv").exists()                    # final name only once written
    R.write_outputs(tmp_path, run, res, plots=False)
    assert len((tmp_path / "trace.csv").read_text().splitlines()) == res.summary["steps"] + 1
    assert not list(tmp_path.glob(".trace.csv.*"))


def test_plots_do_not_import_the_runner():
    code = "import sys, harness.run_plots; assert 'harness.run' not in sys.modules, 'import cycle'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_plugin_backend_declares_its_own_flag(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(drivers.registry._extra, "fakeopt", "tests.fake_drivers:OptionDriver")
    OptionDriver.seen.clear()
    out = tmp_path / "o"
    assert main(["run", "nominal", "--driver", "fakeopt", "--fake-gain", "2.5", "--out", str(out), "--quiet",
                 "--no-plots"]) == 0
    assert OptionDriver.seen == [{"gain": 2.5}]
    assert main(["run", "nominal", "--fake-gain", "1", "--out", str(tmp_path / "k")]) == 2
    assert "--fake-gain: need --driver fakeopt" in capsys.readouterr().err
    assert not (tmp_path / "k").exists()


def test_success_is_judged_on_the_settled_error_not_one_noisy_frame(monkeypatch):
    """A robot that holds the desired pose, whose last period's measurement is off by
    3 px (one bad frame): judged on that frame alone the run would fail; judged on
    the points' mean over the last second (7 periods) it succeeds, and that settled
    error is nearer the true one. (It was campaign ``isolated`` seed 0 #37, a last
    frame 0.05 px above success_px on one host and 0.45 px below it on another: the
    jolt here has margins no host's rounding reaches.)"""
    import dataclasses

    from drivers.kinematic import KinematicDriver

    sc = load_scenario(SCENARIO_DIR / "nominal.yaml")
    # a little pixel noise and converged_px under it: the run holds the pose to the end
    sc = dataclasses.replace(sc, converged_px=0.01, sensors=dataclasses.replace(sc.sensors, pixel_noise_px=0.05))
    last_t = (sc.n_steps - 1) * sc.Ts
    real = KinematicDriver._read

    def one_bad_frame(self):
        obs = real(self)
        if obs.t >= last_t - 1e-9:
            f = obs.features
            obs = dataclasses.replace(obs, features=dataclasses.replace(f, points_px=f.points_px + [3.0, 0.0]))
        return obs

    monkeypatch.setattr(KinematicDriver, "_read", one_bad_frame)
    s = R.simulate(sc, "kinematic").summary
    assert s["stopped_by"] == "duration" and s["final_feature_error_true_px"] < 0.3
    assert s["final_feature_error_px"] > sc.success_px + 1.0           # the one frame
    assert s["settled_feature_error_px"] <= 0.5 * sc.success_px and s["success"]
    true = s["final_feature_error_true_px"]
    assert abs(s["settled_feature_error_px"] - true) < abs(s["final_feature_error_px"] - true)


def test_the_settled_error_is_the_mean_points_error_and_nan_when_a_point_went_unmeasured():
    from harness.run import Recorder

    assert Recorder(np.zeros(4), np.zeros(4), Ts=0.15).last_px.maxlen == 7       # 1.05 s
    assert Recorder(np.zeros(4), np.zeros(4), Ts=0.4).last_px.maxlen == 3        # at least 1 s
    assert Recorder(np.zeros(4), np.zeros(4), Ts=2.0).last_px.maxlen == 1        # at least one period
    rec = Recorder(np.zeros(4), np.zeros(4), Ts=0.25)              # 1 s: the last 4 periods
    assert rec.last_px.maxlen == 4
    rng = np.random.default_rng(1)
    frames = [rng.normal(0.0, 1.0, (4, 2)) for _ in range(6)]
    for px in frames:
        rec.last_px.append(px)
    m = np.mean(frames[-4:], axis=0)
    assert rec.settled_error_px() == pytest.approx(float(np.max(np.hypot(m[:, 0], m[:, 1]))), abs=1e-12)
    hidden = frames[-1].copy()
    hidden[2] = np.nan
    rec.last_px.append(hidden)
    assert math.isnan(rec.settled_error_px())              # a point unmeasured in the last period
    rec.last_px.append(frames[0])                          # measured again: point 2 over its 3 periods
    m = np.nanmean(np.stack(rec.last_px), axis=0)
    assert np.isfinite(m).all()
    assert rec.settled_error_px() == pytest.approx(float(np.max(np.hypot(m[:, 0], m[:, 1]))), abs=1e-12)


@pytest.mark.parametrize("duration, periods", [(0.9, 7), (31 * 0.15, 32), (0.2, 2)])
def test_a_run_that_does_not_converge_runs_every_period_of_its_duration(duration, periods):
    """t = 0, Ts, …, up to duration: 31 × 0.15 / 0.15 is 30.999999999999996 in floats,
    and its last period still counts; 0.2 s holds t = 0 and 0.15 only."""
    from dataclasses import replace

    sc = replace(load_scenario(SCENARIO_DIR / "paper.yaml"), duration=duration)
    assert sc.n_steps == periods
    res = R.simulate(sc, "kinematic", trace=True)
    assert not res.success and res.summary["stopped_by"] == "duration"
    ts = [float(r[0]) for r in res.trace.rows()]
    assert ts == pytest.approx([0.15 * k for k in range(periods)])
