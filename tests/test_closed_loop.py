"""Closed-loop evidence on the kinematic backend: convergence of the nominal task
from several start poses, and the exponential decay rate of ‖e_vs‖ (eq. 6)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import drivers
from drivers import Command
from harness.perception import perceive
from harness.run import make_controller, run_scenario
from harness.scenario import StartCfg, check_scope


@pytest.mark.parametrize("start", [
    (0.0, 1.0, 0.0, -0.16), (0.0, -1.5, 0.3, -0.05), (1.0, 2.0, -0.6, 0.3),
    (0.0, 0.0, 0.9, -0.9), (2.5, -0.5, 0.5, -0.4),
])
def test_nominal_task_converges_from_start_poses(nominal, tmp_path, start):
    sc = replace(nominal, start=StartCfg(*start))
    check_scope(sc)
    s = run_scenario(sc, "kinematic", tmp_path, plots=False)
    assert s["success"], s
    assert s["stopped_by"] == "converged"
    assert s["final_feature_error_px"] <= sc.converged_px
    assert s["out_of_view_steps"] == 0


def test_e_vs_decays_at_rate_lambda_vs_near_the_goal(nominal):
    """Near the goal C·L_red ≈ I, so ė_vs = −λ_vs e_vs (eq. 6); with a zero-order hold
    of period Ts the discrete ratio is 1 − λ_vs Ts."""
    sc = replace(nominal, start=StartCfg(4.9, 0.03, 0.0, -0.01))
    ctrl = make_controller(sc)
    lam, Ts = sc.control.lambda_vs, sc.Ts
    norms = []
    with drivers.create("kinematic", sc) as d:
        for _ in range(80):
            out = ctrl.step(perceive(d.read(), sc.camera))
            norms.append(np.linalg.norm(out.e_vs))
            d.write(Command(*out.command))
            d.advance(Ts)
    norms = np.array(norms)
    tail = norms[40:]                 # close enough that C·L_red ≈ I
    rate = -np.polyfit(np.arange(tail.size) * Ts, np.log(tail), 1)[0]
    assert rate == pytest.approx(-math.log(1 - lam * Ts) / Ts, rel=0.02)
    assert rate == pytest.approx(lam, rel=0.05)
    assert tail[-1] < 0.5 * tail[0]


def test_interaction_choices_all_converge(nominal, tmp_path):
    for mode in ("desired", "current", "mean"):
        sc = replace(nominal, control=replace(nominal.control, interaction=mode))
        assert run_scenario(sc, "kinematic", tmp_path / mode, plots=False)["success"], mode
