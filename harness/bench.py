"""``harness bench``: measured figures, printed (never asserted in tests)."""

from __future__ import annotations

import platform
import tempfile
import time

import numpy as np

import drivers
from drivers import Command
from harness.perception import perceive
from harness.run import make_controller, run_scenario
from harness.scenario import SCENARIO_DIR, load_scenario


def _record_inputs(sc):
    """The control inputs of a whole kinematic mission, to replay into the core."""
    ctrl = make_controller(sc)
    inputs = []
    n = int(sc.duration / sc.Ts)
    with drivers.create("kinematic", sc) as d:
        for _ in range(n):
            inp = perceive(d.read(), sc.intrinsics)
            inputs.append(inp)
            out = ctrl.step(inp)
            d.write(Command(*out.command))
            d.advance(sc.Ts)
    return inputs


def control_tick_cost(sc, repeats: int) -> dict:
    inputs = _record_inputs(sc)
    samples = []
    active = {"vs_only": [], "with_oa_or_ob": []}
    for _ in range(repeats):
        ctrl = make_controller(sc)
        for inp in inputs:
            t0 = time.perf_counter_ns()
            out = ctrl.step(inp)
            dt = (time.perf_counter_ns() - t0) / 1e3
            samples.append(dt)
            key = "vs_only" if out.qdot_oa is None and out.qdot_ob is None else "with_oa_or_ob"
            active[key].append(dt)
    s = np.array(samples)
    res = {"control_tick_median_us": round(float(np.median(s)), 1),
           "control_tick_p99_us": round(float(np.percentile(s, 99)), 1),
           "control_ticks_measured": int(s.size)}
    for k, v in active.items():
        if v:
            res[f"control_tick_{k}_median_us"] = round(float(np.median(v)), 1)
    return res


def run_bench(quick: bool = False) -> dict:
    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    res = {"machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
           "python": platform.python_version()}
    res.update(control_tick_cost(sc, 2 if quick else 10))
    rtf = []
    for _ in range(1 if quick else 3):
        with tempfile.TemporaryDirectory() as tmp:
            s = run_scenario(sc, "kinematic", tmp, plots=False)
        rtf.append(s["realtime_factor"])
        res["kinematic_paper_sim_time_s"] = s["sim_time_s"]
        res["kinematic_paper_steps"] = s["steps"]
    res["kinematic_paper_realtime_factor"] = round(float(np.median(rtf)), 1)
    res["kinematic_paper_tick_us"] = round(1e6 * s["Ts"] / float(np.median(rtf)), 1)
    return res
