"""Obstacle tracks carried through the odometry from one period to the next, so each
sonar fit starts from everything the earlier echoes said."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from harness.perception.sonar_fit import CirclePrior, _cholesky3, _inv3_spd
from harness.control import ObstacleModel
from harness.perception.sonar_objects import (SonarEstimate, SonarObject, _estimate, _sonar_objects,
                                              facing_echoes, obstacle_from_sonar)
from harness.sensors import SonarLayout, beam_ranges


@dataclass(eq=False)
class _Track:
    """One tracked obstacle: its circle at its last fit, in the robot frame of then."""

    id: int
    x: np.ndarray                      # (cx, cy, log ρ)
    info: np.ndarray                   # information matrix of x
    odo: tuple                         # (l, heading) of the odometry at that fit
    d_av: float                        # d_av then (the odometry gate's reference)
    misses: int = 0                    # periods since, without a fit
    unheard: bool = False              # no echo this period, where the ring cannot hear it (``_unheard``)


def _motion(odo: tuple, l: float, heading: float) -> tuple:
    """(Δl, Δθ, (dx, dy)) since odometry ``odo``: an arc of length Δl turning by Δθ,
    whose chord (dx, dy) lies along the mean heading (in the frame of then)."""
    dl, dth = l - odo[0], heading - odo[1]
    chord = dl * (math.sin(0.5 * dth) / (0.5 * dth) if abs(dth) > 1e-9 else 1.0)
    return dl, dth, (chord * math.cos(0.5 * dth), chord * math.sin(0.5 * dth))


def _carried(t: _Track, l: float, heading: float) -> tuple:
    """A track's circle (cx, cy, ρ) carried to the current odometry by the base's rigid
    motion (``ObstacleTracker._moved``'s mean, in plain floats)."""
    _, dth, (dx, dy) = _motion(t.odo, l, heading)
    x, y = float(t.x[0]) - dx, float(t.x[1]) - dy
    c, s = math.cos(dth), math.sin(dth)
    return c * x + s * y, -s * x + c * y, math.exp(float(t.x[2]))


def _d_carried(t: _Track, l: float, heading: float) -> float:
    """The carried circle's d_av."""
    cx, cy, rho = _carried(t, l, heading)
    return math.hypot(cx, cy) - rho


def _disjoint(tracks: list, l: float, heading: float) -> list:
    """The tracks less any whose circle overlaps an older one's (both carried to the
    current odometry): solid obstacles do not overlap, so two such tracks are one
    obstacle seen twice, and the younger (the higher identity) goes."""
    circles = [_carried(t, l, heading) for t in tracks]
    keep = []
    for k in sorted(range(len(tracks)), key=lambda k: tracks[k].id):
        xk, yk, rk = circles[k]
        if all(math.hypot(xk - circles[j][0], yk - circles[j][1]) >= rk + circles[j][2] for j in keep):
            keep.append(k)
    return [tracks[k] for k in sorted(keep)]


def layout_at(layout: SonarLayout, l_then: np.ndarray, heading_then: np.ndarray, l: float,
              heading: float) -> SonarLayout:
    """The ring's sensors where each took its reading, in the current robot frame:
    sensor i fired at odometry (l_then[i], heading_then[i]), and the base has moved
    since by the arc ``_motion`` gives (the frame of then → now: Rt (p − d))."""
    dl, dth = l - np.asarray(l_then, float), heading - np.asarray(heading_then, float)
    half = 0.5 * dth
    with np.errstate(invalid="ignore", divide="ignore"):
        sinc = np.where(np.abs(dth) > 1e-9, np.sin(half) / half, 1.0)
    chord = dl * sinc
    px, py = layout.x - chord * np.cos(half), layout.y - chord * np.sin(half)
    c, s = np.cos(dth), np.sin(dth)
    return replace(layout, x=c * px + s * py, y=-s * px + c * py, yaw=layout.yaw - dth)


class ObstacleTracker:
    """Carries every nearby obstacle's circle from one period to the next (obstacles
    are static), so each fit starts from everything the earlier echoes said.

    A single period's fit rests on 2–4 echoes from 30° beams: its centre, and so the
    normal at Q, can swing from one period to the next, and the avoidance law turns
    the base with it. Each track's
    circle is moved through the odometry's motion since its last fit (an arc of
    length Δl turning by Δθ), its covariance grown by the odometry's error,
    and used as the prior of the next fit of the object that agrees with it: a MAP
    update, the iterated-EKF step for a static landmark.

    Several obstacles (section III-C assumes one at a time; clutter has several
    within d+). A track is born from every plausible convex fit of an
    object within ``within`` of M (d+), and of the closest object wherever it is
    fitted (the paper's law uses it, and its track must be settled before it
    enters ξ+). Each track keeps an integer identity for its life. Echo groups and
    tracks are associated one to one (``_assign``). A track that gets no fit in a
    period (no echoes, an implausible fit, a flat object) is carried on its
    odometry alone and dies after ``max_misses`` such periods in a row; while its
    object echoes, it reports the prediction (``coasted``), never a model of an
    object that gave no echo this period (``models`` has only echoing objects).

    The odometry gate: obstacles are static, so the distance from M to one changes
    by at most the path M drove, |Δl| (the chord of an arc is no longer than the
    arc), since its track's last fit. A tracked object's d_av outside d_last ± (|Δl|
    + ``D_SLACK``) is rejected. ``D_SLACK`` = 0.1 m is twice the worst single-scan
    d_av error on PyBullet's ring (4.4 cm, low and wide cylinders at 0.3–0.7 m), and
    small against the jump to an implausible fit (a convex circle containing M, whose
    d_av is negative).

    ``within=None``: only the closest object's track, dropped as soon as that object
    gets no fit (section III-C's one obstacle).
    ``fit_within``: no object farther from M is fitted (``obstacle_from_sonar``), so
    no track is kept beyond it. ``retain_sigma`` (m; None: none): a track dropped
    (beyond ``fit_within``, or after its misses) is retained, carried on its
    odometry alone, while the odometry's position error since its last fit stays
    below it; ``circles`` reports the live and the retained tracks (occluders lie
    farther than obstacles, ``harness.perception.sonar_occluder``). Retained
    tracks take no part in the fits: ``models`` and ``model`` are those without
    retention. ``join_spread``: ``_sonar_objects``'s (0: the echo groups of ``join_gap``).
    Without odometry heading (a backend that gives none) nothing is carried.
    ``x``, ``info``, ``odo``: the closest object's track (None when it has none),
    what ``predicted`` moves.
    """

    #: odometry error per period: a fixed part (wheel slip) and parts proportional to
    #: the distance driven and the angle turned (m, m/m, rad/rad)
    SIGMA_FIXED = 0.005
    SIGMA_PER_M = 0.05
    SIGMA_PER_RAD = 0.05
    SIGMA_LOG_RADIUS = 0.02
    #: the odometry gate's allowance for the fit's own d_av error (m)
    D_SLACK = 0.1
    #: two consecutive firings of a sensor confirm an echo when they agree within this
    #: and the base's motion between them (m)
    CONFIRM_M = 0.1
    #: a track the ring cannot hear (between two cones, under the blanking range) is
    #: carried on the odometry alone while the odometry's error stays within this (m)
    COAST_SIGMA = 0.1
    #: obstacle_from_sonar's fit_within: no object farther is fitted, so no track is kept there
    FIT_WITHIN = 1.2

    def __init__(self, layout: SonarLayout, within: float | None = 0.70, max_misses: int = 2,
                 fit_within: float = FIT_WITHIN, retain_sigma: float | None = None, join_spread: float = 0.0):
        self.layout = layout
        self.within = within
        self.max_misses = max_misses if within is not None else 0
        self.fit_within = fit_within
        self.retain_sigma = retain_sigma
        self.join_spread = join_spread
        self._next_id = 0
        self.reset()

    def reset(self) -> None:
        self.tracks: list[_Track] = []
        self.retained: list[_Track] = []       # dropped tracks kept for ``circles`` (``retain_sigma``)
        self.x: np.ndarray | None = None       # (cx, cy, log ρ), robot frame at the last fit
        self.info: np.ndarray | None = None
        self.odo: tuple[float, float] | None = None
        self._firing = None                    # each sensor's latest firing: stamp, range, l, heading
        self._before = None                    # and the one before: range, l, heading (``_confirmed``)
        self.confirmed = None                  # this period's readings less the unconfirmed echoes
        self._new = None                       # which of them are of a new firing

    def predicted(self, l: float, heading: float) -> CirclePrior | None:
        """The closest object's track's circle in the current robot frame, as a prior."""
        if self.x is None or self.odo is None:
            return None
        return self._moved(self.x, self.info, self.odo, l, heading)

    def _moved(self, x: np.ndarray, info: np.ndarray, odo: tuple, l: float, heading: float) -> CirclePrior:
        """A track's circle (x, info at odometry ``odo``) in the current robot frame:
        the mean moved by the base's rigid motion, the covariance A P Aᵀ grown by the
        odometry's error. In plain floats (3 × 3: numpy's per-call cost outweighs the
        arithmetic, and this runs for every track every period); ``_moved_np``, numpy's LAPACK, where
        a matrix is not safely positive definite, for its exact outcome."""
        dl, dth, (dx, dy) = _motion(odo, l, heading)
        c, s = math.cos(dth), math.sin(dth)
        x0, x1 = float(x[0]) - dx, float(x[1]) - dy
        m0, m1 = c * x0 + s * x1, -s * x0 + c * x1          # Rt (x − d), Rt: previous frame → current
        J = info.tolist()
        P0 = _inv3_spd([[J[0][0] + 1e-9, J[0][1], J[0][2]], [J[1][0], J[1][1] + 1e-9, J[1][2]],
                        [J[2][0], J[2][1], J[2][2] + 1e-9]])
        if P0 is None:
            return self._moved_np(x, info, odo, l, heading)
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = P0
        # A P Aᵀ, A = diag(Rt, 1)
        q00 = c * c * p00 + 2 * c * s * p01 + s * s * p11
        q01 = -c * s * p00 + (c * c - s * s) * p01 + c * s * p11
        q11 = s * s * p00 - 2 * c * s * p01 + c * c * p11
        q02, q12 = c * p02 + s * p12, -s * p02 + c * p12
        sp = self._odometry_sigma(dl, dth, math.hypot(m0, m1))
        P = [[q00 + sp * sp, q01, q02], [q01, q11 + sp * sp, q12], [q02, q12, p22 + self.SIGMA_LOG_RADIUS ** 2]]
        Jn = _inv3_spd(P)
        L = _cholesky3(Jn) if Jn is not None else None
        if L is None:
            return self._moved_np(x, info, odo, l, heading)
        S = [[L[0][0], L[1][0], L[2][0]], [0.0, L[1][1], L[2][1]], [0.0, 0.0, L[2][2]]]
        return CirclePrior(np.array([m0, m1, float(x[2])]), np.array(S), np.array(P))

    def _moved_np(self, x: np.ndarray, info: np.ndarray, odo: tuple, l: float, heading: float) -> CirclePrior:
        """``_moved`` through numpy's LAPACK (its LinAlgError where P is singular)."""
        dl, dth, d = _motion(odo, l, heading)
        d = np.array(d)
        c, s = math.cos(dth), math.sin(dth)
        Rt = np.array([[c, s], [-s, c]])            # previous robot frame → current one
        m = Rt @ (x[:2] - d)
        mean = np.array([m[0], m[1], x[2]])
        A = np.eye(3)
        A[:2, :2] = Rt
        P = A @ np.linalg.inv(info + 1e-9 * np.eye(3)) @ A.T
        sp = self._odometry_sigma(dl, dth, float(np.hypot(*mean[:2])))
        P = P + np.diag([sp * sp, sp * sp, self.SIGMA_LOG_RADIUS ** 2])
        return CirclePrior(mean, np.linalg.cholesky(np.linalg.inv(P)).T, P)

    def _odometry_sigma(self, dl: float, dth: float, rc: float) -> float:
        """The odometry's position error over a motion (Δl, Δθ), at a centre rc from M."""
        return self.SIGMA_FIXED + self.SIGMA_PER_M * abs(dl) + self.SIGMA_PER_RAD * abs(dth) * rc

    def __call__(self, ranges: np.ndarray, l: float, heading: float | None,
                 layout: SonarLayout | None = None, stamps: np.ndarray | None = None) -> SonarEstimate:
        """One period's estimate from the ring's ``ranges`` at odometry (l, heading);
        ``layout``: where each reading was taken from in the current robot frame
        (``layout_at``), when the readings were not all taken now; ``stamps``: each
        reading's firing time (None: every reading is a new firing)."""
        layout = self.layout if layout is None else layout
        if heading is None:
            self.reset()
            return obstacle_from_sonar(ranges, layout)
        l, heading = float(l), float(heading)
        heard = np.asarray(ranges, float)
        ranges = self.confirmed = self._confirmed(heard, stamps, l, heading, layout)
        before = self.tracks
        if self.within is not None:     # a track carried beyond fit_within cannot be fitted again: it goes
            self.tracks = [t for t in self.tracks if _d_carried(t, l, heading) <= self.fit_within]
        priors = [self._moved(t.x, t.info, t.odo, l, heading) for t in self.tracks]
        bounds = [(t.d_av - abs(l - t.odo[0]) - self.D_SLACK, t.d_av + abs(l - t.odo[0]) + self.D_SLACK)
                  for t in self.tracks]
        objects = _sonar_objects(ranges, layout, fit_within=self.fit_within, priors=priors, bounds=bounds,
                                 merge=self.within is not None, join_spread=self.join_spread)
        ids = self._update(objects, l, heading, heard, layout)
        for t in self.tracks:                   # tracks the ring cannot hear now: their carried circle
            if t.unheard:
                cx, cy, rho = _carried(t, l, heading)
                objects.append(SonarObject(ObstacleModel(math.hypot(cx, cy) - rho, math.atan2(-cy, -cx), rho, 1),
                                           (), np.array([cx, cy]), coasted=True))
                ids.append(t.id)
        est = _estimate(objects, ids)
        if self.retain_sigma is not None:
            self._retain(before, l, heading)
        return est

    def _confirmed(self, r: np.ndarray, stamps, l: float, heading: float, layout: SonarLayout) -> np.ndarray:
        """The readings with the unconfirmed echoes held back (as no echo): an echo
        stands when its sensor's firing before agreed with it (within ``CONFIRM_M``
        and the motion between the two firings), when a neighbour on the ring hears
        the same range (within ``CONFIRM_M``), or when a track explains it. A
        crosstalk or multipath echo is one firing's accident and rarely repeats; an
        obstacle echoes firing after firing (the consecutive-readings test of rapid
        firing schemes such as Borenstein and Koren's EERUF)."""
        n = len(r)
        if self._firing is None or len(self._firing[0]) != n:
            self._firing = [np.full(n, np.nan), np.full(n, np.inf), np.full(n, np.nan), np.full(n, np.nan)]
            self._before = [np.full(n, np.inf), np.full(n, np.nan), np.full(n, np.nan)]
        t_f, r_f, l_f, h_f = self._firing
        new = np.ones(n, bool) if stamps is None else ~(np.asarray(stamps, float) == t_f)
        for b, f in zip(self._before, (r_f, l_f, h_f)):
            b[new] = f[new]
        t_f[new] = np.nan if stamps is None else np.asarray(stamps, float)[new]
        r_f[new], l_f[new], h_f[new] = r[new], l, heading
        self._new = new
        r_b, l_b, h_b = self._before
        with np.errstate(invalid="ignore"):
            tol = self.CONFIRM_M + np.abs(l_f - l_b) + layout._reach * np.abs(h_f - h_b)
            ok = np.abs(r - r_b) <= tol
            # or a neighbour's latest echo at the same range: one surface in two cones
            prev, succ = np.concatenate([r[-1:], r[:-1]]), np.concatenate([r[1:], r[:1]])     # the ring's neighbours
            ok |= (np.abs(r - prev) <= self.CONFIRM_M) | (np.abs(r - succ) <= self.CONFIRM_M)
        if self.tracks:
            expected = beam_ranges(layout, [_carried(t, l, heading) for t in self.tracks])
            with np.errstate(invalid="ignore"):
                ok |= np.abs(r - expected) <= self.D_SLACK
        return np.where(np.isfinite(r) & ~ok, np.inf, r)

    def _sigma_since(self, t: _Track, l: float, heading: float) -> float:
        """The odometry's position error of a track's centre since its last fit."""
        dl, dth, _ = _motion(t.odo, l, heading)
        cx, cy, _ = _carried(t, l, heading)
        return self._odometry_sigma(dl, dth, math.hypot(cx, cy))

    def _retain(self, before: list, l: float, heading: float) -> None:
        """The tracks this period dropped join the retained ones; those whose
        odometry error has grown past ``retain_sigma`` go."""
        alive = {id(t) for t in self.tracks}
        gone = [t for t in before if id(t) not in alive]
        self.retained = [t for t in self.retained + gone if self._sigma_since(t, l, heading) <= self.retain_sigma]

    def circles(self, l: float, heading: float) -> list[tuple]:
        """Every tracked obstacle's circle (cx, cy, ρ) carried to the current odometry:
        the live tracks', then the retained ones' (the least uncertain first) that
        overlap none before them (one obstacle tracked twice: the live track, or the
        later fit, stands)."""
        return [c for _, c in self.identified_circles(l, heading)]

    def identified_circles(self, l: float, heading: float) -> list[tuple[int, tuple]]:
        """``circles`` with each one's track identity: (id, (cx, cy, ρ))."""
        out = [(t.id, _carried(t, l, heading)) for t in self.tracks]
        for t in sorted(self.retained, key=lambda t: self._sigma_since(t, l, heading)):
            x, y, r = _carried(t, l, heading)
            if all(math.hypot(x - cx, y - cy) >= r + cr for _, (cx, cy, cr) in out):
                out.append((t.id, (x, y, r)))
        return out

    def _unheard(self, t: _Track, ranges: np.ndarray, layout: SonarLayout, l: float, heading: float) -> bool:
        """Whether a track that got no echo this period lies where the ring cannot hear
        it: no sensor faces its carried circle (its centre inside the cone) well
        within range (not within the fit's error of the blanking range or of
        range_max) and fired anew this period, or every sensor that does reads a
        nearer echo (something in front of it). An echo
        expected and missing (a reading farther than the circle, or none) is evidence
        that the object is not there. Kept so only while the odometry's error since
        the track's last fit stays within ``COAST_SIGMA``."""
        cx, cy, rho = _carried(t, l, heading)
        dl, dth, _ = _motion(t.odo, l, heading)
        if self._odometry_sigma(dl, dth, math.hypot(cx, cy)) > self.COAST_SIGMA:
            return False
        # the sensors facing the circle's centre (it lies inside their cone): their
        # echo would come from its nearest point, whatever its fitted radius; a cone
        # that only grazes a circle whose radius is uncertain proves nothing
        expected = facing_echoes(layout, cx, cy, rho)
        # an echo expected within D_SLACK (the fit's error) of a range limit may lie
        # beyond it: its absence says nothing
        hears = (expected - self.D_SLACK >= layout.range_min) & (expected + self.D_SLACK < layout.range_max)
        hears &= self._new              # a reading of an earlier firing, already weighed, is no news
        return not np.any(hears & ~(np.asarray(ranges, float) < expected - self.D_SLACK))

    def _update(self, objects: list, l: float, heading: float, ranges: np.ndarray, layout: SonarLayout) -> list:
        """Tracks updated, born and dropped from one period's objects; each object's
        track identity (None: untracked)."""
        if not objects and not self.tracks:
            self.x = self.info = self.odo = None
            return []
        old, keep, ids = self.tracks, [], [None] * len(objects)
        seen = [False] * len(old)
        closest = min(range(len(objects)), key=lambda k: objects[k].model.d_av) if objects else -1
        primary = None
        for k, ob in enumerate(objects):
            t = old[ob.track] if ob.track is not None else None
            if t is not None:
                seen[ob.track] = True
            if ob.fit is not None:
                if t is None:
                    if k != closest and (self.within is None or ob.model.d_av > self.within):
                        continue
                    t = _Track(self._next_id, *ob.fit, (l, heading), ob.model.d_av)
                    self._next_id += 1
                else:
                    t.x, t.info = ob.fit
                    t.odo, t.d_av, t.misses = (l, heading), ob.model.d_av, 0
            elif t is not None and not (self.within is not None and self._unheard(t, ranges, layout, l, heading)):
                t.misses += 1           # (echoes it cannot have given, associated with it, are no miss)
            if t is None or t.misses > self.max_misses or (self.within is None and k != closest):
                continue
            keep.append(t)
            ids[k] = t
            if k == closest:
                primary = t
        for t in keep:
            t.unheard = False
        if self.within is not None:
            for t, s in zip(old, seen):
                if s:
                    continue
                t.unheard = self._unheard(t, ranges, layout, l, heading)
                if t.unheard:
                    keep.append(t)
                elif t.misses < self.max_misses:
                    t.misses += 1
                    keep.append(t)
        if len(keep) > 1:
            keep = _disjoint(keep, l, heading)
            alive = {id(t) for t in keep}
            ids = [t if t is not None and id(t) in alive else None for t in ids]
            if primary is not None and id(primary) not in alive:
                primary = None
        self.tracks = keep
        if primary is None:
            self.x = self.info = self.odo = None
        else:
            self.x, self.info, self.odo = primary.x, primary.info, primary.odo
        return [None if t is None else t.id for t in ids]
