"""Draws as a function of uniform numbers, and the search's proposal over them.

A family draws its scenario from a generator by ``uniform(lo, hi)`` and
``integers(...)`` calls (harness.campaign.dist). ``Source`` answers those calls
from a sequence u_0, u_1, … in [0, 1): call k takes u_k, so under u ~ U[0, 1)^∞
a scenario has exactly the family's own distribution, and a search that moves the
u's moves the draws within the family's keys and bounds.

``Proposal`` is the density the search samples u from: a defensive mixture
q(u) = α + (1 − α) Π_k β_k(u_k) of the uniform (α) and a product of Beta densities
(coordinates it has not fitted stay uniform). A draw's
likelihood ratio against the family is 1 / q(u) over the coordinates it consumed,
bounded by 1 / α whatever the fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SIGMA_MIN = 0.01          # a fitted coordinate's narrowest spread: the search never freezes one


class Source:
    """A generator's ``uniform`` and ``integers`` answered from u_0, u_1, … (the ones
    recorded in ``u``): from ``draw_u`` as they are asked for, or from a recorded
    sequence (``replay``)."""

    def __init__(self, draw_u=None, replay=None, fitted: bool = False):
        self._draw = draw_u
        self.fitted = fitted            # drawn from a proposal's fitted part (not its uniform share)
        self._replay = list(replay) if replay is not None else None
        self.u: list[float] = []

    def _next(self) -> float:
        k = len(self.u)
        if self._replay is not None:
            if k >= len(self._replay):
                raise IndexError(f"the recorded draw has {len(self._replay)} numbers; this one asks for more")
            x = float(self._replay[k])
        else:
            x = float(self._draw(k))
        self.u.append(x)
        return x

    def random(self) -> float:
        return self._next()

    def uniform(self, low: float = 0.0, high: float = 1.0) -> float:
        return low + self._next() * (high - low)

    def integers(self, low: int, high: int | None = None) -> int:
        """A whole number in [low, high) (numpy's convention; one argument: [0, low))."""
        if high is None:
            low, high = 0, low
        n = int(high) - int(low)
        return int(low) + min(int(self._next() * n), n - 1)


def _log_beta_pdf(x: float, a: float, b: float) -> float:
    x = min(max(x, 1e-12), 1.0 - 1e-12)
    return ((a - 1) * math.log(x) + (b - 1) * math.log1p(-x)
            + math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b))


@dataclass(frozen=True)
class Proposal:
    """α and each fitted coordinate's Beta(a, b) (NaN: that coordinate uniform). A Beta
    is fitted by its moments, so a coordinate whose elites are spread uniformly fits
    Beta(1, 1), the uniform itself: a coordinate that does not matter does not narrow
    (a normal truncated to [0, 1) fitted by its spread would, at every step). The
    family's own distribution is ``Proposal()`` (nothing fitted)."""

    a: tuple[float, ...] = ()
    b: tuple[float, ...] = ()
    alpha: float = 1.0

    @property
    def fitted(self) -> bool:
        return self.alpha < 1.0 and any(math.isfinite(x) for x in self.a)

    def _coord(self, k: int):
        if k < len(self.a) and math.isfinite(self.a[k]):
            return self.a[k], self.b[k]
        return None

    def density(self, u) -> float:
        """q(u) over the coordinates of ``u`` (a draw's consumed prefix)."""
        if not self.fitted:
            return 1.0
        log = 0.0
        for k, x in enumerate(u):
            c = self._coord(k)
            if c is not None:
                log += _log_beta_pdf(x, *c)
        return self.alpha + (1.0 - self.alpha) * math.exp(min(log, 700.0))

    def moments(self, k: int) -> tuple[float, float]:
        """Coordinate k's mean and spread under the product part (the uniform's when unfitted)."""
        c = self._coord(k)
        if c is None:
            return 0.5, math.sqrt(1 / 12)
        a, b = c
        return a / (a + b), math.sqrt(a * b / ((a + b) ** 2 * (a + b + 1)))

    def source(self, rng: np.random.Generator) -> Source:
        """A Source whose u's follow this proposal (its mixture component drawn first)."""
        if not self.fitted or rng.random() < self.alpha:
            return Source(lambda k: rng.random())

        def draw(k: int) -> float:
            c = self._coord(k)
            if c is None:
                return rng.random()
            return min(float(rng.beta(*c)), math.nextafter(1.0, 0.0))
        return Source(draw, fitted=True)


@dataclass
class Fit:
    """The cross-entropy update's settings: the proposal after a batch is fitted to
    the elite draws (the failures once there are enough, else the lowest-robustness
    share), each weighted by its likelihood ratio, then smoothed toward the previous."""

    elite: float = 0.1              # the share of the latest batch taken as elite (before failures)
    min_elite: int = 5              # at least this many elites before a fit
    alpha: float = 0.2              # the uniform's share in every fitted proposal
    smoothing: float = 0.7          # the new fit's share against the previous one's
    sigma_min: float = SIGMA_MIN
    # how far elites must differ from chance for a coordinate to narrow: boldly while
    # searching (a wrong narrowing is undone once failures are found), strictly on the
    # failures (what the estimate's proposal rests on)
    z_search: float = 1.0
    z_failures: float = 2.5

    def update(self, prev: Proposal, us: list[list[float]], rho: np.ndarray, w: np.ndarray,
               iteration: np.ndarray, fitted: np.ndarray | None = None) -> Proposal:
        """The next proposal from every draw evaluated so far: u's, robustness, the
        likelihood ratio against the family of each, the iteration that drew each and
        whether from its proposal's fitted part (``Source.fitted``).

        Before ``min_elite`` failures: the latest batch's lowest-robustness share,
        unweighted, against the batch itself (the classic cross-entropy step). After:
        the failures, weighted by their likelihood ratio (so the fit estimates the
        optimal density p·1{fail}/P), against the family's uniform. A coordinate is
        narrowed only where its elites differ from their reference by more than
        chance (``_matters``); one that does not matter keeps the previous proposal's
        law before failures, and goes back to the uniform after, so that the estimate
        does not lose the failure region's extent along it."""
        fails = np.flatnonzero(rho < 0)
        searching = len(fails) < self.min_elite
        if fitted is None:
            fitted = np.zeros(len(rho), bool)
        if not searching:
            # against the draws of the batches that found them, from the same part of the
            # mixture (the uniform share's draws would make any narrowed coordinate look
            # as if it mattered)
            same = np.isin(iteration, iteration[fails])
            ref = np.flatnonzero(same & (fitted[:, None] == fitted[fails][None, :]).any(axis=1))
            elites = fails
        else:
            ref = np.flatnonzero(iteration == iteration.max())
            if len(ref) < self.min_elite:
                return prev
            n_el = max(self.min_elite, int(math.ceil(self.elite * len(ref))))
            elites = ref[np.argsort(rho[ref], kind="stable")[:n_el]]
        K = max(len(us[i]) for i in elites)
        a, b = [], []
        for k in range(K):
            ab = self._coordinate(prev, k, us, elites, ref, w, searching)
            a.append(ab[0])
            b.append(ab[1])
        return Proposal(tuple(a), tuple(b), self.alpha)

    def _coordinate(self, prev: Proposal, k: int, us, elites, ref, w, searching: bool) -> tuple[float, float]:
        """Coordinate k's Beta (a, b) in the next proposal (NaN, NaN: uniform)."""
        keep = prev._coord(k) or (math.nan, math.nan)
        idx = [i for i in elites if len(us[i]) > k]
        if len(idx) < self.min_elite:
            return keep if searching else (math.nan, math.nan)
        x = np.array([us[i][k] for i in idx])
        r = [i for i in ref if len(us[i]) > k]
        # whether it matters: the elites against the draws they were chosen from, both
        # as sampled (unweighted), so that a coordinate the search narrowed by chance
        # shows no difference and goes back to the uniform
        m, sd, n = _moments(x, np.ones(len(idx)))
        r_m, r_sd, _ = _moments(np.array([us[i][k] for i in r]), np.ones(len(r)))
        if not _matters(m, sd, n, r_m, r_sd, self.z_search if searching else self.z_failures):
            return keep if searching else (math.nan, math.nan)
        if not searching:                   # the fit: failures weighted by their likelihood ratio
            m, sd, _ = _moments(x, w[idx])
        m0, sd0 = prev.moments(k)                       # smoothed toward the previous proposal
        m = min(max(self.smoothing * m + (1 - self.smoothing) * m0, 1e-3), 1 - 1e-3)
        sd = self.smoothing * sd + (1 - self.smoothing) * sd0
        sd = min(max(sd, self.sigma_min), math.sqrt(m * (1 - m)) * 0.999)
        c = m * (1 - m) / sd ** 2 - 1                   # the Beta of that mean and spread
        return m * c, (1 - m) * c


def _moments(x: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """Weighted mean, spread and the weights' effective sample size."""
    w = w / w.sum()
    m = float(np.sum(w * x))
    return m, float(math.sqrt(max(np.sum(w * (x - m) ** 2), 0.0))), float(1.0 / np.sum(w ** 2))


def _matters(m: float, sd: float, n: float, r_m: float, r_sd: float, z: float) -> bool:
    """Whether elites of mean ``m`` and spread ``sd`` (effective size ``n``) differ from
    a random subset of their reference (mean ``r_m``, spread ``r_sd``) by more than
    ``z`` standard errors, in their mean or their spread."""
    if n < 2:
        return False
    return abs(m - r_m) > z * r_sd / math.sqrt(n) or sd < r_sd * (1 - z / math.sqrt(2 * n))
