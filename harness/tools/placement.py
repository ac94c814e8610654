"""Systematic search of obstacle placements that show the phases of the paper's
section IV, with the shipped gains (never tuned per scenario).

    python -m harness.tools.placement configs/scenarios/paper.yaml --report placement.json

Obstacle 0 is searched first (bypassed with μ_ob = 1 while μ_oa stays 0), then
obstacle 1 with obstacle 0 fixed (μ_oa and μ_ob both reach 1, then μ_ob rises again
after the leaving condition), every candidate checked for success and for a start
without occlusion risk (μ_oa = 0 at t = 0). ``--control occlusion=both`` searches
with the estimate carrying brief occlusions.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from harness.config import ConfigError
from harness.run import run_scenario
from harness.scenario import CylinderCfg, StartCfg, check_scope, load_scenario


def phases(summary: dict) -> dict:
    """Which of section IV's phases a run shows."""
    eps = summary["episodes"]
    ob = [e for e in eps if e["controller"] == "ob"]
    first_ob = ob[0] if ob else None
    p1 = bool(first_ob and first_ob.get("obstacle") == 0 and first_ob["mu_peak"] >= 1.0
              and first_ob.get("mu_oa_peak", 1.0) == 0.0)
    second = [e for e in ob if e.get("obstacle") == 1]
    p2 = any(e["mu_peak"] >= 1.0 and e.get("mu_oa_peak", 0.0) >= 1.0 for e in second)
    p3 = False
    if p2:
        k = next(i for i, e in enumerate(second) if e["mu_peak"] >= 1.0 and e.get("mu_oa_peak", 0.0) >= 1.0)
        p3 = second[k].get("rises_again", False) or len(second) > k + 1
    # with occlusion accept/both a brief occlusion is accepted: the run's own success says
    ok = bool(summary["success"] and not summary["collision"])
    oa = [e for e in eps if e["controller"] == "oa"]
    return {"starts_without_risk": not (oa and oa[0]["t_start"] == 0.0),
            "first_obstacle_ob_only": p1, "second_obstacle_oa_and_ob": p2, "ob_rises_again": bool(p3),
            "success": ok}


def _evaluate(args):
    sc, obstacles = args
    sc = replace(sc, obstacles=[CylinderCfg(*o) for o in obstacles])
    try:
        check_scope(sc)
    except ConfigError as exc:
        return obstacles, None, str(exc)
    with tempfile.TemporaryDirectory() as tmp:
        s = run_scenario(sc, "kinematic", tmp, plots=False)
    return obstacles, phases(s), None


def search(sc, grid0, grid1, radius=0.25, height=1.5, workers=2):
    report = {"stage0": [], "stage1": []}
    with ProcessPoolExecutor(workers) as ex:
        jobs = [(sc, [(x, y, radius, height)]) for x, y in grid0]
        good0 = []
        for obst, ph, err in ex.map(_evaluate, jobs):
            report["stage0"].append({"obstacles": obst, "phases": ph, "rejected": err})
            if ph and ph["first_obstacle_ob_only"] and ph["success"]:
                good0.append(obst[0])
        picks = [good0[i] for i in sorted({0, len(good0) // 2, len(good0) - 1})] if good0 else []
        for o0 in picks:
            jobs = [(sc, [o0, (x, y, radius, height)]) for x, y in grid1]
            for obst, ph, err in ex.map(_evaluate, jobs):
                report["stage1"].append({"obstacles": obst, "phases": ph, "rejected": err})
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario")
    ap.add_argument("--report", default="placement.json")
    ap.add_argument("--x0", nargs=3, type=float, default=[1.0, 3.0, 0.25])
    ap.add_argument("--y0", nargs=3, type=float, default=[0.0, 2.0, 0.25])
    ap.add_argument("--x1", nargs=3, type=float, default=[2.5, 4.5, 0.25])
    ap.add_argument("--y1", nargs=3, type=float, default=[-1.0, 1.0, 0.25])
    ap.add_argument("--start", nargs=4, type=float, default=None, metavar=("X", "Y", "THETA", "PAN"))
    ap.add_argument("--radius", type=float, default=0.25)
    ap.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                    help="a controller.yaml key (repeatable), e.g. occlusion=both")
    a = ap.parse_args(argv)
    try:
        sc = load_scenario(a.scenario, check=False)
        if a.control:
            from harness.campaign.campaign import control_overrides
            from harness.scenario import with_control
            sc = with_control(sc, control_overrides(tuple(a.control), "harness.tools.placement"),
                              "harness.tools.placement --control")
    except ConfigError as exc:
        print(f"harness.tools.placement: error: {exc}", file=sys.stderr)
        return 2
    if a.start is not None:
        sc = replace(sc, start=StartCfg(*a.start))
    rng = lambda lo, hi, st: np.round(np.arange(lo, hi + 1e-9, st), 3)
    g0 = list(itertools.product(rng(*a.x0), rng(*a.y0)))
    g1 = list(itertools.product(rng(*a.x1), rng(*a.y1)))
    rep = search(sc, g0, g1, radius=a.radius)
    full = [r for r in rep["stage1"] if r["phases"] and all(r["phases"].values())]
    rep["summary"] = {"stage0_candidates": len(g0), "stage1_candidates": len(rep["stage1"]),
                      "all_phases": [r["obstacles"] for r in full]}
    with open(a.report, "w") as fh:
        json.dump(rep, fh, indent=1)
    print(json.dumps(rep["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
