"""A run's robustness: a signed distance to failure, continuous, from its summary.

Each component is a margin scaled so that 1 is a comfortable one and 0 the edge of
a failure; the run's robustness is the smallest. Its sign is the outcome's: each
failure class holds its own component at or below 0 where the continuous margin did
not already cross it (a contact reported at 1 mm of computed clearance, a point lost
by the detector while truth still has it in view) below −1e-9, so ``robustness < 0`` for every
failure and ``>= 0`` for every success. A search (``harness falsify``) minimises it.

- ``rho_clearance``: the body's least clearance to an obstacle over 0.10 m (the
  clutter family's gaps leave about that much beside the robot); ≤ 0 at a contact.
- ``rho_convergence``: the settled feature error's margin (success_px − e) /
  (success_px + e), in (−1, 1], and, for a run that converged, the share of the
  duration left when the error came within success_px for good; −1 without a settled
  error (a point not seen at the end).
- ``rho_visibility``: with ``occlusion: avoid`` (the paper's, where leaving the image
  or an occlusion is a failure) the true points' nearest approach to the image's edge
  over 100 px (negative outside it), and the share of periods occluded, negated, once
  one is; with ``accept`` or ``both`` (hidden points estimated) the share of
  max_estimate_age_s that the oldest estimate left.
"""

from __future__ import annotations

import math

COMPONENTS = ("rho_clearance", "rho_convergence", "rho_visibility")
CLEARANCE_SCALE_M = 0.10
BORDER_SCALE_PX = 100.0
FLOOR = 1e-9          # a failure's own component is at most −FLOOR
FAILURES = ("collision", "blocked", "occluded", "lost", "not_converged")
_OWN = {"collision": "rho_clearance", "blocked": "rho_convergence", "not_converged": "rho_convergence",
        "occluded": "rho_visibility", "lost": "rho_visibility"}


def _num(x) -> float:
    return float(x) if x is not None else math.nan


def robustness(summary: dict, outcome: str, duration: float, success_px: float) -> dict:
    """{robustness, rho_clearance, rho_convergence, rho_visibility} of one run (NaN
    where the summary has no ground truth for a component; robustness NaN for a run
    that says nothing of the controller: ``error``)."""
    clear = _num(summary.get("min_clearance_m")) / CLEARANCE_SCALE_M
    if summary.get("min_clearance_m") is None and summary.get("ground_truth"):
        clear = math.inf                            # no obstacle at all
    settled = _num(summary.get("settled_feature_error_px"))
    conv = (success_px - settled) / (success_px + settled) if math.isfinite(settled) else -1.0
    t_settle = summary.get("settle_time_s")
    if t_settle is not None and conv >= 0:
        conv = min(conv, (duration - float(t_settle)) / duration)
    control = summary.get("control", {})
    if control.get("occlusion", "avoid") == "avoid":
        vis = _num(summary.get("min_border_margin_px")) / BORDER_SCALE_PX
        if summary.get("min_border_margin_px") is None and summary.get("ground_truth"):
            vis = math.inf
        occluded, steps = summary.get("occluded_steps") or 0, max(int(summary.get("steps") or 1), 1)
        if occluded:
            vis = min(vis, -occluded / steps)
    else:
        age = (summary.get("estimation") or {}).get("max_age_s", 0.0)
        vis = 1.0 - age / control.get("max_estimate_age_s", 10.0)
    comps = {"rho_clearance": clear, "rho_convergence": conv, "rho_visibility": vis}
    own = _OWN.get(outcome)
    if own is not None:
        # strictly below 0, so that robustness < 0 for every failure
        comps[own] = min(comps[own], -FLOOR) if math.isfinite(comps[own]) else -FLOOR
    finite = [v for v in comps.values() if not math.isnan(v)]
    rho = min(finite) if finite and outcome != "error" else math.nan
    if outcome == "success":
        rho = max(rho, 0.0)       # a success's margins are all >= 0 but for a clamp's rounding
    return {"robustness": rho, **comps}


def targeted(res: dict, outcomes: tuple[str, ...]) -> float:
    """The robustness toward the failure classes ``outcomes`` alone: the smallest of
    their own components (a search for collisions reads the clearance only), held
    below 0 when the run failed in one of them and at or above 0 otherwise."""
    comps = sorted({_OWN[o] for o in outcomes})
    vals = [res.get(c) for c in comps]
    vals = [float(v) for v in vals if v is not None and not math.isnan(float(v))]
    if not vals or res.get("outcome") == "error":
        return math.nan
    rho = min(vals)
    return min(rho, -FLOOR) if res.get("outcome") in outcomes else max(rho, 0.0)
