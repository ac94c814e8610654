"""A scenario run as a library call — build → run → summarise → write — and the run
contract the CLI writes: summary.json, trace.csv, plots/ and, for backends with a
camera image, camera.mp4 (docs/reference.md, "Run outputs").

``simulate`` returns a typed ``RunResult`` and needs no files; ``run_scenario``
writes the outputs too. ``trace.csv`` is streamed as the run goes. Video is an
observer of the loop and each backend names the files it writes itself
(``Driver.output_files``), so nothing here branches on a driver's name.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import drivers
from harness import world
from harness.control import Controller
from harness.loop import LoopStats, run_loop
from harness.perception import Perception
from harness.scenario import Scenario, spacing_warnings
from drivers.base import staged_path
from harness.config import ConfigError
from harness.trace import TRACE_COLUMNS, TraceRows, TraceWriter, atomic_write  # noqa: F401 (re-exported)

__all__ = ["TRACE_COLUMNS", "RunResult", "atomic_write", "build", "episodes", "execute", "make_controller",
           "run_scenario", "simulate", "write_outputs"]


def _finite_or_none(x):
    return float(x) if x is not None and math.isfinite(x) else None


def desired_features(sc: Scenario):
    """(X*, Y*, z*): eq. 2's s*, the desired pose's projection through the scenario's
    camera, or with controller.yaml ``desired_features: taught`` the features the
    (impaired) camera measures there, as a robot's s* is taught by showing it the goal;
    z* stays the model's (the interaction matrix's depths, eq. 3)."""
    Xs, Ys, zs = sc.s_star()
    if sc.params.desired_features == "taught" and sc.impairments is not None:
        from drivers.impaired_camera import taught_features
        Xs, Ys = taught_features(sc)
    return Xs, Ys, zs


def make_controller(sc: Scenario) -> Controller:
    Xs, Ys, zs = desired_features(sc)
    return Controller(sc.params, sc.geometry, sc.intrinsics, sc.limits, Xs, Ys, zs)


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

    def settled_error_px(self) -> float:
        """The feature error of each point's mean over the periods of the last
        SETTLE_S it was measured in, NaN unless every point was measured in the last
        period: one period's pixel noise no longer decides a run that holds the
        desired pose (0.5 px of noise put a single frame's error above 1.5 px in 4 %
        of the frames), and one dropout before the end does not either."""
        if not self.last_px or not np.isfinite(self.last_px[-1]).all():
            return math.nan
        m = np.nanmean(np.stack(self.last_px), axis=0)
        return self.feature_error_px(m[:, 0], m[:, 1])

    def __call__(self, obs, inp, out, gt) -> None:
        px = obs.features.points_px if obs.features is not None else np.full((4, 2), np.nan)
        self.last_error_px = self.feature_error_px(px[:, 0], px[:, 1])
        self.last_px.append(px)
        if gt is not None:
            self.truth = True
            self.last_true_error_px = self.feature_error_px(gt.pixels[:, 0], gt.pixels[:, 1])
            self.collision |= gt.collision
            self.occluded_steps += gt.occluded > 0
            self.out_of_view_steps += gt.out_of_view > 0
            self.clearance.append(gt.clearance_m)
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


@dataclass
class RunResult:
    """One run, without files: ``summary`` is what summary.json holds; ``trajectory``
    the true (x, y, θ, θ_pl) of every period (empty without simulator truth);
    ``trace`` the trace.csv rows when asked for (``trace.rows()``)."""

    summary: dict
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    trace: TraceRows | None = None

    @property
    def success(self) -> bool:
        return bool(self.summary["success"])

    @property
    def collision(self) -> bool | None:
        return self.summary["collision"]

    @property
    def stopped_by(self) -> str:
        return self.summary["stopped_by"]

    @property
    def final_error_px(self) -> float | None:
        return self.summary["final_feature_error_px"]

    @property
    def settled_error_px(self) -> float | None:
        """The error ``success`` is judged on (``Recorder.settled_error_px``)."""
        return self.summary["settled_feature_error_px"]

    @property
    def min_clearance_m(self) -> float | None:
        return self.summary["min_clearance_m"]

    @property
    def steps(self) -> int:
        return self.summary["steps"]

    @property
    def sim_time_s(self) -> float:
        return self.summary["sim_time_s"]


@dataclass
class Run:
    """A built run: the scenario as the backend runs it, its controller, driver and
    the loop's observers (recorder first)."""

    sc: Scenario
    driver_name: str
    driver: drivers.Driver
    controller: Controller
    recorder: Recorder
    observers: list = field(default_factory=list)
    video: object = None


class _Banner:
    """A line on stderr at the first period."""

    def __init__(self, text: str):
        self.text = text

    def __call__(self, obs, inp, out, gt) -> None:
        if self.text:
            print(self.text, file=sys.stderr, flush=True)
            self.text = None


class _Progress:
    """A line on stderr every 50 periods."""

    def __init__(self, rec: Recorder):
        self.rec = rec

    def __call__(self, obs, inp, out, gt) -> None:
        if self.rec.steps % 50 == 0:
            print(f"  t={obs.t:7.2f}s  err={self.rec.last_error_px:8.2f}px  mu_oa={out.mu_oa:.2f} "
                  f"mu_ob={out.mu_ob:.2f}", file=sys.stderr, flush=True)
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




def build(sc: Scenario, driver_name: str | None = None, driver_options: dict | None = None,
          out: Path | None = None, video: bool = False, progress: bool = False, sink=None) -> Run:
    """Prepare a run: the backend's scenario, the controller, the driver (not yet
    configured) and the observers. With ``out``, the trace streams to out/trace.csv,
    the backend's own files go to ``out`` and, with ``video``, camera.mp4 too; without
    it the trace goes to ``sink`` (a TraceRows), or nowhere."""
    driver_name = driver_name or sc.driver
    options = dict(driver_options or {})
    cls = drivers.get_driver_class(driver_name)
    sc = cls.scenario_for(sc, **options)
    if sc.params.desired_features == "taught" and not cls.simulated:
        raise ConfigError(sc.path, "control.desired_features",
                          f"taught: s* is taught from a simulated camera; the {driver_name} backend's would be "
                          "taught from its own camera at the goal, which the harness does not do yet (use model)")
    if out is not None:
        for key, name in cls.output_files.items():
            options.setdefault(key, str(Path(out) / name))
    controller = make_controller(sc)
    u_star, v_star = sc.intrinsics.to_pixels(controller.X_star, controller.Y_star)
    rec = Recorder(u_star, v_star, TraceWriter(Path(out) / "trace.csv") if out is not None else sink, sc.Ts)
    rec.intrinsics = sc.intrinsics
    if sc.impairments is not None:
        from drivers.impaired import ImpairedDriver
        driver = ImpairedDriver(cls, sc, **options)
    else:
        driver = cls(sc, **options)
    run = Run(sc, driver_name, driver, controller, rec)
    if video and out is not None:
        from harness.video import VideoTap
        run.video = VideoTap(Path(out) / "camera.mp4", sc, u_star, v_star)
        run.observers.append(run.video)
    if progress:
        run.observers.append(_Progress(rec))
    return run


def _prepare(driver, sc: Scenario, stages) -> Perception:
    """Configure the driver and build the perception, in the order that keeps a bus
    current: the detector's libraries load before the driver opens its bus (importing
    OpenCV took 9 s in the emulated VM, while the receiving thread fell seconds behind
    the feedback), and the perception is built before activate() starts the command
    schedule and, with it, the motor node's watchdog."""
    Perception.load_libraries()
    try:
        driver.configure()
        return Perception.for_run(sc, driver, stages)
    except BaseException:
        driver.close()
        raise


def _execute(run: Run):
    """The loop; returns (stats, info, loop wall time, interrupted, exc). A driver error
    before any period ran propagates: there is nothing to summarise."""
    sc, rec, driver = run.sc, run.recorder, run.driver
    stages = driver.stages
    observers = [rec] + run.observers

    def tick(obs, inp, o, gt):
        t0 = time.perf_counter()
        rec(obs, inp, o, gt)
        t1 = time.perf_counter()
        stages.add("logging", t1 - t0)
        for ob in observers[1:]:
            ob(obs, inp, o, gt)
        if run.video is not None and run.video.frames:
            stages.add("video", time.perf_counter() - t1)

    def converged(o) -> str | None:
        if o.blocked:
            return "blocked"
        if o.target_unseen:
            return "target_unseen"      # a point never seen that the board's geometry cannot place
        if o.target_lost:
            return "target_lost"
        # one period within converged_px, and the points' mean over the last SETTLE_S
        # (what success is judged on) within success_px: a robot passing through s*
        # (a limit cycle's crossing, an overshoot) does not stop there as a failure
        if (not o.lost and rec.last_error_px <= sc.converged_px and o.mu_oa == 0 and o.mu_ob == 0
                and rec.settled_error_px() <= sc.success_px):
            return "converged"
        return None

    stats, perception, interrupted, exc = None, None, None, None
    loop_wall = math.nan
    try:
        perception = _prepare(driver, sc, stages)
        with driver:
            info = driver.info()
            if run.video is not None:
                run.video.perception = perception
            t0 = time.perf_counter()
            stats = run_loop(driver, run.controller, perception, sc.Ts, sc.n_steps, on_tick=tick,
                             should_stop=converged, stages=stages)
            loop_wall = time.perf_counter() - t0
    except KeyboardInterrupt as e:
        interrupted, exc = "interrupted", e
        info = driver.info() if driver.state != "unconfigured" else {}
    except drivers.DriverError as e:
        if driver.state == "unconfigured" or not rec.steps:
            raise                                  # nothing ran: no outputs to write
        interrupted, exc, info = "driver error", e, {}
    except Exception as e:
        if not rec.steps:
            raise
        interrupted, exc, info = "internal error", e, {}     # the periods that ran are kept, then it propagates
    finally:
        if run.video is not None:
            run.video.close()
    return stats, info, loop_wall, interrupted, exc


def summarise(run: Run, stats: LoopStats | None, info: dict, wall: float, loop_wall: float,
              interrupted: str | None, exc: BaseException | None) -> RunResult:
    """The run's summary (what summary.json holds) from the recorder and the loop."""
    sc, rec, driver = run.sc, run.recorder, run.driver
    stages = driver.stages
    sim_time = rec.t[-1] if rec.t else 0.0
    final_err = rec.last_error_px
    settled = rec.settled_error_px()
    p = sc.params
    truth = rec.truth
    # with `avoid` (the paper) an occlusion is a failure; with accept/both it is accepted.
    # Without ground truth (the robot) collisions and occlusions are not measured: success
    # is then the measured image error alone (docs/reference.md, "Run outputs")
    seen_throughout = (p.occlusion != "avoid" or not truth
                       or (rec.occluded_steps == 0 and rec.out_of_view_steps == 0))
    success = (interrupted is None and math.isfinite(final_err) and math.isfinite(settled)
               and settled <= sc.success_px and not rec.collision and seen_throughout)
    measured = (lambda v: v) if truth else (lambda v: None)
    steps_run = max(rec.steps, 1)
    overrun = stats is not None and realtime_overrun(stats, steps_run, sc.Ts)
    stopped_by = interrupted or (stats.stopped_by if stats else "error")
    if overrun and not success and interrupted is None:
        stopped_by = "overrun"         # the loop could not keep its period: not a control failure
    Xs, Ys, zs = run.controller.X_star, run.controller.Y_star, run.controller.z_star     # the s* it ran on
    summary = {
        "scenario": sc.name,
        "scenario_file": sc.path,
        "driver": run.driver_name,
        "driver_info": info,
        "seed": sc.seed,
        "success": bool(success),
        "stopped_by": stopped_by,
        "ground_truth": truth,
        "collision": measured(bool(rec.collision)),
        "min_clearance_m": _finite_or_none(min(rec.clearance, default=math.inf)),
        "occluded_steps": measured(int(rec.occluded_steps)),
        "out_of_view_steps": measured(int(rec.out_of_view_steps)),
        "lost_steps": int(rec.lost_steps),
        "numerical_faults": int(rec.faults),
        "final_feature_error_px": _finite_or_none(final_err),
        "settled_feature_error_px": _finite_or_none(settled),
        "final_feature_error_true_px": _finite_or_none(rec.last_true_error_px),
        "steps": rec.steps,
        "Ts": sc.Ts,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "realtime_factor": (sim_time / wall) if wall > 0 else None,
        "deadline_misses": stats.deadline_misses if stats else None,
        "max_overrun_ms": round(1e3 * stats.max_overrun_s, 1) if stats else None,
        "mu_oa_max": float(max(rec.mu_oa, default=0.0)),
        "mu_ob_max": float(max(rec.mu_ob, default=0.0)),
        "episodes": sorted(episodes(rec.t, rec.mu_oa, "oa")
                           + episodes(rec.t, rec.mu_ob, "ob", rec.xy, sc.cylinders, rec.mu_oa, rec.leave),
                           key=lambda e: (e["t_start"], e["controller"])),
        "camera": {k: getattr(sc.camera, k) for k in ("fx", "fy", "cx", "cy", "width", "height")},
        "robot": {"Dx": sc.robot.Dx, "a": sc.robot.a, "b": sc.robot.b,
                  "wheel_radius": sc.robot.wheel_radius, "wheel_separation": sc.robot.wheel_separation},
        "control": dataclasses.asdict(sc.control),      # every controller.yaml key the run ran with
        "estimation": _estimation_summary(p, rec),
        "s_star": [float(v) for pair in zip(Xs, Ys) for v in pair],
        "z_star": [float(v) for v in zs],
        "warnings": spacing_warnings(sc),
        "tick_ms": 1e3 * loop_wall / max(stages.ticks, 1) if math.isfinite(loop_wall) else None,
        "timing_ms_per_tick": stages.per_tick_ms(),
        "video": "camera.mp4" if run.video is not None and run.video.kept else None,
    }
    summary.update(driver.report())
    summary["warnings"] = summary["warnings"] + timing_warnings(summary, sc.Ts)
    if run.video is not None and run.video.error is not None:
        summary["warnings"].append(run.video.error)
    if stats is not None and stats.errors:
        summary["loop_errors"] = stats.errors
    if interrupted in ("driver error", "internal error"):
        summary["error"] = f"{type(exc).__name__}: {exc}"
    return RunResult(summary, np.array(rec.xy, float).reshape(-1, 4))


def realtime_overrun(stats: LoopStats, steps: int, Ts: float) -> bool:
    """The real-time loop could not keep its period: a period late by more than a
    whole period, or more than 5 % of the periods (at least 2) late."""
    return stats.max_overrun_s > Ts or stats.deadline_misses > max(1, 0.05 * steps)


def _bus_findings(can: dict, Ts: float) -> list[tuple[str, str]]:
    """(the final line's words, the warning) for each kind of trouble a run's ``can``
    section shows: the receiving thread's worst lag past a period, the node's
    watchdog trips and refused frames, feedback out of sequence."""
    out = []
    lag = can.get("rx_lag_max_ms") or 0.0
    if lag > 1e3 * Ts:
        out.append((f"feedback up to {lag / 1e3:.1f} s behind the bus",
                    f"the CAN receiving thread fell {lag / 1e3:.1f} s behind the bus: the controller ran on "
                    "feedback that old"))
    trips = can.get("watchdog_trips") or 0
    if trips:
        out.append((f"watchdog tripped {trips}x", f"the motor node's watchdog tripped {trips} time"
                    f"{'s' * (trips != 1)} (commands arrived too late or were refused)"))
    refused = can.get("node_rejected_frames") or 0
    if refused:
        out.append((f"{refused} frames refused by the node", f"the motor node refused {refused} frames (its E2E "
                    "check of counter, CRC and length, or the mode or range)"))
    lost = {k: can.get(f"feedback_{k}") for k in ("counter_gaps", "repeats", "jumps")}
    if any(lost.values()):
        out.append((f"{lost['counter_gaps'] or 0} feedback counter gaps", "feedback frames out of sequence: "
                    + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in lost.items() if v)
                    + " (repeats and jumps not applied)"))
    return out


def bus_brief(summary: dict, Ts: float) -> str:
    """The final line's part on the bus, empty without trouble (``_bus_findings``)."""
    return "".join(", " + brief for brief, _ in _bus_findings(summary.get("can") or {}, Ts))


def timing_warnings(summary: dict, Ts: float) -> list[str]:
    """What a run on a bus says about its own timing: deadline misses, the receiving
    thread's lag, the motor node's watchdog and refusals, frames the bus refused."""
    out = []
    misses, steps = summary.get("deadline_misses") or 0, summary["steps"]
    if misses:
        out.append(f"the loop missed {misses} of {steps} deadlines (worst {summary['max_overrun_ms']:.0f} ms late, "
                   f"period {1e3 * Ts:.0f} ms)")
    can = summary.get("can") or {}
    out += [warning for _, warning in _bus_findings(can, Ts)]
    if can.get("tx_errors"):
        out.append(f"{can['tx_errors']} command frames the bus refused")
    expected = can.get("feedback_expected_period_ms") or {}
    for name, ms in (can.get("feedback_period_ms") or {}).items():
        want = expected.get(name)
        if ms is not None and want and ms > 1.5 * want:
            out.append(f"{name} arrived every {ms:g} ms, not every {want:g} ms as expected (the DBC's "
                       "GenMsgCycleTime, or the configured period)")
    return out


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


def execute(run: Run) -> tuple[RunResult, BaseException | None]:
    """Run a built run and summarise it; an interrupt or a driver error mid-run comes
    back beside the result (the caller writes the outputs, then raises it)."""
    wall0 = time.perf_counter()
    try:
        stats, info, loop_wall, interrupted, exc = _execute(run)
    except BaseException:
        if run.recorder.sink is not None:
            run.recorder.sink.discard()
        raise
    res = summarise(run, stats, info, time.perf_counter() - wall0, loop_wall, interrupted, exc)
    return res, exc


def simulate(sc: Scenario, driver_name: str | None = None, driver_options: dict | None = None,
             trace: bool = False) -> RunResult:
    """Run ``sc`` and return its result, writing nothing (with ``trace``, the rows of
    trace.csv come back in ``RunResult.trace.rows()``). Ctrl-C propagates."""
    rows = TraceRows() if trace else None
    res, exc = execute(build(sc, driver_name, driver_options, sink=rows))
    if isinstance(exc, KeyboardInterrupt) or (exc is not None and not isinstance(exc, drivers.DriverError)):
        raise exc                          # Ctrl-C, or a fault of the harness itself
    res.trace = rows
    return res


def check_out_folder(out: Path) -> None:
    """``out`` can hold a run's outputs: a folder (or nothing yet) below folders, the
    nearest existing one writable. Checked before the run, so that a bad ``--out``
    costs no mission; a ConfigError naming ``--out`` otherwise."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "is a file, not a folder")
    missing = _missing_dirs(out)
    p = missing[-1].parent if missing else out          # the nearest folder that exists
    if not p.is_dir():
        raise ConfigError("--out", str(out), f"{p} is a file, not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError("--out", str(out), f"{p} is not writable")


def _backend_files(run: Run, out: Path) -> list[Path]:
    # the instance's: a wrapper (drivers.impaired) reports its backend's files
    return [Path(out) / name for name in run.driver.output_files.values()]


def discard_outputs(run: Run, out: Path, created: list[Path]) -> None:
    """A run that never started: its staged files removed, and the folders it created
    if they are empty, so that nothing is left and an earlier run's files are intact."""
    for path in _backend_files(run, out):
        staged_path(path).unlink(missing_ok=True)
    for d in created:
        try:
            d.rmdir()
        except OSError:
            pass


def _missing_dirs(out: Path) -> list[Path]:
    """The folders ``out`` needs that do not exist yet, deepest first."""
    missing, p = [], Path(out)
    while not p.exists():
        missing.append(p)
        p = p.parent
    return missing


# files a run of some backend writes beside summary.json: one left by an earlier run in
# the same folder that this run does not write again is removed
EARLIER_OUTPUTS = ("can.log", "camera.mp4", "traceback.txt")


def write_outputs(out: Path, run: Run, res: RunResult, plots: bool = True) -> None:
    """summary.json (atomically), the streamed trace.csv and the backend's staged files
    (can.log) under their final names, plots/. A file of an earlier run in the same
    folder that this run does not write again (camera.mp4, can.log) is removed, so
    the folder holds one run."""
    out.mkdir(parents=True, exist_ok=True)
    if not isinstance(run.recorder.sink, TraceWriter):
        raise ValueError("write_outputs: the run was built without an output folder (build(..., out=...))")
    run.recorder.sink.commit()
    produced = set()
    for path in _backend_files(run, out):
        if staged_path(path).exists():
            os.replace(staged_path(path), path)
            produced.add(path.name)
    if res.summary.get("video") is not None:
        produced.add("camera.mp4")
    for name in set(EARLIER_OUTPUTS) - produced:
        (out / name).unlink(missing_ok=True)
    atomic_write(out / "summary.json", lambda fh: json.dump(res.summary, fh, indent=2))
    if plots and res.summary["steps"]:
        try:
            import matplotlib  # noqa: F401  (the sim extra's; the robot's core install has none)
        except ImportError:
            print("harness: plots not written: matplotlib is not installed (the core install; the sim extra "
                  "has it, or pass --no-plots)", file=sys.stderr)
            return
        from harness.run_plots import write_plots
        write_plots(out / "plots", run.sc, out / "trace.csv")


def run_scenario(sc: Scenario, driver_name: str | None = None, out_dir: str | Path | None = None,
                 progress: bool = False, plots: bool = True, driver_options: dict | None = None,
                 video: bool = True, banner: str | None = None) -> dict:
    """Run ``sc`` and write its outputs to ``out_dir`` (default results/<name>);
    returns the summary. An interrupt or a driver error mid-run still writes them,
    then propagates. ``banner`` goes to stderr once the first period ran (an error
    before is then the only line)."""
    out = Path(out_dir) if out_dir is not None else Path("results") / sc.name
    check_out_folder(out)
    created = _missing_dirs(out)
    run = build(sc, driver_name, driver_options, out, video, progress)
    if banner:
        run.observers.insert(0, _Banner(banner))
    try:
        res, exc = execute(run)
    except BaseException:
        discard_outputs(run, out, created)
        raise
    write_outputs(out, run, res, plots)
    if exc is not None:
        exc.outputs_written = str(out)     # what the command line may say about them
        raise exc
    return res.summary
