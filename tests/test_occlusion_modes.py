"""``occlusion: avoid | accept | both`` (docs/reference.md, "Occlusions") on whole missions: the
shipped ``posts`` mission, whose occlusion cannot be avoided, fails with the paper's
``avoid`` and succeeds with ``both``; the estimate is scored against the true pixels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harness.campaign.runner import outcome
from harness.run import simulate
from harness.scenario import SCENARIO_DIR, load_scenario
from harness.trace import TRACE_COLUMNS

COL = {c: i for i, c in enumerate(TRACE_COLUMNS)}
ESTIMATION_COLS = [c for c in TRACE_COLUMNS if c.startswith(("est", "age", "u_ctl", "v_ctl", "u_true", "v_true"))
                   or c == "reanchor_px"]


def _mode(name: str, occlusion: str, **control):
    sc = load_scenario(SCENARIO_DIR / f"{name}.yaml")
    return dataclasses.replace(sc, control=dataclasses.replace(sc.control, occlusion=occlusion, **control))


def _cells(rows, col: str) -> np.ndarray:
    return np.array([float(r[COL[col]]) if r[COL[col]] != "" else np.nan for r in rows])


@pytest.mark.parametrize("driver,sensors", [
    ("kinematic", None), pytest.param("pybullet", "geometric", marks=pytest.mark.pybullet),
    pytest.param("pybullet", "rendered", marks=[pytest.mark.pybullet, pytest.mark.slow])])
def test_an_unavoidable_occlusion_fails_with_avoid_and_succeeds_with_both(driver, sensors):
    """Rendered: the four-marker board loses the markers behind a post one by one, and
    the detector's points are what the estimate starts from."""
    opts = {"sensors": sensors} if sensors else {}
    # avoid loses the target for good at t ≈ 13 s (rendered) to 24 s (kinematic): 40 s show it
    avoid = simulate(dataclasses.replace(_mode("posts", "avoid"), duration=40.0), driver, opts, trace=True)
    assert not avoid.success and outcome(avoid.summary) in ("lost", "occluded")
    # the target hidden behind the post or out of the image for good (which of the two
    # depends on the last bits of the sonar fit on the rendered backend): never wholly
    # seen again in the last 60 periods
    assert all(int(r[COL["visible"]]) < 4 for r in avoid.trace.rows()[-60:])
    both = simulate(_mode("posts", "both"), driver, opts, trace=True)
    s = both.summary
    assert both.success and both.stopped_by == "converged" and not both.collision, s
    assert s["occluded_steps"] + s["out_of_view_steps"] > 5     # it did go through the occlusion
    est = s["estimation"]
    assert est["estimated_steps"] >= 10 and est["reanchors"] >= 1
    rows = both.trace.rows()
    # the estimate against the true pixels, where a point was estimated
    worst = 0.0
    for i in range(4):
        e = _cells(rows, f"est{i}") == 1
        du = _cells(rows, f"u_ctl{i}")[e] - _cells(rows, f"u_true{i}")[e]
        dv = _cells(rows, f"v_ctl{i}")[e] - _cells(rows, f"v_true{i}")[e]
        worst = max(worst, float(np.max(np.hypot(du, dv), initial=0.0)))
        # an estimated point is one the sensors did not give: its detected pixel is empty
        assert np.all(np.isnan(_cells(rows, f"u{i}")[e]))
    assert worst == pytest.approx(est["max_error_px"], abs=1e-6)
    # measured 0.003 (kinematic), 3.0 (geometric), 2.2 px (rendered: the start is the detector's)
    assert worst < {None: 0.05, "geometric": 5.0, "rendered": 5.0}[sensors]


def test_the_estimate_too_old_stops_the_robot_as_target_lost():
    res = simulate(_mode("posts", "both", max_estimate_age_s=0.3), "kinematic", trace=True)
    assert res.stopped_by == "target_lost" and not res.success
    assert outcome(res.summary) == "lost"
    last = res.trace.rows()[-1]
    assert [float(last[COL[c]]) for c in ("v", "omega", "varpi")] == [0.0, 0.0, 0.0]
    ages = [_cells(res.trace.rows(), f"age{i}_s")[-1] for i in range(4)]
    assert 0.3 < max(ages) <= 0.3 + 0.15 + 1e-9          # stopped the first period past the age


def test_reanchoring_jumps_are_reported_in_pixels():
    """The controller in `both`, the target hidden for 1.5 s while the odometry is
    wrong by 0.3 rad/s of heading: when it is seen again, the jump it reports is the
    distance in pixels between what it estimated and the measurement."""
    from harness.control import ControlInput
    from harness.run import make_controller

    sc = _mode("nominal", "both")
    c = make_controller(sc)
    X, Y, z = c.X_star + 0.02, c.Y_star - 0.05, c.z_star * 3.0
    nan = np.full(4, np.nan)
    out = None
    for k in range(12):
        seen = k == 0 or k == 11
        out = c.step(ControlInput(0.15 * k, X if seen else nan, Y if seen else nan, z if seen else nan,
                                  0.0, 0.0, heading=0.3 * 0.15 * k))
    assert not out.estimated.any() and np.isfinite(out.reanchor_px)
    prior = c.estimator.P        # after re-anchoring: the measurement
    np.testing.assert_array_equal(prior[:, 0], X)
    # the same hidden periods with the same odometry, independently: what the estimate had reached
    from harness.control.estimation import FeatureEstimator
    twin = FeatureEstimator("rk4", sc.geometry, sc.Ts)
    twin.update(0.0, X, Y, z, 0.0, np.zeros(3))
    for k in range(1, 12):       # to period 11, where the controller saw the target again
        e = twin.update(0.15 * k, nan, nan, nan, 0.0, np.array([0.0, 0.3, 0.0]))
    jump = np.hypot(sc.camera.fy * (e.X - X), sc.camera.fx * (e.Y - Y))
    assert out.reanchor_px == pytest.approx(float(np.max(jump)), rel=1e-9)
    assert out.reanchor_px > 20.0


def test_both_is_the_paper_where_every_point_stays_seen():
    """On the shipped missions, where the paper's avoidance keeps the target in view,
    ``both`` gives the same trace as ``avoid`` (its estimation columns aside, which
    say that nothing was estimated)."""
    keep = [i for i, c in enumerate(TRACE_COLUMNS) if c not in ESTIMATION_COLS]
    for name in ("paper", "occlusion_only", "obstacle_only"):
        rows = {m: simulate(_mode(name, m), "kinematic", trace=True).trace.rows() for m in ("avoid", "both")}
        assert [[r[i] for i in keep] for r in rows["avoid"]] == [[r[i] for i in keep] for r in rows["both"]], name
        assert all(r[COL[f"est{i}"]] == "0" for r in rows["both"] for i in range(4)), name
        assert all(r[COL["est0"]] == "" for r in rows["avoid"]), name


def test_accept_never_avoids_occlusions():
    res = simulate(_mode("occlusion_only", "accept"), "kinematic", trace=True)
    assert res.summary["mu_oa_max"] == 0.0
    assert all(r[COL["oa_v"]] == "" for r in res.trace.rows())
    avoid = simulate(_mode("occlusion_only", "avoid"), "kinematic")
    assert avoid.summary["mu_oa_max"] > 0.5                    # the paper's law does act on this mission


@pytest.mark.slow
def test_both_carries_the_hil_loop_through_the_occlusion(tmp_path):
    """The same mission through the CAN bus (python-can's virtual interface, the
    motor node in a thread, the kinematic world behind it, on the wall clock): the
    estimate is the controller's, whatever the backend."""
    from harness.run import run_scenario

    sc = dataclasses.replace(_mode("posts", "both"), duration=90.0)     # within success_px by then (60 s was 1.56 px once)
    s = run_scenario(sc, "hil", tmp_path, plots=False, video=False,
                     driver_options={"interface": "virtual", "channel": "hil-posts", "world": "kinematic",
                                     "motor_node": "thread"})
    assert s["success"] and not s["collision"], (s["final_feature_error_px"], s["stopped_by"])
    est = s["estimation"]
    assert est["estimated_steps"] >= 5 and s["can"]["feedback_bad"] == 0
    # the motion applied comes from the wheel and pan encoders, latency included: the
    # last command instead put the estimate 444 px off when the pan swung at 2 rad/s
    assert est["max_error_px"] < 1.0 and est["max_reanchor_jump_px"] < 1.0, est


def test_campaign_outcomes_of_the_estimation_modes():
    """With accept/both an occlusion alone is no failure; an estimate too old is `lost`."""
    base = {"success": False, "collision": False, "occluded_steps": 12, "out_of_view_steps": 3, "lost_steps": 0,
            "stopped_by": "duration"}
    assert outcome({**base, "control": {"occlusion": "avoid"}}) == "occluded"
    assert outcome({**base, "control": {"occlusion": "both"}}) == "not_converged"
    assert outcome({**base, "control": {"occlusion": "accept"}, "stopped_by": "target_lost"}) == "lost"
    assert outcome({**base, "occluded_steps": 0, "control": {"occlusion": "both"}}) == "not_converged"
    assert outcome({**base, "occluded_steps": 0, "control": {"occlusion": "avoid"}}) == "lost"
    assert outcome({**base, "success": True, "control": {"occlusion": "both"}}) == "success"


def test_large_reanchoring_jumps_are_listed_above_the_threshold():
    s = simulate(_mode("posts", "both", reanchor_warn_px=0.001), "kinematic").summary["estimation"]
    listed = s["large_reanchor_jumps"]
    assert s["reanchors"] >= 2 and listed and all(j["jump_px"] > 0.001 for j in listed)
    assert max(j["jump_px"] for j in listed) == s["max_reanchor_jump_px"]
    assert simulate(_mode("posts", "both"), "kinematic").summary["estimation"]["large_reanchor_jumps"] == []


def test_run_control_overrides_are_checked_before_anything_is_written(tmp_path, capsys):
    from harness.cli import main

    for bad, reason in (("nokey=1", "nokey: unknown key"), ("occlusion=sometimes", "occlusion: must be one of"),
                        ("max_estimate_age_s=0.1", "max_estimate_age_s: must be at least one period"),
                        ("estimator=ab3", "estimator: must be one of"),
                        ("occlusion", "expects KEY=VALUE")):
        assert main(["run", "posts", "--control", bad, "--out", str(tmp_path / "out")]) == 2
        assert reason in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_placement_control_overrides_are_checked(tmp_path, capsys):
    from harness.tools.placement import main

    rep = tmp_path / "rep.json"
    assert main([str(SCENARIO_DIR / "paper.yaml"), "--report", str(rep), "--control", "occlusion=sometimes"]) == 2
    assert "occlusion: must be one of" in capsys.readouterr().err and not rep.exists()
