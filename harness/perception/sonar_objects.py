"""From one period's ranges to the local obstacle models of section III-C (d_av, the
normal at Q, curvature radius, σ): the echoes grouped into objects, each object
fitted (a circle, or a flat face), and the fits checked for plausibility."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from harness.control import ObstacleModel
from harness.sensors import SonarLayout, _predicted_ranges
from harness.perception.sonar_fit import _EPS, _PROBE, CirclePrior, _fit_circle


class SonarObject(NamedTuple):
    """One object the ring echoes in one period: its model and where the model came
    from (section III-C's local model, one per object). A named tuple: one is made
    per echo group per period, and it is cheaper to make than a frozen dataclass."""

    model: ObstacleModel
    sensors: tuple                     # the ring's sensors whose echoes are this object's
    centre: np.ndarray | None = None   # fitted (or predicted) circle centre, robot frame (for drawing)
    fit: tuple | None = None           # (x = (cx, cy, log ρ), information): a plausible convex fit of this period
    tracked: bool = False              # the fit used its track's prediction as its prior
    track: int | None = None           # index of the prior (track) its echoes were associated with
    coasted: bool = False              # the model is the track's prediction: this period's fit was implausible
    rejected: bool = False             # a circle was fitted and rejected as implausible (``_plausible``)


@dataclass(frozen=True)
class SonarEstimate:
    model: ObstacleModel | None
    clusters: int                      # separate objects echoing within range
    centre: np.ndarray | None = None   # fitted circle centre, robot frame (for drawing)
    fit: tuple | None = None           # (x = (cx, cy, log ρ), information) of the returned object's circle
    tracked: bool = False              # the fit used the track's prediction as its prior
    models: tuple = ()                 # every object's model, closest first (``model`` is the first)
    objects: tuple = ()                # every object's SonarObject, in ring order
    ids: tuple = ()                    # each of ``models``' track identity (None: untracked); ObstacleTracker


def _plausible(layout: SonarLayout, cx: float, cy: float, rho: float, sigma: int) -> bool:
    """A circle the robot can stand beside: a convex obstacle (σ = +1) contains neither
    M nor any sensor (the body would be inside it, and a sensor cannot echo from
    behind its own face); a concave one (σ = −1, a curved wall around the robot)
    contains M and every sensor. A convex circle containing M would give a negative
    d_av from echoes well clear of the robot. Plain floats: this runs on every fit."""
    rc = math.hypot(cx, cy)
    if sigma > 0 and rc - rho > layout._reach:
        return True                     # the circle clears the disc that holds M and every sensor
    inside = rc < rho
    for sx, sy in layout._ring:
        if (math.hypot(cx - sx, cy - sy) < rho) != inside:
            return False                # some of the robot inside, some outside: it straddles the surface
    return inside == (sigma < 0)


#: how far inside the ring's range limits a silent sensor's expected echo must lie to
#: contradict a circle (m: the fit's d_av error, the tracker's D_SLACK)
SILENCE_SLACK = 0.1


def facing_echoes(layout: SonarLayout, cx: float, cy: float, rho: float) -> np.ndarray:
    """Each sensor's echo from a convex circle whose centre lies inside its cone (its
    nearest point faces the sensor, whatever the radius): the range to it; inf for
    a sensor whose cone the centre is not in."""
    wx, wy = cx - layout.x, cy - layout.y
    dist = np.hypot(wx, wy)
    _, _, ca, sa = layout.beam_table[:4]
    facing = ca * wx + sa * wy >= math.cos(layout.half_beam) * dist
    return np.where(facing, dist - rho, np.inf)


#: m: how far inside a cone's echoing reach a circle must come for that cone's
#: silence to contradict it (the fitted centre's error across the beam)
GRAZE_MARGIN = 0.06
#: m: the grazing rule holds for circles this near M (where eq. 14-17 and the barrier
#: act); farther, a cone spans over a metre and the fitted centre's error across it
#: exceeds the margin, so only a cone the centre lies in is sure to echo
GRAZE_WITHIN = 1.2


def grazing_echoes(layout: SonarLayout, cx: float, cy: float, rho: float, margin: float = 0.0) -> np.ndarray:
    """Each sensor's echo from a convex circle on the ring's rule (``harness.sonar_ring``:
    the nearest point in the cone whose normal lies within ``layout.cutoff`` of the
    direction back to the sensor); inf where none. The ray of the cone nearest the
    centre lies φ = max(ψ − half-beam, 0) off the centre's direction (ψ: the centre's
    bearing off the axis); it meets the circle at incidence asin(dist·sin φ / ρ), so
    it echoes when dist·sin φ ≤ ρ·sin(cutoff) − ``margin``, at range dist·cos φ −
    √(ρ² − dist² sin² φ). With the centre inside the cone (φ = 0) it always does, at
    dist − ρ, whatever the margin."""
    wx, wy = cx - layout.x, cy - layout.y
    dist = np.hypot(wx, wy)
    _, _, ca, sa = layout.beam_table[:4]
    cos_psi = np.clip((ca * wx + sa * wy) / np.maximum(dist, 1e-12), -1.0, 1.0)
    phi = np.maximum(np.arccos(cos_psi) - layout.half_beam, 0.0)
    miss = dist * np.sin(phi)
    heard = (phi == 0.0) | ((phi < 0.5 * math.pi) & (miss <= rho * math.sin(layout.cutoff) - margin))
    return np.where(heard, dist * np.cos(phi) - np.sqrt(np.maximum(rho * rho - miss * miss, 0.0)), np.inf)


def _silenced(layout: SonarLayout, r: np.ndarray, cx: float, cy: float, rho: float) -> bool:
    """Whether a silent sensor contradicts a convex circle: one that heard nothing
    though the circle would echo into its cone (``grazing_echoes``, by
    ``GRAZE_MARGIN`` inside the cone's reach; beyond ``GRAZE_WITHIN``, only where its
    centre lies in the cone) at a range well inside the ring's limits. One echo, or
    two on adjacent sensors, fit a circle of almost any radius; a large one reaches
    into cones that heard nothing, and is not the obstacle."""
    expected = grazing_echoes(layout, cx, cy, rho, GRAZE_MARGIN) if math.hypot(cx, cy) - rho <= GRAZE_WITHIN \
        else facing_echoes(layout, cx, cy, rho)
    silent = ~(np.asarray(r, float) < layout.range_max)
    # near the blanking range the slack is the range's own noise (3σ): a circle that
    # close is fitted to ranges that precise
    near = min(SILENCE_SLACK, 3.0 * layout.noise_m)
    return bool(np.any(silent & (expected - near >= layout.range_min)
                       & (expected + SILENCE_SLACK < layout.range_max)))


def _predicted_model(layout: SonarLayout, prior: CirclePrior):
    """(model, centre) of a track's predicted circle, or None where the prediction is
    itself implausible (the robot has driven into it)."""
    cx, cy, lr = (float(v) for v in prior.mean)
    rho = math.exp(lr)
    if not _plausible(layout, cx, cy, rho, 1):
        return None
    return ObstacleModel(math.hypot(cx, cy) - rho, math.atan2(-cy, -cx), rho, 1), np.array([cx, cy])


def obstacle_from_sonar(ranges: np.ndarray, layout: SonarLayout, max_radius: float = 5.0,
                        join_gap: float = 0.35, fit_within: float = 1.2,
                        prior: CirclePrior | None = None, gate_m: float = 0.1,
                        priors=(), bounds=(), merge: bool = False) -> SonarEstimate:
    """Local model of every object the ring echoes, and of the closest (section III-C).

    Echo points (on each sensor's axis) are grouped into objects by adjacency on the
    ring. Each object gets a circle fit on the sensors' beam model with a weak
    radius prior (σ = +1 when the centre lies beyond the echoes: convex, −1
    otherwise); when the fit fails or its radius exceeds ``max_radius`` the object
    is treated as flat (radius inf). Objects whose nearest echo is farther than
    ``fit_within`` from M (beyond ξ+, where the controller only needs d_av) skip the
    fit and are treated as flat. ``model`` is the object whose closest point Q is
    nearest to M (the one the paper's law uses); ``models`` every object's, closest
    first; ``objects`` each object's details.

    ``priors``: tracked obstacles' predicted circles (``ObstacleTracker``; ``prior``:
    one alone). Each is associated with at most one object, each object with at most
    one of them (``_assign``); an associated object is fitted with its prior, and
    the result stands if every echo is within ``gate_m`` of its circle and the circle
    is where the track allowed, else that object is fitted afresh.

    Implausible fits are rejected: a circle that contains M or a sensor
    (``_plausible``: the robot would be inside the obstacle), and, for a tracked
    object, a d_av outside ``bounds`` (per prior, (low, high): the odometry's
    reach since the track's last period, see ``ObstacleTracker``). A rejected
    tracked object takes its track's prediction (``coasted``), an untracked one is
    treated as flat through its echoes.

    ``merge``: groups that an associated track's circle also explains are fitted
    with it as one object, and stay one if that tracked fit is consistent. Beyond
    about 0.9 m an object's echoes on adjacent sensors lie farther apart than
    ``join_gap`` (the axes diverge by 22.5°), so one cylinder arrives as two
    single-echo groups; fitted apart they would make two tracks of one cylinder.
    """
    return _estimate(_sonar_objects(ranges, layout, max_radius, join_gap, fit_within, prior, gate_m, priors, bounds,
                                    merge))


def _estimate(objects: list, ids: list | None = None) -> SonarEstimate:
    """The estimate from one period's objects (``ids``: each one's track identity):
    ``model`` the closest's, the first of equals, as a stable sort puts it."""
    if not objects:
        return SonarEstimate(None, 0)
    order = sorted(range(len(objects)), key=lambda k: objects[k].model.d_av)
    best = objects[order[0]]
    return SonarEstimate(best.model, len(objects), best.centre, best.fit, best.tracked,
                         tuple(objects[k].model for k in order), tuple(objects),
                         tuple(ids[k] for k in order) if ids is not None else ())


def _sonar_objects(ranges: np.ndarray, layout: SonarLayout, max_radius: float = 5.0, join_gap: float = 0.35,
                   fit_within: float = 1.2, prior: CirclePrior | None = None, gate_m: float = 0.1,
                   priors=(), bounds=(), merge: bool = False, join_spread: float = 0.0) -> list:
    """Every object's ``SonarObject``, in ring order (``obstacle_from_sonar``).
    ``join_spread`` (m per m of range): adjacent echoes join when their points lie
    closer than ``join_gap`` plus it times the nearer range (the axes' divergence:
    a far cylinder in two beams' overlap is one object)."""
    r = np.asarray(ranges, float)
    valid = np.isfinite(r) & (r < layout.range_max)
    if not valid.any():
        return []
    rr = np.where(valid, r, 0.0)
    px = layout.x + rr * np.cos(layout.yaw)
    py = layout.y + rr * np.sin(layout.yaw)
    n = len(r)
    ids = np.flatnonzero(valid)
    # group consecutive echoing sensors around the ring
    groups: list[list[int]] = []
    fx, fy = px.tolist(), py.tolist()     # the same numbers as Python floats (cheaper one at a time)
    for i in ids.tolist():
        if groups and groups[-1][-1] == i - 1 and math.hypot(fx[i] - fx[i - 1], fy[i] - fy[i - 1]) \
                < join_gap + join_spread * min(rr[i], rr[i - 1]):
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    if len(groups) > 1 and groups[0][0] == 0 and groups[-1][-1] == n - 1 \
            and math.hypot(px[0] - px[n - 1], py[0] - py[n - 1]) < join_gap + join_spread * min(rr[0], rr[n - 1]):
        groups[0] = groups.pop() + groups[0]
    noise = max(layout.noise_m, 1e-3)
    if prior is not None:
        priors = (prior,)
    # each track belongs to one object at most: the one its circle predicts best
    if merge and len(priors) > 1:
        groups = _split_by_tracks(layout, groups, r, priors)
    # a track can only take another object's echoes where there are two groups or more
    assigned, extra = _assign(layout, groups, r, priors, noise, merge and len(groups) > 1) if len(priors) else ({}, {})
    pxy = np.column_stack([px, py])       # echo points; a group's rows are its points
    ring = np.hypot(px, py)               # their distances from M
    objects, merged = [], set()
    for k, g in enumerate(groups):
        if k in merged:
            continue
        t = assigned.get(k)
        if merge and k in extra:
            # the groups one track explains, as one object, if its tracked fit explains them all
            G = g + [i for e in extra[k] for i in groups[e]]
            ob = _object_model(layout, G, r, pxy, ring, t, priors, bounds, max_radius, fit_within,
                               noise, gate_m, tracked_only=True)
            if ob is not None:
                objects.append(ob)
                merged.update(extra[k])
                continue
        objects.append(_object_model(layout, g, r, pxy, ring, t, priors, bounds, max_radius, fit_within,
                                     noise, gate_m))
    return objects


def _object_model(layout: SonarLayout, g: list[int], r: np.ndarray, pxy: np.ndarray, ring: np.ndarray,
                  t: int | None, priors, bounds, max_radius: float, fit_within: float, noise: float,
                  gate_m: float, tracked_only: bool = False) -> SonarObject | None:
    """One object's model from its echoes ``g`` (``obstacle_from_sonar``; ``pxy``, ``ring``:
    every sensor's echo point and its distance from M): the tracked fit (prior ``priors[t]``) or a
    fresh one, checked for plausibility, else the track's prediction, else the flat
    surface through the echoes. ``tracked_only``: None unless the tracked fit stands."""
    idx = np.array(g)
    pts, dist, rg = pxy[idx], ring[idx], r[idx]
    tprior = priors[t] if t is not None else None
    model, centre, fit, tracked, coasted, rejected = None, None, None, False, False, False
    if float(np.min(dist)) <= fit_within:
        if tprior is not None:
            # from the prediction alone first: it is nearly always in the right basin
            for only in (True, False):
                fit = _fit_circle(layout, idx, rg, noise, tprior, prior_start_only=only)
                tracked = fit is not None and _consistent(layout, idx, rg, fit, tprior, gate_m)
                if tracked:
                    break
        verdict = _accepted(layout, fit, dist, r, t, bounds, max_radius) if tracked else None
        if not tracked or (verdict == "silenced" and _near(fit)):
            # a track whose circle the ring's silent cones contradict (a radius grown
            # while one sensor alone heard it, and drifting round the base as it
            # turns) starts again from its echoes
            if tracked_only:
                return None
            tracked, fit = False, _fit_circle(layout, idx, rg, noise)
            verdict = _accepted(layout, fit, dist, r, t, bounds, max_radius)
    elif tracked_only:
        return None
    else:
        verdict = None
    if isinstance(verdict, tuple):
        model, centre, fit = verdict
    else:
        fit, rejected = None, verdict is not None
    tracked = tracked and fit is not None
    if tracked_only and not tracked:
        return None
    if model is None and rejected and tprior is not None:
        pm = _predicted_model(layout, tprior)
        # a near prediction the silent cones contradict is not coasted on, nor one
        # farther than the echoes it was given
        if pm is not None and not (pm[0].d_av <= GRAZE_WITHIN
                                   and _silenced(layout, r, float(pm[1][0]), float(pm[1][1]), pm[0].radius)) \
                and not _behind_echoes(layout, idx, rg, pm[0].d_av, gate_m):
            (model, centre), coasted = pm, True
    if model is None:
        # flat: the plane through the echoes (one echo: normal along its sensor axis)
        if len(g) >= 2:
            nx, ny, d_av = _flat_fit(pts.tolist())
        else:
            nx, ny = -math.cos(layout.yaw[g[0]]), -math.sin(layout.yaw[g[0]])
            d_av = -(nx * float(pts[0, 0]) + ny * float(pts[0, 1]))
        model = ObstacleModel(d_av, math.atan2(ny, nx), math.inf, 1)
    return SonarObject(model, tuple(g), centre, fit, tracked, t, coasted, rejected)


def _behind_echoes(layout: SonarLayout, idx: np.ndarray, rg: np.ndarray, d_av: float, gate_m: float) -> bool:
    """Whether an obstacle model at ``d_av`` lies farther than some echo of its group
    allows: an echo at range r from a sensor at S comes from a surface point within
    |S| + r of M, and an obstacle's d_av is at most any of its points' distance from
    M. A track's prediction that far (``gate_m`` past it) is not the object echoing
    (a coasted circle behind a box's face the sensors hear at 0.2 m), and coasting
    on it would put the obstacle farther than the ring says."""
    bound = np.hypot(layout.x[idx], layout.y[idx]) + rg
    return d_av > float(np.min(bound)) + gate_m


def _near(fit) -> bool:
    """Whether a fit (centre, ρ, …) lies within ``GRAZE_WITHIN`` of M."""
    return math.hypot(float(fit[0][0]), float(fit[0][1])) - float(fit[1]) <= GRAZE_WITHIN


def _accepted(layout: SonarLayout, fit, dist: np.ndarray, r: np.ndarray, t: int | None, bounds,
              max_radius: float):
    """A fit's (model, centre, track state) where it stands; else why not: None (no fit,
    or beyond ``max_radius``: flat), "implausible" (``_plausible``, or a d_av outside
    the track's ``bounds``), "silenced" (``_silenced``)."""
    if fit is None or fit[1] > max_radius:
        return None
    c, rho, info = fit
    rc = math.hypot(*c)
    sigma = 1 if rc > float(np.mean(dist)) else -1
    d_av = rc - rho if sigma > 0 else rho - rc
    if not _plausible(layout, float(c[0]), float(c[1]), rho, sigma) \
            or not (t is None or not len(bounds) or bounds[t][0] <= d_av <= bounds[t][1]):
        return "implausible"
    if sigma > 0 and _silenced(layout, r, float(c[0]), float(c[1]), rho):
        return "silenced"
    normal = math.atan2(-c[1], -c[0]) if sigma > 0 else math.atan2(c[1], c[0])
    state = (np.array([c[0], c[1], math.log(rho)]), info) if sigma > 0 else None   # concave: no track
    return ObstacleModel(d_av, normal, rho, sigma), c, state


def _flat_fit(pts: list) -> tuple[float, float, float]:
    """The total-least-squares line through echo points ``pts`` [(x, y), …]: its unit
    normal (nx, ny), pointing from the line towards M (the origin), and M's distance
    to it. The normal is the scatter matrix's eigenvector of the smaller eigenvalue,
    in closed form (the last right singular vector of the centred points, without
    an SVD call)."""
    n = len(pts)
    mx = math.fsum(p[0] for p in pts) / n
    my = math.fsum(p[1] for p in pts) / n
    sxx = math.fsum((p[0] - mx) ** 2 for p in pts)
    syy = math.fsum((p[1] - my) ** 2 for p in pts)
    sxy = math.fsum((p[0] - mx) * (p[1] - my) for p in pts)
    phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)        # the line's direction
    nx, ny = -math.sin(phi), math.cos(phi)
    if nx * mx + ny * my > 0:
        nx, ny = -nx, -ny                              # point from the wall towards M
    return nx, ny, -(nx * mx + ny * my)


def _split_by_tracks(layout: SonarLayout, groups: list[list[int]], r: np.ndarray, priors,
                     gate_m: float = 0.1) -> list[list[int]]:
    """The groups cut where adjacent echoes belong to different objects: each echo is
    labelled with the track whose predicted circle echoes within ``gate_m`` of it
    (the nearest such), as another object's where a track's circle lies in its cone
    but farther from it, and unknown otherwise; a group is cut between two echoes of
    different known labels. Two cylinders side by side give echo points closer than ``join_gap``;
    as one group their circle fit straddles both and is rejected, and both tracks
    lose their object."""
    every = np.array([i for g in groups if len(g) > 1 for i in g], dtype=np.intp)
    if every.size == 0:
        return groups
    err = np.array([np.abs(_predicted_ranges(layout, every, p.mean[:2], math.exp(float(p.mean[2])),
                                             no_echo=np.inf) - r[every]) for p in priors])
    best, near = err.argmin(axis=0), err.min(axis=0)
    # -2: a track's circle lies in this cone but farther than gate_m from the echo (another object)
    lab = np.where(near <= gate_m, best, np.where(np.isfinite(near), -2, -1))
    label = dict(zip(every.tolist(), lab.tolist()))
    out = []
    for g in groups:
        cur, last = [g[0]], label.get(g[0], -1)
        for i in g[1:]:
            li = label[i]
            if li != -1 and last != -1 and li != last:
                out.append(cur)
                cur = []
            cur.append(i)
            last = li if li >= 0 else last
        out.append(cur)
    return out


def _scores(layout: SonarLayout, groups: list[list[int]], r: np.ndarray, prior: CirclePrior, noise: float,
            gate_m: float = 0.2, n_sigma: float = 3.0, need_echo: bool = False) -> list[float]:
    """How well each group's echoes agree with the prior's circle: the mean squared
    normalised innovation where every echo lies within max(``gate_m``,
    ``n_sigma``·spread) of the range the circle predicts (spread: the innovation's,
    H P Hᵀ + σ²), inf where one does not. 0.2 m admits an echo grazing a cone's
    edge, whose range moves with the circle far more than a linearised spread says;
    section III-C's obstacles stand at least 2 d+ apart, so it cannot confuse two of
    them. ``need_echo`` (several tracks): inf also where the circle lies in none of the
    group's cones. A cone the circle misses has the fit's surrogate range, whose
    spread (its slope is ``_MISS_SLOPE``) gates nearly any echo: alone, it would let a
    track take a single far echo of another cylinder over its own cylinder's three."""
    eps = _EPS
    X = prior.mean[None, :] + _PROBE
    P = np.linalg.inv(prior.S.T @ prior.S) if prior.P is None else prior.P
    # every group's sensors in one evaluation (element by element, the same numbers),
    # the gate and the normalised innovations too; the groups then in plain floats
    every = np.array([i for g in groups for i in g], dtype=np.intp)
    pred_all = _predicted_ranges(layout, every, X[:, :2], np.exp(X[:, 2]))
    H = (pred_all[1:] - pred_all[0]).T / eps
    spread = np.sqrt(np.einsum("ij,jk,ik->i", H, P, H) + noise * noise)
    innov = np.abs(pred_all[0] - r[every])
    ok_all = (innov <= np.maximum(gate_m, n_sigma * spread)).tolist()
    z_all = ((innov / spread) ** 2).tolist()
    if need_echo:               # which sensors' cones the circle lies in
        echo_all = np.isfinite(_predicted_ranges(layout, every, X[0, :2], math.exp(X[0, 2]), no_echo=np.inf)).tolist()
    out = []
    k0 = 0
    for g in groups:
        k1 = k0 + len(g)
        ok = all(ok_all[k0:k1])
        if ok and need_echo:
            ok = any(echo_all[k0:k1])
        out.append(math.fsum(z_all[k0:k1]) / len(g) if ok else math.inf)
        k0 = k1
    return out


def _assign(layout: SonarLayout, groups: list[list[int]], r: np.ndarray, priors, noise: float,
            need_echo: bool = False):
    """({group index: prior index}, {group index: [further group indices]}): each prior to
    at most one group and each group to at most one prior, the best-agreeing pairs
    first (greedy on ``_scores``; ties in ring order), so with one prior it is the
    best-agreeing gated group (section III-C's single obstacle). Greedy rather than
    optimal: two tracks that both gate one group are two circles within 0.2 m of the
    same echoes, and the better explanation should win it. The second map: groups left over that an assigned
    prior also explains, candidates for the same object (``obstacle_from_sonar``'s
    ``merge``)."""
    scores = [_scores(layout, groups, r, p, noise, need_echo=need_echo) for p in priors]
    if len(scores) == 1:                 # one track (section III-C's case): no pairs to rank
        row = scores[0]
        best = min(range(len(row)), key=row.__getitem__)
        if row[best] == math.inf:
            return {}, {}
        rest = [gi for gi, v in enumerate(row) if v < math.inf and gi != best]
        return {best: 0}, ({best: sorted(rest, key=row.__getitem__)} if rest else {})
    pairs = sorted((s, gi, t) for t, row in enumerate(scores) for gi, s in enumerate(row) if s < math.inf)
    out, used = {}, {}
    for _, gi, t in pairs:
        if gi not in out and t not in used:
            out[gi] = t
            used[t] = gi
    extra: dict = {}
    for _, gi, t in pairs:
        if gi not in out and t in used and not any(gi in v for v in extra.values()):
            extra.setdefault(used[t], []).append(gi)
    return out, extra


def _consistent(layout: SonarLayout, idx: np.ndarray, r: np.ndarray, fit, prior: CirclePrior, gate_m: float,
                max_mahalanobis: float = 4.0) -> bool:
    """The tracked fit explains every echo (within ``gate_m``) and lies where the track
    said it could (Mahalanobis distance from the prediction; 4 ≈ χ²₃ at 99.9 %). The
    test is on the fit, not on the innovations: an echo grazing a cone's edge moves
    with the circle too non-linearly for a linearised gate."""
    c, rho, _ = fit
    x = np.array([c[0], c[1], math.log(rho)])
    pred = _predicted_ranges(layout, idx, c, rho)
    return bool(np.all(np.abs(pred - r) <= gate_m)) and float(np.linalg.norm(prior.S @ (x - prior.mean))) <= max_mahalanobis
