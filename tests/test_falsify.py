"""harness falsify: the uniform-number source against numpy's own draws, the
proposal's density against its samples, the search on synthetic black boxes with a
known failure probability, shrinking, and the command end to end on the kinematic
backend."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.campaign import resolve_family
from harness.campaign.family import draw_scenario, load_family
from harness.falsify.proposal import Fit, Proposal, Source
from harness.falsify.search import estimate, search
from harness.falsify.shrink import scenario_steps, shrink
from harness.scenario import check_scope

REPO = Path(__file__).resolve().parents[1]


# -- the source ----------------------------------------------------------------------
def test_source_answers_a_generators_calls_from_its_numbers():
    src = Source(replay=[0.25, 0.999999, 0.0, 0.5, 0.7])
    assert src.uniform(2.0, 6.0) == 3.0
    assert src.integers(3) == 2                    # the top bucket, never 3
    assert src.integers(4, 8) == 4
    assert src.random() == 0.5
    assert src.integers(10) == 7
    assert src.u == [0.25, 0.999999, 0.0, 0.5, 0.7]
    with pytest.raises(IndexError, match="5 numbers"):
        src.random()


def _ks(a, b) -> float:
    a, b = np.sort(a), np.sort(b)
    grid = np.concatenate([a, b])
    return float(np.max(np.abs(np.searchsorted(a, grid, "right") / len(a) - np.searchsorted(b, grid, "right") / len(b))))


def test_family_draws_through_the_source_have_the_familys_distribution():
    """clutter's scenarios drawn from uniform numbers against those drawn by its own
    generator: each drawn quantity's two-sample KS statistic below the 0.1 % critical
    value (1.95 √(2/n)), and the in-scope shares within their binomial spread."""
    fam, base = load_family(resolve_family("clutter"))
    rng = np.random.default_rng(7)
    n = 1500
    ours = [draw_scenario(fam, base, 0, i, source=Source(lambda k: rng.random())) for i in range(n)]
    theirs = [draw_scenario(fam, base, 3, i) for i in range(n)]

    def q(draws, f):
        return np.array([f(d.scenario) for d in draws if d.scenario is not None])
    crit = 1.95 * math.sqrt(2 / n) * 1.6        # the in-scope subsets are smaller than n
    for name, f in (("target x", lambda s: s.target.position[0]), ("target y", lambda s: s.target.position[1]),
                    ("start y", lambda s: s.start.y), ("obstacles", lambda s: len(s.obstacles)),
                    ("radius", lambda s: s.obstacles[0].radius), ("pixel noise", lambda s: s.sensors.pixel_noise_px)):
        assert _ks(q(ours, f), q(theirs, f)) < crit, name
    k1, k2 = (sum(d.scenario is not None for d in x) for x in (ours, theirs))
    p = (k1 + k2) / (2 * n)
    assert abs(k1 - k2) / n < 4 * math.sqrt(2 * p * (1 - p) / n)


# -- the proposal --------------------------------------------------------------------
def test_proposal_density_integrates_to_one_and_matches_its_samples():
    p = Proposal((40.0, 2.0), (2.0, 5.0), 0.2)          # Beta(40, 2) and Beta(2, 5), 20 % uniform
    g = (np.arange(400) + 0.5) / 400
    total = np.mean([[p.density([x, y]) for x in g] for y in g[::4]])
    assert abs(total - 1.0) < 0.01
    rng = np.random.default_rng(1)
    u = np.array([[s.random(), s.random()] for s in (p.source(rng) for _ in range(20000))])
    box = (u[:, 0] > 0.9) & (u[:, 1] < 0.3)
    gx, gy = np.linspace(0.9, 1.0, 201), np.linspace(0.0, 0.3, 201)
    mass = np.trapezoid([np.trapezoid([p.density([x, y]) for x in gx], gx) for y in gy], gy)
    assert abs(box.mean() - mass) < 4 * math.sqrt(mass * (1 - mass) / len(u))


def test_the_family_itself_is_the_unfitted_proposal():
    p = Proposal()
    assert p.density([0.3, 0.9, 0.1]) == 1.0
    assert not p.source(np.random.default_rng(0)).fitted


# -- synthetic black boxes -----------------------------------------------------------
class RareBox:
    """Five uniform numbers; a failure iff u0 > 0.99 and u1 > 0.99: probability 1e-4
    exactly. Robustness: how far the nearer of the two is from its threshold."""

    P = 1e-4

    def draw(self, src):
        return [src.random() for _ in range(5)], None

    def evaluate(self, draws):
        for d in draws:
            u = d.candidate
            rho = max(0.99 - u[0], 0.99 - u[1])
            yield d.index, {"robustness": rho, "failed": rho < 0}


class ScopedBox(RareBox):
    """Half the draws out of scope (u0 < 0.5: free, not run); among those in scope a
    failure iff u1 < 0.1: a rate of 0.1 given in scope."""

    P = 0.1

    def draw(self, src):
        u = [src.random() for _ in range(3)]
        return (u, None) if u[0] >= 0.5 else (None, "u0 < 0.5")

    def evaluate(self, draws):
        for d in draws:
            rho = d.candidate[1] - 0.1
            yield d.index, {"robustness": rho, "failed": rho < 0}


def test_search_falsifies_a_rare_failure_and_its_estimate_covers_the_truth():
    """p = 1e-4: random sampling needs 6,931 runs for a median first failure. Over
    20 seeds of 2,000 runs the search finds it every time, and the importance-weighted
    95 % interval covers 1e-4 in at least 16 (measured: 18)."""
    firsts, cover, rates = [], 0, []
    for seed in range(20):
        s = search(RareBox(), 2000, seed, batch=50)
        e = estimate(s)
        firsts.append(s.first_failure_run())
        cover += e["ci95"][0] <= RareBox.P <= e["ci95"][1]
        rates.append(e["rate"])
    assert all(f is not None for f in firsts)
    assert np.median(firsts) < 1200                       # measured 760
    assert cover >= 16
    assert 0.5 * RareBox.P < np.median(rates) < 2 * RareBox.P
    rnd = [search(RareBox(), 2000, seed, batch=50, adapt=False).first_failure_run() for seed in range(20)]
    assert sum(r is not None for r in rnd) <= 8           # binomial: 1 − (1 − 1e-4)^2000 = 18 % of seeds


def test_estimate_counts_only_draws_in_scope():
    e = estimate(search(ScopedBox(), 400, 0, batch=50))
    assert e["draws"] > e["runs"] == 400
    assert e["ci95"][0] <= ScopedBox.P <= e["ci95"][1]
    e = estimate(search(ScopedBox(), 400, 0, batch=50, adapt=False))   # plain Monte Carlo: k / n
    assert e["rate"] == pytest.approx(e["failures"] / 400)


def test_the_same_seed_gives_the_same_search():
    a, b = (search(RareBox(), 300, 5, batch=50) for _ in range(2))
    assert [d.u for d in a.draws] == [d.u for d in b.draws]
    assert a.proposals == b.proposals
    c = search(RareBox(), 300, 6, batch=50)
    assert [d.u for d in c.draws] != [d.u for d in a.draws]


def test_a_coordinate_that_does_not_matter_returns_to_the_uniform():
    """Once failures are found, coordinates 2-4 (independent of failing) are the
    uniform again in the final proposal, while 0 and 1 sit in (0.99, 1)."""
    s = search(RareBox(), 2000, 1, batch=50)
    p = s.proposals[-1]
    assert all(p.moments(k) == (0.5, math.sqrt(1 / 12)) for k in (2, 3, 4))
    assert all(p.moments(k)[0] > 0.98 for k in (0, 1))


def test_fit_before_failures_keeps_an_unfitted_coordinate_unfitted():
    f = Fit()
    prev = Proposal()
    us = [[x, 0.5] for x in np.linspace(0, 1, 50)]
    rho = np.linspace(0, 1, 50)                           # low u0 = low robustness; u1 constant
    nxt = f.update(prev, us, rho, np.ones(50), np.zeros(50, int), np.zeros(50, bool))
    assert nxt.moments(0)[0] < 0.2
    assert nxt.moments(1) == (0.5, math.sqrt(1 / 12))     # the same value in all: nothing to learn


# -- shrinking -----------------------------------------------------------------------
def test_shrink_keeps_the_failure_and_ends_at_a_local_minimum():
    def steps(x):
        for i in range(len(x)):
            yield f"drop {i}", x[:i] + x[i + 1:]
        for i, v in enumerate(x):
            if v > 0:
                yield f"decrement {i}", x[:i] + (v - 1,) + x[i + 1:]

    def fails(xs):
        return [sum(x) >= 10 and len(x) >= 2 for x in xs]
    r = shrink((7, 1, 9, 4, 3), steps, fails, max_runs=500, batch=3)
    assert fails([r.value]) == [True]
    assert r.local_minimum and not any(fails([c for _, c in steps(r.value)]))
    assert len(r.value) == 2 and sum(r.value) == 10
    spent = shrink((7, 1, 9, 4, 3), steps, fails, max_runs=4, batch=3)
    assert spent.runs == 4 and not spent.local_minimum


def test_scenario_steps_stay_in_scope_and_move_toward_the_familys_nominal():
    fam, base = load_family(resolve_family("clutter"))
    sc = next(d.scenario for i in range(50) if (d := draw_scenario(fam, base, 0, i)).scenario is not None
              and len(d.scenario.obstacles) >= 3)
    cands = scenario_steps(fam, base)(sc)
    labels = [lab for lab, _ in cands]
    for lab, c in cands:
        check_scope(c)
    removed = [c for lab, c in cands if lab.startswith("remove cylinder")]
    assert removed and all(len(c.obstacles) == len(sc.obstacles) - 1 for c in removed)
    to_mid = dict(cands).get("target.x to 5.75")
    if "target.x to 5.75" in labels:
        assert to_mid.target.position[0] == pytest.approx(5.75)


# -- the command ---------------------------------------------------------------------
def _falsify(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "harness", "falsify", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.parametrize("args, key", [(["--budget", "0"], "--budget"), (["--budget", "10", "--batch", "2"], "--batch"),
                                       (["--budget", "10", "--shrink-runs", "-1"], "--shrink-runs"),
                                       (["--budget", "10", "--fail-on", "crash"], "--fail-on"),
                                       (["--budget", "10", "--workers", "0"], "--workers"),
                                       (["--budget", "10", "--address", "ray://x:1"], "--address")])
def test_bad_options_exit_2_naming_the_option(tmp_path, args, key):
    r = _falsify("clutter", "--driver", "kinematic", "--out", str(tmp_path / "f"), *args)
    assert r.returncode == 2 and key in r.stderr
    assert not (tmp_path / "f").exists()


@pytest.mark.slow
def test_falsify_writes_a_folder_whose_failures_reproduce_and_resumes(tmp_path):
    from harness.campaign.runner import outcome
    from harness.run import simulate
    from harness.scenario import load_scenario

    out = tmp_path / "f"
    r = _falsify("clutter", "--budget", "30", "--batch", "10", "--driver", "kinematic", "--workers", "2",
                 "--shrink-runs", "4", "--quiet", "--out", str(out))
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "falsify.json").read_text())
    rows = list(csv.DictReader((out / "runs.csv").open()))
    ran = [x for x in rows if x["outcome"] != "rejected"]
    assert len(ran) == rep["runs"] == 30 and len(rows) == rep["draws"]
    assert sorted(int(x["run"]) for x in ran) == list(range(1, 31))
    assert (out / "progress.png").stat().st_size > 0 and "| cluster |" in (out / "falsify.md").read_text()
    for f in rep["failures"]:                   # each failure as harness run reproduces it
        sc = load_scenario(f["scenario"])
        assert outcome(simulate(sc, "kinematic").summary) == f["outcome"]
    for c in rep["clusters"]:
        assert Path(c["shrunk"]["file"]).exists()
    again = _falsify("clutter", "--budget", "30", "--batch", "10", "--driver", "kinematic", "--workers", "2",
                     "--shrink-runs", "0", "--quiet", "--json", "--out", str(out))
    rep2 = json.loads(again.stdout)
    assert rep2["estimate"] == rep["estimate"] and rep2["failures"] == rep["failures"]
    assert len(list(csv.DictReader((out / "runs.csv").open()))) == len(rows)     # nothing run twice
    other = _falsify("clutter", "--budget", "30", "--batch", "10", "--seed", "1", "--driver", "kinematic",
                     "--quiet", "--out", str(out))
    assert other.returncode == 2 and "holds another search" in other.stderr


# -- robustness against the trace ----------------------------------------------------------
def test_robustness_components_match_the_trace(tmp_path):
    """The paper mission on the kinematic backend: the clearance margin is the trace's
    least clearance_m over 0.10 m, the border margin the true points' least distance to
    the image's edge over the trace's rows, and the settle time the first period after
    which the trace's points, averaged over the last 7 periods (1 s), stay within
    success_px of s*."""
    from harness.campaign.robustness import robustness
    from harness.run import run_scenario
    from harness.scenario import SCENARIO_DIR, load_scenario
    from harness.trace import read_trace

    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    s = run_scenario(sc, "kinematic", tmp_path, plots=False)
    tr = read_trace(tmp_path / "trace.csv")
    r = robustness(s, "success", sc.duration, sc.success_px)
    assert r["rho_clearance"] == pytest.approx(np.nanmin(tr["clearance_m"]) / 0.10, rel=1e-6)
    w, h = s["camera"]["width"], s["camera"]["height"]
    u = np.stack([tr[f"u_true{i}"] for i in range(4)], 1)
    v = np.stack([tr[f"v_true{i}"] for i in range(4)], 1)
    assert s["min_border_margin_px"] == pytest.approx(np.min(np.minimum.reduce([u, w - u, v, h - v])), abs=1e-3)
    u_star, v_star = sc.camera.to_pixels(np.array(s["s_star"][0::2]), np.array(s["s_star"][1::2]))
    pu = np.stack([tr[f"u{i}"] for i in range(4)], 1)
    pv = np.stack([tr[f"v{i}"] for i in range(4)], 1)
    err = [np.hypot(np.nanmean(pu[max(0, k - 6):k + 1], 0) - u_star, np.nanmean(pv[max(0, k - 6):k + 1], 0)
                    - v_star).max() for k in range(len(pu))]
    bad = [k for k, e in enumerate(err) if not e <= sc.success_px]
    assert s["settle_time_s"] == pytest.approx(tr["t"][bad[-1] + 1])
    assert r["robustness"] == min(r[c] for c in ("rho_clearance", "rho_convergence", "rho_visibility")) > 0


def test_targeted_robustness_follows_the_chosen_outcomes_and_keeps_the_sign():
    from harness.campaign.robustness import targeted

    res = {"outcome": "blocked", "rho_clearance": 0.4, "rho_convergence": -0.9, "rho_visibility": 0.8}
    assert targeted(res, ("collision",)) == 0.4                      # a blocked run is no collision
    assert targeted(res, ("blocked",)) == -0.9
    touch = {"outcome": "collision", "rho_clearance": 0.002, "rho_convergence": 0.5, "rho_visibility": 0.8}
    assert targeted(touch, ("collision",)) < 0                       # a contact at 0.2 mm computed clearance


@pytest.mark.slow
def test_the_search_is_the_same_on_ray_as_on_local_workers(tmp_path):
    """Each run is a campaign task: the same search (draws, outcomes, robustness) on a
    local Ray instance as on local worker processes."""
    import os
    if os.environ.get("HARNESS_CI") != "1":
        pytest.importorskip("ray", reason="Ray is the [cluster] extra: pip install '.[cluster]'")
    rows = {}
    for backend in ("local", "ray"):
        r = _falsify("clutter", "--budget", "10", "--batch", "5", "--driver", "kinematic", "--workers", "2",
                     "--backend", backend, "--shrink-runs", "0", "--quiet", "--out", str(tmp_path / backend))
        assert r.returncode == 0, r.stderr
        rows[backend] = sorted((x["draw"], x["u"], x["outcome"], x["robustness"])
                               for x in csv.DictReader((tmp_path / backend / "runs.csv").open()))
    assert rows["local"] == rows["ray"] and len(rows["local"]) >= 10


def test_a_rounded_scenario_offers_no_rounding_again():
    """Rounding is a step once: the scenario it gives (angles back through wrap())
    is not offered for rounding again, so a shrink can end at a local minimum."""
    fam, base = load_family(resolve_family("clutter"))
    steps = scenario_steps(fam, base)
    seen = 0
    for i in range(200):
        sc = draw_scenario(fam, base, 0, i).scenario
        if sc is None:
            continue
        rounded = dict(steps(sc)).get("every value rounded")
        if rounded is None:
            continue
        seen += 1
        assert "every value rounded" not in dict(steps(rounded))
    assert seen >= 10
