"""A run's summary: ``Recorder``, what each period leaves for it, and ``Summary``,
the typed schema of summary.json (docs/reference.md, "Run outputs"), built once the
loop ends. A backend adds its own sections (``Driver.report``) and findings
(``Driver.findings``: the bus's troubles on CAN backends); nothing here names one."""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from harness import world
from harness.loop import LoopStats
from harness.scenario import spacing_warnings
from harness.trace import TraceWriter


def _finite_or_none(x):
    return float(x) if x is not None and math.isfinite(x) else None


class Recorder:
    """What the summary needs from each period; rows go to ``sink`` (a TraceWriter)
    when there is one, and are not kept in memory."""

    #: the final error success is judged on is that of the points' mean over this long
    SETTLE_S = 1.0

    def __init__(self, u_star: np.ndarray, v_star: np.ndarray, sink: TraceWriter | None = None,
                 Ts: float = 0.15):
        self.u_star, self.v_star = u_star, v_star
        self.sink = sink
        # at least one period: a period of 0.4 s averages 3 (1.2 s), not round()'s 2
        self.last_px: collections.deque = collections.deque(maxlen=max(1, math.ceil(self.SETTLE_S / Ts - 1e-9)))
        self.steps = 0
        self.t: list[float] = []
        self.mu_oa: list[float] = []
        self.mu_ob: list[float] = []
        self.clearance: list[float] = []
        self.settled_px: list[float] = []           # each period's settled error (settled_error_px then)
        self.border_px = math.inf                   # the true points' nearest approach to the image's edge
        self.collision = False
        self.occluded_steps = 0
        self.out_of_view_steps = 0
        self.lost_steps = 0
        self.faults = 0
        self.last_error_px = math.nan
        self.last_true_error_px = math.nan
        self.xy: list[tuple[float, float, float, float]] = []
        self.leave: list[bool] = []
        self.estimated_steps = 0
        self.max_age_s = 0.0
        self.max_estimate_error_px = math.nan       # estimated points against the true pixels
        self.reanchors: list[dict] = []             # every point seen again: {t, jump_px}
        self.intrinsics = None
        self.truth = False                          # ground truth seen (simulators); the robot has none

    def _estimation(self, obs, out, gt) -> np.ndarray | None:
        """The pixels the law ran on when some were estimated; the estimate's figures."""
        if out.estimated is None or out.X_used is None:
            return None
        if math.isfinite(out.reanchor_px):
            self.reanchors.append({"t": round(float(obs.t), 6), "jump_px": round(float(out.reanchor_px), 3)})
        if not out.estimated.any():
            return None
        self.estimated_steps += 1
        self.max_age_s = max(self.max_age_s, float(np.max(out.age_s[np.isfinite(out.age_s)], initial=0.0)))
        u, v = self.intrinsics.to_pixels(out.X_used, out.Y_used)
        ctl = world.columns(u, v)
        if gt is not None:
            d = np.hypot(*(ctl[out.estimated] - gt.pixels[out.estimated]).T)
            d = d[np.isfinite(d)]
            if d.size:
                self.max_estimate_error_px = float(np.nanmax([self.max_estimate_error_px, d.max()]))
        return ctl

    def feature_error_px(self, u, v) -> float:
        return float(np.hypot(u - self.u_star, v - self.v_star).max())

    def _border_margin(self, px: np.ndarray) -> float:
        """px: the true points' nearest distance to the image's edge, negative outside
        (a point behind the camera, not projectable, counts as a whole image width out)."""
        w, h = self.intrinsics.width, self.intrinsics.height
        m = np.minimum(np.minimum(px[:, 0], w - px[:, 0]), np.minimum(px[:, 1], h - px[:, 1]))
        return float(np.min(np.where(np.isfinite(m), m, -w)))

    def settle_time_s(self, success_px: float) -> float | None:
        """s: the time from which the settled error (the last SETTLE_S's mean points,
        as success is judged) stayed within ``success_px`` (None when the last
        period's did not)."""
        bad = [i for i, e in enumerate(self.settled_px) if not e <= success_px]
        if not self.settled_px or (bad and bad[-1] == len(self.settled_px) - 1):
            return None
        return float(self.t[bad[-1] + 1] if bad else self.t[0])

    def settled_error_px(self) -> float:
        """The feature error of each point's mean over the periods of the last
        SETTLE_S it was measured in, NaN unless every point was measured in the last
        period: one period's pixel noise does not decide a run that holds the
        desired pose (a single frame's error can pass success_px where the mean's
        does not), and one dropout before the end does not either."""
        if not self.last_px or not np.isfinite(self.last_px[-1]).all():
            return math.nan
        m = np.nanmean(np.stack(self.last_px), axis=0)
        return self.feature_error_px(m[:, 0], m[:, 1])

    def __call__(self, obs, seen, inp, out, gt) -> None:
        px = seen.features.points_px if seen.features is not None else np.full((4, 2), np.nan)
        self.last_error_px = self.feature_error_px(px[:, 0], px[:, 1])
        self.last_px.append(px)
        self.settled_px.append(self.settled_error_px())
        if gt is not None:
            self.truth = True
            self.last_true_error_px = self.feature_error_px(gt.pixels[:, 0], gt.pixels[:, 1])
            self.collision |= gt.collision
            self.occluded_steps += gt.occluded > 0
            self.out_of_view_steps += gt.out_of_view > 0
            self.clearance.append(gt.clearance_m)
            self.border_px = min(self.border_px, self._border_margin(gt.pixels))
            self.xy.append((gt.x, gt.y, gt.theta, gt.theta_pl))
        self.steps += 1
        self.lost_steps += out.lost
        self.faults += out.fault is not None
        self.t.append(obs.t)
        self.mu_oa.append(out.mu_oa)
        self.mu_ob.append(out.mu_ob)
        self.leave.append(bool(out.leave))
        ctl = self._estimation(obs, out, gt)
        if self.sink is not None:
            self.sink.add(obs.t, obs.l, inp, out, gt, px, ctl)


def episodes(t, mu, controller: str, xy=None, cylinders=(), other_mu=None, leave=None) -> list[dict]:
    """Each maximal interval where μ > 0: {controller, t_start, t_end, mu_peak}, plus
    ``obstacle`` (nearest cylinder at the peak, when the trajectory is known), and for
    ob episodes ``mu_oa_peak`` (μ_oa's peak meanwhile) and ``rises_again`` (μ_ob
    rose again after the leaving condition instead of vanishing)."""
    out = []
    n = len(mu)
    i = 0
    while i < n:
        if mu[i] <= 0:
            i += 1
            continue
        j = i
        while j + 1 < n and mu[j + 1] > 0:
            j += 1
        seg = np.asarray(mu[i:j + 1], float)
        k = i + int(np.argmax(seg))
        ep = {"controller": controller, "t_start": round(float(t[i]), 6), "t_end": round(float(t[j]), 6),
              "mu_peak": round(float(seg.max()), 6)}
        if xy is not None and len(cylinders) and k < len(xy):
            x, y = xy[k][0], xy[k][1]
            ep["obstacle"] = int(np.argmin([math.hypot(x - c.x, y - c.y) - c.radius for c in cylinders]))
        if other_mu is not None:
            ep["mu_oa_peak"] = round(float(np.max(other_mu[i:j + 1])), 6)
        if leave is not None:
            ep["rises_again"] = _rises_again(seg, np.asarray(leave[i:j + 1], bool))
        out.append(ep)
        i = j + 1
    return out


def _rises_again(mu: np.ndarray, leave: np.ndarray, margin: float = 0.25) -> bool:
    """μ_ob rises again after LEAVE by ``margin`` above its lowest value since (a return
    towards the obstacle; smaller wiggles are the sonar estimate's noise, whose d_av
    scatters by about 3 cm from one period to the next)."""
    if not leave.any():
        return False
    after = mu[int(np.argmax(leave)):]
    low = np.minimum.accumulate(after)
    return bool(np.any(after - low >= margin))


@dataclass
class Summary:
    """summary.json, one key per field in this order, then the backend's sections, then
    ``loop_errors`` and ``error`` where there are any. A measure that needs simulator
    truth is null without it (the robot)."""

    scenario: str                       # the scenario's name
    scenario_file: str                  # the scenario file it was read from
    driver: str                         # the backend's name
    driver_info: dict                   # the backend's facts (renderer, physics rate, bus, ...)
    seed: int                           # the scenario's seed
    success: bool                       # settled error within success_px, no collision (and seen, with avoid)
    stopped_by: str                     # converged, duration, blocked, target_lost, target_unseen, overrun, ...
    ground_truth: bool                  # the backend gave simulator truth
    collision: bool | None              # the body touched an obstacle
    min_clearance_m: float | None       # m: the closest the body came to an obstacle
    occluded_steps: int | None          # periods with a target point hidden behind a cylinder
    out_of_view_steps: int | None       # periods with a target point outside the image
    lost_steps: int                     # periods the controller had no usable features
    numerical_faults: int               # periods whose perception or control faulted (the robot stopped)
    final_feature_error_px: float | None    # px: the last period's largest point error against s*
    settled_feature_error_px: float | None  # px: the same for each point's mean over the last second
    final_feature_error_true_px: float | None   # px: the last period's error of the true pixels
    steps: int                          # periods run
    Ts: float                           # s: the sampling period
    sim_time_s: float                   # s: the last period's time stamp
    wall_time_s: float                  # s: the run's wall-clock time
    realtime_factor: float | None       # sim_time_s / wall_time_s
    deadline_misses: int | None         # real-time backends: periods that started late
    max_overrun_ms: float | None        # ms: the latest start past its deadline
    mu_oa_max: float                    # μ_oa's peak (eq. 18)
    mu_ob_max: float                    # μ_ob's peak (eq. 18)
    episodes: list                      # each interval of μ_oa > 0 or μ_ob > 0 (``episodes``)
    camera: dict                        # the intrinsics the run used (fx, fy, cx, cy, width, height)
    robot: dict                         # the hand-eye geometry (Dx, a, b, wheel radius and separation)
    control: dict                       # every controller.yaml key the run ran with
    estimation: dict | None             # the hidden points' estimator (occlusion accept/both), else null
    s_star: list                        # eq. 2's s* the controller ran on, (X*, Y*) per point
    z_star: list                        # m: the desired depths of the points
    warnings: list                      # what the run says about itself (spacing, timing, bus, video)
    tick_ms: float | None               # ms: the loop's mean wall time per period
    timing_ms_per_tick: dict            # ms per period of each stage (perception, control, logging, ...)
    video: str | None                   # camera.mp4 when written, else null
    min_border_margin_px: float | None = None   # px, truth: the target points' nearest approach to the image's edge (negative: out)
    settle_time_s: float | None = None  # s: from when the settled error stayed within success_px; null: not at the end
    sections: dict = field(default_factory=dict)    # the backend's own (``Driver.report``: can, ...)
    loop_errors: list | None = None     # what the loop could not do at the end (command zero)
    error: str | None = None            # the error that ended the run early

    def to_json(self) -> dict:
        """The summary as summary.json holds it."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("sections", "loop_errors", "error")}
        out.update(self.sections)
        for k in ("loop_errors", "error"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


def summarise(run, stats: LoopStats | None, info: dict, wall: float, loop_wall: float,
              interrupted: str | None, exc: BaseException | None) -> Summary:
    """The summary of ``run`` (a ``harness.run.Run``) from its recorder and the loop."""
    sc, rec, driver = run.sc, run.recorder, run.driver
    stages = driver.stages
    sim_time = rec.t[-1] if rec.t else 0.0
    final_err = rec.last_error_px
    settled = rec.settled_error_px()
    p = sc.control
    truth = rec.truth
    # with `avoid` (the paper) an occlusion is a failure; with accept/both it is accepted.
    # Without ground truth (the robot) collisions and occlusions are not measured: success
    # is then the measured image error alone (docs/reference.md, "Run outputs")
    seen_throughout = (p.occlusion != "avoid" or not truth
                       or (rec.occluded_steps == 0 and rec.out_of_view_steps == 0))
    success = (interrupted is None and math.isfinite(final_err) and math.isfinite(settled)
               and settled <= sc.success_px and not rec.collision and seen_throughout)
    measured = (lambda v: v) if truth else (lambda v: None)
    overrun = stats is not None and realtime_overrun(stats, max(rec.steps, 1), sc.Ts)
    stopped_by = interrupted or (stats.stopped_by if stats else "error")
    if overrun and not success and interrupted is None:
        stopped_by = "overrun"         # the loop could not keep its period: not a control failure
    Xs, Ys, zs = run.controller.X_star, run.controller.Y_star, run.controller.z_star     # the s* it ran on
    s = Summary(
        scenario=sc.name, scenario_file=sc.path, driver=run.driver_name, driver_info=info, seed=sc.seed,
        success=bool(success), stopped_by=stopped_by, ground_truth=truth,
        collision=measured(bool(rec.collision)),
        min_clearance_m=_finite_or_none(min(rec.clearance, default=math.inf)),
        occluded_steps=measured(int(rec.occluded_steps)), out_of_view_steps=measured(int(rec.out_of_view_steps)),
        lost_steps=int(rec.lost_steps), numerical_faults=int(rec.faults),
        final_feature_error_px=_finite_or_none(final_err), settled_feature_error_px=_finite_or_none(settled),
        final_feature_error_true_px=_finite_or_none(rec.last_true_error_px),
        steps=rec.steps, Ts=sc.Ts, sim_time_s=sim_time, wall_time_s=wall,
        realtime_factor=(sim_time / wall) if wall > 0 else None,
        deadline_misses=stats.deadline_misses if stats else None,
        max_overrun_ms=round(1e3 * stats.max_overrun_s, 1) if stats else None,
        mu_oa_max=float(max(rec.mu_oa, default=0.0)), mu_ob_max=float(max(rec.mu_ob, default=0.0)),
        episodes=sorted(episodes(rec.t, rec.mu_oa, "oa")
                        + episodes(rec.t, rec.mu_ob, "ob", rec.xy, sc.cylinders, rec.mu_oa, rec.leave),
                        key=lambda e: (e["t_start"], e["controller"])),
        camera={k: getattr(sc.camera, k) for k in ("fx", "fy", "cx", "cy", "width", "height")},
        robot={"Dx": sc.robot.Dx, "a": sc.robot.a, "b": sc.robot.b,
               "wheel_radius": sc.robot.wheel_radius, "wheel_separation": sc.robot.wheel_separation},
        control=dataclasses.asdict(sc.control),
        estimation=_estimation_summary(p, rec),
        s_star=[float(v) for pair in zip(Xs, Ys) for v in pair], z_star=[float(v) for v in zs],
        warnings=spacing_warnings(sc),
        tick_ms=1e3 * loop_wall / max(stages.ticks, 1) if math.isfinite(loop_wall) else None,
        timing_ms_per_tick=stages.per_tick_ms(),
        video="camera.mp4" if run.video is not None and run.video.kept else None,
        min_border_margin_px=measured(_finite_or_none(round(rec.border_px, 3))),
        settle_time_s=rec.settle_time_s(sc.success_px),
        sections=driver.report(),
    )
    s.warnings += loop_warnings(s)
    s.warnings += [w for _, w in run.driver_class.findings(s.to_json(), sc.Ts)]
    if run.video is not None and run.video.error is not None:
        s.warnings.append(run.video.error)
    if stats is not None and stats.errors:
        s.loop_errors = stats.errors
    if interrupted in ("driver error", "internal error"):
        s.error = f"{type(exc).__name__}: {exc}"
    return s


def realtime_overrun(stats: LoopStats, steps: int, Ts: float) -> bool:
    """The real-time loop could not keep its period: a period late by more than a
    whole period, or more than 5 % of the periods (at least 2) late."""
    return stats.max_overrun_s > Ts or stats.deadline_misses > max(1, 0.05 * steps)


def loop_warnings(s: Summary) -> list[str]:
    """What a real-time run says about its loop's timing: its deadline misses."""
    if not s.deadline_misses:
        return []
    return [f"the loop missed {s.deadline_misses} of {s.steps} deadlines (worst {s.max_overrun_ms:.0f} ms late, "
            f"period {1e3 * s.Ts:.0f} ms)"]


def final_brief(summary: dict, driver_cls) -> str:
    """The final line's part on what the backend found (``Driver.findings``), empty
    without trouble."""
    return "".join(", " + brief for brief, _ in driver_cls.findings(summary, summary["Ts"]) if brief)


def _estimation_summary(p, rec: Recorder) -> dict | None:
    """What the estimator did (occlusion accept/both): periods run on an estimate, the
    oldest estimate, its worst error against the true pixels, and the re-anchoring
    jumps (those above reanchor_warn_px listed)."""
    if p.occlusion == "avoid":
        return None
    jumps = [r["jump_px"] for r in rec.reanchors]
    return {"estimated_steps": rec.estimated_steps, "max_age_s": round(rec.max_age_s, 6),
            "max_error_px": _finite_or_none(rec.max_estimate_error_px),
            "reanchors": len(jumps), "max_reanchor_jump_px": max(jumps, default=None),
            "large_reanchor_jumps": [r for r in rec.reanchors if r["jump_px"] > p.reanchor_warn_px]}
