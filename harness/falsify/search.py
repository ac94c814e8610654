"""The search: cross-entropy over a black box's uniform numbers, and the failure
rate it implies under the box's own distribution.

A black box (``Problem``) turns a Source into a candidate (or says why the draw is
out of scope: free, nothing is run) and evaluates candidates in batches to a
robustness (< 0: a failure). Each iteration draws ``batch`` in-scope candidates
from the current proposal, evaluates them, and fits the next proposal to every
draw evaluated so far (harness.falsify.proposal.Fit). Every random number comes
from one generator seeded by ``seed`` and the fit reads results only after a whole
batch, so the same seed and the same results give the same search.

The estimate is self-normalised importance sampling with the deterministic-mixture
(balance heuristic) weights of every proposal used: w = 1 / Σ_t (n_t / N) q_t(u),
rate = Σ w·fail / Σ w·in_scope, its 95 % interval by the delta method.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from harness.campaign.stats import Z95
from harness.falsify.proposal import Fit, Proposal, Source

MAX_DRAWS_PER_RUN = 50      # as a campaign's --in-scope: draws tried a candidate at most


@dataclass
class Draw:
    index: int                  # in the order drawn
    iteration: int              # the proposal that drew it
    u: list[float]              # the uniform numbers it consumed
    fitted: bool                # drawn from its proposal's fitted part, not the uniform share
    q: float                    # their density under that proposal
    candidate: Any = None       # what the box drew (None: out of scope)
    reason: str = ""            # why out of scope
    result: dict | None = None  # evaluated: robustness, failed, and the box's own keys
    run: int | None = None      # evaluated: its place among the runs (1-based)
    qs: list[float] = field(default_factory=list, repr=False)   # its density under proposals 0, 1, … (a cache)

    @property
    def in_scope(self) -> bool:
        return self.candidate is not None


class Problem(Protocol):
    def draw(self, src: Source) -> tuple[Any, str | None]:
        """(candidate, None), or (None, why it is out of scope)."""

    def evaluate(self, draws: list[Draw]) -> Iterable[tuple[int, dict]]:
        """(draw index, result) for each draw: result holds ``robustness`` (NaN: the
        run says nothing, an error) and ``failed``."""


@dataclass
class Search:
    draws: list[Draw] = field(default_factory=list)
    proposals: list[Proposal] = field(default_factory=list)
    runs: int = 0

    def evaluated(self) -> list[Draw]:
        return [d for d in self.draws if d.result is not None]

    def failures(self) -> list[Draw]:
        return [d for d in self.draws if d.result is not None and d.result["failed"]]

    def first_failure_run(self) -> int | None:
        runs = [d.run for d in self.failures()]
        return min(runs) if runs else None


def search(problem: Problem, budget: int, seed: int, batch: int = 50, fit: Fit | None = None,
           adapt: bool = True, on_batch: Callable[[Search], None] | None = None,
           stop: Callable[[Search], bool] | None = None) -> Search:
    """Run ``budget`` evaluations (fewer where ``stop`` says so after a batch);
    ``adapt=False``: plain random sampling from the family (every proposal the
    uniform), the baseline on the same box."""
    fit = fit or Fit()
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    out = Search()
    prop = Proposal()
    while out.runs < budget:
        want = min(batch, budget - out.runs)
        t = len(out.proposals)
        out.proposals.append(prop)
        new: list[Draw] = []
        for _ in range(MAX_DRAWS_PER_RUN * want):
            src = prop.source(rng)
            cand, why = problem.draw(src)
            d = Draw(len(out.draws), t, src.u, src.fitted, prop.density(src.u), cand, why or "")
            out.draws.append(d)
            if d.in_scope:
                new.append(d)
                if len(new) == want:
                    break
        if not new:
            if on_batch is not None:
                on_batch(out)            # its out-of-scope draws are recorded all the same
            break                        # nothing in scope: the box cannot be searched
        for d in new:
            out.runs += 1
            d.run = out.runs
        for i, res in problem.evaluate(new):
            out.draws[i].result = res
        if on_batch is not None:
            on_batch(out)
        if stop is not None and stop(out):
            break
        if adapt:
            w_all = mixture_weights(out)
            ev = [d for d in out.evaluated() if not math.isnan(d.result["robustness"])]
            if ev:
                rho = np.array([d.result["robustness"] for d in ev])
                rho = np.where(np.array([d.result["failed"] for d in ev]), np.minimum(rho, -1e-12), rho)
                w = w_all[[d.index for d in ev]]
                prop = fit.update(prop, [d.u for d in ev], rho, w, np.array([d.iteration for d in ev]),
                                  np.array([d.fitted for d in ev]))
    return out


def mixture_weights(s: Search, upto: int | None = None) -> np.ndarray:
    """Each draw's weight 1 / Σ_t (n_t / N) q_t(u) (draws of the first ``upto``
    iterations; all by default)."""
    T = len(s.proposals) if upto is None else min(upto, len(s.proposals))
    draws = [d for d in s.draws if d.iteration < T]
    if not draws:
        return np.zeros(0)
    n_t = np.bincount([d.iteration for d in draws], minlength=T).astype(float)
    for d in draws:                      # each density computed once, as proposals are added
        d.qs.extend(s.proposals[t].density(d.u) for t in range(len(d.qs), T))
    q = np.array([d.qs[:T] for d in draws])
    return 1.0 / (q @ (n_t / len(draws)))


def estimate(s: Search, upto: int | None = None) -> dict:
    """The failure rate among in-scope draws under the box's own distribution:
    {rate, ci95, failures, runs, draws, ess}. With no failure seen, the interval is
    [0, 1 − 0.05^(1/ess)] (the zero-count bound on the effective sample)."""
    draws = [d for d in s.draws if upto is None or d.iteration < upto]
    if not draws:
        return {"rate": None, "ci95": [0.0, 1.0], "failures": 0, "runs": 0, "draws": 0, "ess": 0.0}
    w = mixture_weights(s, upto)
    rated = np.array([d.result is not None and not math.isnan(d.result["robustness"]) for d in draws])
    fail = np.array([d.result is not None and bool(d.result["failed"]) for d in draws]) & rated
    ws, wf = w * rated, w * fail
    n, b = len(draws), float(np.mean(ws))
    ess = float(ws.sum() ** 2 / np.sum(ws ** 2)) if ws.any() else 0.0
    base = {"failures": int(fail.sum()), "runs": int(rated.sum()), "draws": n, "ess": round(ess, 1)}
    if b == 0:
        return {"rate": None, "ci95": [0.0, 1.0], **base}
    r = float(np.mean(wf)) / b
    if not fail.any():
        return {"rate": 0.0, "ci95": [0.0, 1.0 - 0.05 ** (1.0 / ess)], **base}
    se = math.sqrt(float(np.mean((wf - r * ws) ** 2)) / n) / b
    return {"rate": r, "ci95": [max(0.0, r - Z95 * se), min(1.0, r + Z95 * se)], **base}
