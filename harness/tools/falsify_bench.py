"""``harness bench --falsify N``: what the search buys over random sampling, on the
shipped families (kinematic backend, the families' own sensors), seed by seed.

- runs to the first failure: for seeds 0..N-1, the cross-entropy search and plain
  random sampling of the same family (``harness falsify --random``), each stopped
  after the batch that finds its first failure or at ``cap`` runs (censored: counted
  as more than ``cap``); the median of each and their ratio;
- with ``budget``: the distinct failure clusters each finds in ``budget`` runs (seed 0).

Both methods draw their first batch alike (the same seed, the family's own law), so
the comparison is paired; the search differs from the second batch on.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

FAMILIES = ("clutter", "posts")


def _median_censored(firsts: list[int | None], cap: int) -> float:
    """The median of runs-to-first-failure, a search that found none counted as beyond
    ``cap`` (inf where half of them or more found none)."""
    vals = sorted(math.inf if f is None else f for f in firsts)
    return float(np.median(vals)) if vals else math.nan


def _run(family: str, seed: int, budget: int, batch: int, random: bool, tmp: Path, workers: int,
         until_first: bool, driver: str) -> dict:
    from harness.campaign import resolve_family
    from harness.falsify import Falsify, FalsifySpec

    spec = FalsifySpec(str(resolve_family(family)), budget, seed, batch, driver, None, (), random, 0)
    out = tmp / f"{family}-{'random' if random else 'ce'}-{seed}-{budget}"
    return Falsify(spec, out).run(workers, quiet=True, until_first_failure=until_first)


def efficiency(seeds: int, cap: int = 150, batch: int = 10, budget: int = 0, workers: int = 2,
               families=FAMILIES, driver: str = "kinematic") -> dict:
    out: dict = {"falsify_driver": driver, "falsify_batch": batch, "falsify_seeds": seeds, "falsify_cap_runs": cap}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for fam in families:
            firsts = {"random": [], "search": []}
            for seed in range(seeds):
                for method in firsts:
                    rep = _run(fam, seed, cap, batch, method == "random", tmp, workers, True, driver)
                    firsts[method].append(rep["first_failure_run"])
            for method, f in firsts.items():
                out[f"falsify_{fam}_{method}_first_failure_runs"] = " ".join("-" if x is None else str(x) for x in f)
                out[f"falsify_{fam}_{method}_first_failure_median"] = _median_censored(f, cap)
                out[f"falsify_{fam}_{method}_found"] = f"{sum(x is not None for x in f)} of {seeds}"
            r, s = out[f"falsify_{fam}_random_first_failure_median"], out[f"falsify_{fam}_search_first_failure_median"]
            # the search's median beyond the cap (inf) and random's within it: a ratio of 0
            out[f"falsify_{fam}_first_failure_ratio"] = (round(r / s, 2) if math.isfinite(r) and s > 0 else None)
            if budget:
                for method in ("random", "search"):
                    rep = _run(fam, 0, budget, 50, method == "random", tmp, workers, False, driver)
                    out[f"falsify_{fam}_{method}_clusters_in_{budget}"] = len(rep["clusters"])
                    out[f"falsify_{fam}_{method}_failures_in_{budget}"] = rep["failures_found"]
    return out
