"""``harness falsify FAMILY``: a search over a family's own draws for the runs that
fail, their mechanisms, each shrunk to a simplest failing scenario, and the failure
rate under the family's real distribution.

The family is the black box of harness.falsify.search: its draws come from the
search's uniform numbers (harness.falsify.proposal.Source), so every candidate is a
scenario the family can draw, inside its keys and bounds, checked by the same scope
check; each run is a campaign run (harness.campaign.runner: the same task, worker
pool or Ray). The folder:

- ``search.json``: what the search is (a resume must match it); ``runs.csv``: every
  draw with its numbers, proposal density, outcome and robustness, one flushed row
  as each finishes, so that the same command resumes an interrupted search;
- ``scenarios/NNNNN.yaml`` (+ ``.trace.csv``): every failure, as ``harness run``
  reproduces it; ``shrunk/cluster-K.yaml``: each cluster's representative shrunk;
- ``falsify.json``, ``falsify.md``: the failures, clusters and the rate estimate;
  ``progress.png``: robustness against the run count, and the estimate.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from harness.campaign.campaign import (Campaign, CampaignError, Spec, _lock, code_digest, control_overrides,
                                      drop_cut_line)
from harness.campaign.family import Drawn, draw_scenario, family_digest
from harness.campaign.robustness import COMPONENTS, FAILURES, targeted
from harness.campaign.runner import RATED, LocalPool, RayPool
from harness.campaign.stats import wilson
from harness.config import ConfigError
from harness.falsify.cluster import clusters, kind, mechanism
from harness.falsify.proposal import Fit
from harness.falsify.search import Draw, Search, estimate, search
from harness.falsify.shrink import scenario_steps, shrink
from harness.scenario import scenario_to_dict
from harness.trace import TRACE_COLUMNS, atomic_write

# a drawn scenario's parameters, as runs.csv gives them (its obstacles: the failure's scenario file)
PARAMS = ("target_x", "target_y", "target_yaw", "start_x", "start_y", "start_theta", "start_pan", "pixel_noise_px",
          "sonar_noise_m")
SHRINK_BATCH = 2           # shrinking candidates run together
ROW = ["draw", "iteration", "run", "outcome", "reason", "robustness", *COMPONENTS, "min_clearance_m",
       "final_error_px", "phase", "obstacle", "obstacles", *PARAMS, "scenario", "q", "u"]


def _params(sc) -> dict:
    if sc is None:
        return {}
    tx, ty, _ = sc.target.position
    return dict(zip(PARAMS, (tx, ty, sc.target.yaw, sc.start.x, sc.start.y, sc.start.theta, sc.start.pan,
                             sc.sensors.pixel_noise_px, sc.sensors.sonar.noise_m)))


@dataclass(frozen=True)
class FalsifySpec:
    family_path: str
    budget: int                         # runs (in-scope draws simulated)
    seed: int = 0
    batch: int = 50                     # runs between two updates of the proposal
    driver: str | None = None
    sensors: str | None = None
    control: tuple[str, ...] = ()
    random: bool = False                # plain random sampling from the family: the baseline
    shrink_runs: int = 30               # re-runs to shrink each cluster's representative (0: none)
    fail_on: tuple[str, ...] = FAILURES     # the outcomes that count as a failure (and its robustness's)

    def validate(self) -> None:
        where = "harness falsify"
        bad = [o for o in self.fail_on if o not in FAILURES]
        if bad or not self.fail_on:
            raise ConfigError(where, "--fail-on", f"takes a comma list of {', '.join(FAILURES)}, got "
                              f"{','.join(self.fail_on)!r}")
        for key, v, lo in (("--budget", self.budget, 1), ("--batch", self.batch, 5), ("--seed", self.seed, 0),
                           ("--shrink-runs", self.shrink_runs, 0)):
            if v < lo:
                raise ConfigError(where, key, f"must be >= {lo}, got {v}")


def _fmt(x) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return "" if math.isnan(x) else repr(x)       # inf kept: a margin with nothing to keep from
    return str(x)


class Falsify:
    """One search folder (see the module's doc)."""

    def __init__(self, spec: FalsifySpec, out: Path | None = None):
        spec.validate()
        self.spec = spec
        # the campaign machinery for the backend's checks, the base scenario and the tasks
        self.camp = Campaign(Spec(spec.family_path, spec.seed, spec.budget, None, spec.driver, spec.sensors,
                                  spec.control))
        fam = self.camp.family
        self.out = Path(out) if out is not None else Path("results") / "falsify" / (
            fam.name + ("-random" if spec.random else ""))
        self.meta = {"family": fam.name, "family_file": str(Path(spec.family_path).resolve()),
                     "family_digest": family_digest(fam, self.camp.base), "seed": spec.seed,
                     "budget": spec.budget, "batch": spec.batch, "search": "random" if spec.random else "cross-entropy",
                     "fail_on": list(spec.fail_on),
                     "driver": self.camp.driver, "sensors": self.camp.base.sensors.mode,
                     "control": control_overrides(spec.control), "code_digest": code_digest()}
        self.base_boxes = len(self.camp.base.boxes)
        self._draws = 0

    # -- folder ----------------------------------------------------------------
    def _open(self) -> dict[int, dict]:
        meta = self.out / "search.json"
        if self.out.exists() and not self.out.is_dir():
            raise CampaignError(self.out, "--out", "is not a folder")
        if meta.exists():
            old = json.loads(meta.read_text())
            diff = [k for k in self.meta if old.get(k) != self.meta[k] and k != "family_file"]
            if diff:
                raise CampaignError(self.out, "--out", "holds another search (" + ", ".join(
                    f"{k} {old.get(k)!r} there, {self.meta[k]!r} here" for k in diff) + "); choose another --out")
        elif (self.out / "runs.csv").exists():
            raise CampaignError(self.out, "--out", "has a runs.csv but no search.json; choose another --out")
        done = self._read_rows()
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = _lock(self.out)
        atomic_write(meta, lambda fh: json.dump(self.meta, fh, indent=2))
        return done

    def _read_rows(self) -> dict[int, dict]:
        path = self.out / "runs.csv"
        if not path.exists():
            return {}
        data = path.read_bytes()
        data = data[: data.rfind(b"\n") + 1]            # a last line a crash cut short is redone
        rows = list(csv.DictReader(data.decode().splitlines()))
        if rows and list(rows[0]) != ROW:
            raise CampaignError(path, "line 1", "not a falsify runs.csv of this version (its header differs)")
        return {int(r["draw"]): r for r in rows}

    # -- the black box -----------------------------------------------------------
    def draw(self, src):
        i = self._draws
        self._draws += 1
        d = draw_scenario(self.camp.family, self.camp.base, self.spec.seed, i, source=src)
        if d.scenario is None:
            return None, d.rejected
        name = f"{self.camp.family.name}-falsify-s{self.spec.seed}-{i:05d}"
        return replace(d.scenario, driver=self.camp.driver, name=name, path=f"<falsify {name}>"), None

    def evaluate(self, draws: list[Draw]):
        todo = []
        for d in draws:
            row = self.done.get(d.index)
            if row is None or row["outcome"] == "rejected":
                todo.append(d)
                continue
            if [float(x) for x in row["u"].split()] != d.u:
                raise CampaignError(self.out / "runs.csv", f"draw {d.index}",
                                    "its numbers differ from this search's (another search wrote this folder)")
            yield d.index, self._result_of_row(row)
        by_index = {d.index: d for d in todo}
        tasks = [self.camp._task(Drawn(d.index, d.candidate)) for d in todo]
        for res in self.pool.results(tasks):
            d = by_index[res["index"]]
            result = self._result(d, res)
            self.log(d, result)
            yield d.index, result

    def _result(self, d: Draw, res: dict) -> dict:
        outcome = res["outcome"]
        failed = outcome in self.spec.fail_on
        out = {"outcome": outcome, "failed": failed, "robustness": targeted(res, self.spec.fail_on),
               **{k: res.get(k) for k in (*COMPONENTS, "min_clearance_m", "final_error_px")},
               "reason": res["error"].strip().splitlines()[-1][:200] if outcome == "error" else "",
               "phase": "", "obstacle": ""}
        if failed:
            mech = mechanism(d.candidate, self.base_boxes, outcome, res.get("trace") or [])
            out["phase"], out["obstacle"] = mech[1], mech[2]
            self._keep(d, res)
        return out

    def _mechanism(self, sc, res: dict) -> tuple[str, str, str]:
        if res["outcome"] not in self.spec.fail_on:
            return (res["outcome"], "", "")
        outcome, phase, obstacle = mechanism(sc, self.base_boxes, res["outcome"], res.get("trace") or [])
        return (outcome, phase, kind(obstacle))

    def _result_of_row(self, row: dict) -> dict:
        num = {k: float(row[k]) if row[k] != "" else math.nan
               for k in ("robustness", *COMPONENTS, "min_clearance_m", "final_error_px")}
        return {"outcome": row["outcome"], "failed": row["outcome"] in self.spec.fail_on,
                **num, "reason": row["reason"], "phase": row["phase"], "obstacle": row["obstacle"]}

    def _keep(self, d: Draw, res: dict) -> None:
        folder = self.out / "scenarios"
        stem = f"{d.index:05d}"
        head = (f"# {self.camp.family.name}, falsify seed {self.spec.seed}, draw {d.index} (run {d.run}): "
                f"{res['outcome']} on {self.camp.driver}\n# reproduce: harness run {folder / stem}.yaml\n")
        doc = scenario_to_dict(d.candidate)
        atomic_write(folder / f"{stem}.yaml", lambda fh: fh.write(head + yaml.safe_dump(doc, sort_keys=False)))
        if res.get("trace"):
            def w(fh):
                cw = csv.writer(fh)
                cw.writerow(TRACE_COLUMNS)
                cw.writerows(res["trace"])
            atomic_write(folder / f"{stem}.trace.csv", w)

    def log(self, d: Draw, result: dict | None) -> None:
        r = result or {}
        row = {"draw": d.index, "iteration": d.iteration, "run": d.run, "outcome": r.get("outcome", "rejected"),
               "reason": r.get("reason", d.reason), "q": repr(d.q), "u": " ".join(repr(x) for x in d.u),
               "scenario": d.candidate.name if d.candidate is not None else "",
               "obstacles": len(d.candidate.obstacles) + len(d.candidate.boxes) - self.base_boxes
               if d.candidate is not None else "",
               **{k: _fmt(float(v)) for k, v in _params(d.candidate).items()},
               **{k: _fmt(r.get(k)) for k in ("robustness", *COMPONENTS, "min_clearance_m", "final_error_px",
                                              "phase", "obstacle")}}
        self._csv.writerow(row)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    # -- run ----------------------------------------------------------------------
    def run(self, workers: int | None = None, backend: str = "local", address: str | None = None,
            quiet: bool = False, until_first_failure: bool = False) -> dict:
        """Search, shrink each cluster, report; ``until_first_failure``: stop after the
        batch that finds the first failure (the runs-to-first-failure measurement)."""
        workers = workers or os.cpu_count() or 1
        # the pool first: --backend ray without Ray is refused before the folder is touched
        self.pool = RayPool(address, workers) if backend == "ray" else LocalPool(workers)
        try:
            self.done = self._open()
        except BaseException:
            self.pool.close()
            raise
        path = self.out / "runs.csv"
        drop_cut_line(path)                              # a last line cut short by a crash is redone
        new = not path.exists() or path.stat().st_size == 0
        self._fh = open(path, "a", newline="")
        self._csv = csv.DictWriter(self._fh, ROW)
        if new:
            self._csv.writeheader()
        logged = set(self.done)
        bar = _Progress(self.spec.budget, quiet)
        t0 = time.perf_counter()

        def on_batch(s: Search) -> None:
            for d in s.draws:
                if d.result is None and d.index not in logged and d.iteration == len(s.proposals) - 1:
                    self.log(d, None)                    # this batch's out-of-scope draws
                logged.add(d.index)
            bar.update(s)
        try:
            s = search(self, self.spec.budget, self.spec.seed, self.spec.batch, Fit(),
                       adapt=not self.spec.random, on_batch=on_batch,
                       stop=(lambda s: bool(s.failures())) if until_first_failure else None)
            shrunk = self._shrink_clusters(s, workers)
        finally:
            bar.close()
            self.pool.close()
            self._fh.close()
            self._lock.close()
        rep = self._report(s, shrunk, time.perf_counter() - t0, workers, backend)
        return rep

    # -- shrinking, report ----------------------------------------------------------
    def _clusters(self, s: Search) -> list[dict]:
        fails = [((d.result["outcome"], d.result["phase"], d.result["obstacle"]), d.result["robustness"], d.index)
                 for d in s.failures()]
        out = clusters(fails)
        by = {d.index: d for d in s.draws}
        for c in out:
            c["first_found_run"] = min(by[i].run for i in c["ids"])
        return out

    def _shrink_clusters(self, s: Search, workers: int) -> dict[int, dict]:
        if self.spec.shrink_runs == 0:
            return {}
        by = {d.index: d for d in s.draws}
        out = {}
        steps = scenario_steps(self.camp.family, self.camp.base)
        for k, c in enumerate(self._clusters(s)):
            d = by[c["representative"]]

            want = tuple(c["mechanism"])

            def fails(cands, want=want):
                """Each candidate still fails by the cluster's mechanism (outcome, phase,
                obstacle kind), not only its outcome."""
                tasks = [self.camp._task(Drawn(j, sc)) for j, sc in enumerate(cands)]
                res = {r["index"]: r for r in self.pool.results(tasks)}
                return [self._mechanism(cands[j], res[j]) == want for j in range(len(cands))]
            # a fixed batch, not the worker count: the same shrunk files on any pool
            r = shrink(d.candidate, steps, fails, self.spec.shrink_runs, SHRINK_BATCH)
            name = f"cluster-{k + 1}"
            sc = replace(r.value, name=f"{self.camp.family.name}-falsify-{name}")
            head = (f"# {self.camp.family.name}, falsify seed {self.spec.seed}: cluster {k + 1} "
                    f"({', '.join(c['mechanism'])}), draw {d.index} shrunk in {r.runs} runs"
                    f"{' to a local minimum' if r.local_minimum else ' (budget spent)'}: "
                    + ("; ".join(r.steps) or "no simpler scenario fails") +
                    f"\n# reproduce: harness run {self.out / 'shrunk' / name}.yaml\n")
            doc = scenario_to_dict(sc)
            atomic_write(self.out / "shrunk" / f"{name}.yaml",
                         lambda fh, head=head, doc=doc: fh.write(head + yaml.safe_dump(doc, sort_keys=False)))
            out[k] = {"file": str(self.out / "shrunk" / f"{name}.yaml"), "runs": r.runs, "steps": r.steps,
                      "local_minimum": r.local_minimum, "obstacles": len(sc.obstacles) + len(sc.boxes)
                      - self.base_boxes}
        return out

    def _report(self, s: Search, shrunk: dict, wall: float, workers: int, backend: str) -> dict:
        est = estimate(s)
        cl = self._clusters(s)
        for k, c in enumerate(cl):
            c["shrunk"] = shrunk.get(k)
        fails = sorted(s.failures(), key=lambda d: d.run)
        rated = [d for d in s.evaluated() if d.result["outcome"] in RATED]
        k_fail = sum(1 for d in rated if d.result["failed"])
        lo, hi = wilson(k_fail, len(rated))
        rep = {**self.meta, "out": str(self.out), "runs": s.runs, "draws": len(s.draws),
               "iterations": len(s.proposals), "workers": workers, "backend": backend, "wall_time_s": round(wall, 1),
               "first_failure_run": s.first_failure_run(),
               "failures_found": len(fails),
               "share_of_runs_failing": {"k": k_fail, "n": len(rated), "wilson95": [round(lo, 4), round(hi, 4)]},
               "estimate": est, "clusters": cl,
               "failures": [{"draw": d.index, "run": d.run, "outcome": d.result["outcome"],
                             "robustness": d.result["robustness"], "phase": d.result["phase"],
                             "obstacle": d.result["obstacle"], "scenario": str(self.out / "scenarios" /
                                                                               f"{d.index:05d}.yaml")}
                            for d in fails]}
        atomic_write(self.out / "falsify.json", lambda fh: json.dump(rep, fh, indent=2))
        atomic_write(self.out / "falsify.md", lambda fh: fh.write(format_report(rep)))
        _plot(self.out / "progress.png", s, rep)
        return rep


def _rate(e: dict) -> str:
    if e["rate"] is None:
        return "no run in scope"
    lo, hi = e["ci95"]
    return f"{e['rate']:.3g} (95 % {lo:.3g}–{hi:.3g}; {e['failures']} failures, effective sample {e['ess']:.0f})"


def format_report(rep: dict) -> str:
    """falsify.md, and what the command prints."""
    first = rep["first_failure_run"]
    lines = [f"# {rep['family']}: {rep['search']} search, seed {rep['seed']}, on {rep['driver']} "
             f"({rep['sensors']} sensors)", "",
             f"- {rep['runs']} runs ({rep['draws']} draws, the rest out of scope), {rep['iterations']} batches of "
             f"{rep['batch']}, {rep['wall_time_s']} s on {rep['workers']} {rep['backend']} workers",
             f"- failures found: {rep['failures_found']}; the first at run {first if first else '—'}",
             f"- failure rate under the family's distribution (importance-weighted): {_rate(rep['estimate'])}",
             "", "| cluster | outcome | phase | obstacle | failures | first at run | shrunk to |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for k, c in enumerate(rep["clusters"]):
        sh = c.get("shrunk")
        to = "—" if sh is None else (f"`{Path(sh['file']).name}`: {sh['obstacles']} obstacles, {len(sh['steps'])} "
                                     f"steps in {sh['runs']} runs" + ("" if sh["local_minimum"] else ", budget spent"))
        lines.append(f"| {k + 1} | {c['mechanism'][0]} | {c['mechanism'][1]} | {c['mechanism'][2]} | {c['count']} "
                     f"| {c['first_found_run']} | {to} |")
    return "\n".join(lines) + "\n"


def _plot(path: Path, s: Search, rep: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ev = sorted(s.evaluated(), key=lambda d: d.run)
    if not ev:
        return
    run = np.array([d.run for d in ev])
    rho = np.array([d.result["robustness"] for d in ev])
    failed = np.array([d.result["failed"] for d in ev])
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    a.scatter(run[~failed], rho[~failed], s=8, c="tab:blue", label="run")
    a.scatter(run[failed], rho[failed], s=14, c="tab:red", label="failure")
    a.plot(run, np.fmin.accumulate(np.where(np.isfinite(rho), rho, np.inf)), c="k", lw=1, label="lowest so far")
    a.axhline(0, c="gray", lw=0.8, ls="--")
    a.set_ylabel("robustness (< 0: failure)")
    a.legend(loc="upper right", fontsize=8)
    a.set_title(f"{rep['family']}: {rep['search']} search, seed {rep['seed']}, {rep['driver']}")
    xs, ys, los, his = [], [], [], []
    for t in range(1, len(s.proposals) + 1):
        e = estimate(s, upto=t)
        runs_t = max((d.run for d in s.draws if d.iteration < t and d.run), default=0)
        if e["rate"] is not None:
            xs.append(runs_t)
            ys.append(e["rate"])
            los.append(e["ci95"][0])
            his.append(e["ci95"][1])
    b.fill_between(xs, los, his, alpha=0.3, label="95 % interval")
    b.plot(xs, ys, "o-", ms=3, label="importance-weighted estimate")
    b.set_xlabel("runs")
    b.set_ylabel("failure rate")
    b.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    atomic_write_png(path, fig)
    plt.close(fig)


def atomic_write_png(path: Path, fig) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png", dpi=110)
    os.replace(tmp, path)


class _Progress:
    def __init__(self, total: int, quiet: bool):
        self.bar = None
        if not quiet:
            import sys

            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="run", file=sys.stderr, dynamic_ncols=True)

    def update(self, s: Search) -> None:
        if self.bar is not None:
            fails = len(s.failures())
            self.bar.set_postfix_str(f"failures={fails}", refresh=False)
            self.bar.update(s.runs - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
