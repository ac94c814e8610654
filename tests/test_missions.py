"""The shipped missions end to end through the CLI, and the run contract."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import yaml

from harness.cli import main
from harness.run import TRACE_COLUMNS, run_scenario
from harness.scenario import SCENARIO_DIR, SensorsCfg, load_scenario
from tests.helpers import assert_figure

SUMMARY_KEYS = {"scenario", "driver", "success", "collision", "min_clearance_m", "occluded_steps",
                "out_of_view_steps", "final_feature_error_px", "steps", "sim_time_s", "wall_time_s",
                "realtime_factor", "mu_oa_max", "mu_ob_max", "episodes", "camera", "robot", "control",
                "s_star", "z_star"}


def _run_cli(name, tmp_path, capsys):
    out = tmp_path / name
    rc = main(["run", name, "--out", str(out), "--quiet"])
    summary = json.loads((out / "summary.json").read_text())
    return rc, summary, out


def _safe(s):
    assert s["success"] and not s["collision"]
    assert s["occluded_steps"] == 0 and s["out_of_view_steps"] == 0 and s["lost_steps"] == 0
    assert s["final_feature_error_px"] <= 1.5
    assert s["numerical_faults"] == 0


def test_paper_mission_contract_and_phases(tmp_path, capsys):
    rc, s, out = _run_cli("paper", tmp_path, capsys)
    assert rc == 0
    assert SUMMARY_KEYS <= s.keys()
    _safe(s)
    assert set(s["camera"]) == {"fx", "fy", "cx", "cy", "width", "height"}
    assert set(s["robot"]) == {"Dx", "a", "b", "wheel_radius", "wheel_separation"}
    # every controller.yaml key the run ran with, the barrier's and the compensations' included
    shipped = yaml.safe_load((SCENARIO_DIR.parent / "controller.yaml").read_text())
    assert s["control"] == shipped
    assert len(s["s_star"]) == 8 and len(s["z_star"]) == 4
    ob = [e for e in s["episodes"] if e["controller"] == "ob"]
    # phase 1: the first obstacle raises μ_ob to 1 and is bypassed with μ_oa = 0 throughout
    assert ob[0]["obstacle"] == 0 and ob[0]["mu_peak"] == 1.0 and ob[0]["mu_oa_peak"] == 0.0
    assert ob[0]["t_end"] < ob[1]["t_start"]          # μ_ob vanishes, visual servoing alone again
    # the second obstacle is met later and bypassed the same way (the search found no
    # placement where μ_oa also reaches 1 there: docs/reference.md, "The paper mission")
    later = [e for e in ob if e["obstacle"] == 1]
    assert later and max(e["mu_peak"] for e in later) == 1.0
    assert s["mu_oa_max"] > 0.0                          # an occlusion risk at the start
    with open(out / "trace.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == TRACE_COLUMNS
    assert len(rows) - 1 == s["steps"]
    for name in ("trajectory.png", "mu_distances.png", "controls.png"):
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert_figure(out / "plots" / name)


def test_obstacle_only(tmp_path, capsys):
    rc, s, _ = _run_cli("obstacle_only", tmp_path, capsys)
    assert rc == 0
    _safe(s)
    assert s["mu_ob_max"] == 1.0 and s["mu_oa_max"] == 0.0


def test_occlusion_only(tmp_path, capsys):
    rc, s, _ = _run_cli("occlusion_only", tmp_path, capsys)
    assert rc == 0
    _safe(s)
    assert s["mu_oa_max"] > 0.5 and s["mu_ob_max"] == 0.0


def test_nominal(tmp_path, capsys):
    rc, s, _ = _run_cli("nominal", tmp_path, capsys)
    assert rc == 0
    _safe(s)
    assert s["episodes"] == []


def test_same_seed_same_trace(tmp_path):
    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    sc = replace(sc, sensors=SensorsCfg(mode="geometric", pixel_noise_px=0.3), seed=3)
    run_scenario(sc, None, tmp_path / "a", plots=False)
    run_scenario(sc, None, tmp_path / "b", plots=False)
    run_scenario(replace(sc, seed=4), None, tmp_path / "c", plots=False)
    a, b, c = ((tmp_path / d / "trace.csv").read_text() for d in "abc")
    assert a == b
    assert a != c

