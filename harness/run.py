"""Run a scenario on a backend and write the run contract: summary.json,
trace.csv, plots/ and, for backends with a camera image, camera.mp4 (see README,
"Run outputs")."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import drivers
from harness.control import Controller
from harness.loop import run_loop
from harness.perception import Perception
from harness.scenario import Scenario, spacing_warnings
from harness.timing import Stages

TRACE_COLUMNS = (
    ["t", "x", "y", "theta", "theta_pl", "l"]
    + [f"{c}_{a}" for c in ("vs", "oa", "ob") for a in ("v", "omega", "varpi")]
    + ["v", "omega", "varpi", "mu_oa", "mu_ob", "occlu", "avoid", "leave",
       "d_occ_px", "d_bord_px", "d_av_m", "alpha_rad"]
    + [f"X{i}" for i in range(4)] + [f"Y{i}" for i in range(4)] + [f"z{i}" for i in range(4)]
    + [f"u{i}" for i in range(4)] + [f"v{i}" for i in range(4)]
    + ["visible", "clearance_m", "occluded"]
)


def _finite_or_none(x):
    return float(x) if x is not None and math.isfinite(x) else None


def make_controller(sc: Scenario) -> Controller:
    Xs, Ys, zs = sc.s_star()
    return Controller(sc.params, sc.geometry, sc.intrinsics, sc.limits, Xs, Ys, zs)


def _num(x) -> str:
    if x is None:
        return ""
    x = float(x)
    return "" if not math.isfinite(x) else repr(round(x, 9))


def atomic_write(path: Path, writer) -> None:
    """Write through a temporary file in the same folder, then rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            writer(fh)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


class Recorder:
    """Collects one trace row per period, and what the summary needs."""

    def __init__(self, sc: Scenario, u_star: np.ndarray, v_star: np.ndarray):
        self.sc = sc
        self.rows: list[list[str]] = []
        self.u_star, self.v_star = u_star, v_star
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
        self.cmd: list[np.ndarray] = []
        self.leave: list[bool] = []

    def feature_error_px(self, u, v) -> float:
        return float(np.max(np.hypot(u - self.u_star, v - self.v_star)))

    def __call__(self, obs, inp, out, gt) -> None:
        px = obs.features.points_px if obs.features is not None else np.full((4, 2), np.nan)
        u, v = px[:, 0], px[:, 1]
        err = self.feature_error_px(u, v)
        self.last_error_px = err
        if gt is not None:
            self.last_true_error_px = self.feature_error_px(gt.pixels[:, 0], gt.pixels[:, 1])
            self.collision |= gt.collision
            self.occluded_steps += gt.occluded > 0
            self.out_of_view_steps += gt.out_of_view > 0
            self.clearance.append(gt.clearance_m)
            self.xy.append((gt.x, gt.y, gt.theta, gt.theta_pl))
        self.lost_steps += out.lost
        self.faults += out.fault is not None
        self.t.append(obs.t)
        self.mu_oa.append(out.mu_oa)
        self.mu_ob.append(out.mu_ob)
        self.cmd.append(np.array(out.command))
        self.leave.append(bool(out.leave))

        def three(q):
            return [""] * 3 if q is None else [_num(c) for c in q]

        row = [_num(obs.t)]
        row += [_num(c) for c in (gt.x, gt.y, gt.theta, gt.theta_pl)] if gt is not None else [""] * 4
        row += [_num(obs.l)]
        row += three(out.qdot_vs) + three(out.qdot_oa) + three(out.qdot_ob) + three(out.command)
        row += [_num(out.mu_oa), _num(out.mu_ob), str(int(out.occlu)), str(int(out.avoid)), str(int(out.leave)),
                _num(out.d_occ_px), _num(out.d_bord_px), _num(out.d_av), _num(out.alpha)]
        row += [_num(c) for c in inp.X] + [_num(c) for c in inp.Y] + [_num(c) for c in inp.z]
        row += [_num(c) for c in u] + [_num(c) for c in v]
        row += [str(out.visible)]
        row += [_num(gt.clearance_m), str(gt.occluded)] if gt is not None else ["", ""]
        self.rows.append(row)

    def write_trace(self, path: Path) -> None:
        def w(fh):
            cw = csv.writer(fh)
            cw.writerow(TRACE_COLUMNS)
            cw.writerows(self.rows)
        atomic_write(path, w)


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


def run_scenario(sc: Scenario, driver_name: str | None = None, out_dir: str | Path | None = None,
                 progress: bool = False, plots: bool = True, driver_options: dict | None = None,
                 video: bool = True) -> dict:
    driver_name = driver_name or sc.driver
    out = Path(out_dir) if out_dir is not None else Path("results") / sc.name
    driver_options = dict(driver_options or {})
    sc = drivers.get_driver_class(driver_name).scenario_for(sc, **driver_options)
    controller = make_controller(sc)
    intr = sc.intrinsics
    u_star, v_star = intr.to_pixels(controller.X_star, controller.Y_star)
    rec = Recorder(sc, u_star, v_star)
    n_steps = int(math.floor(sc.duration / sc.Ts + 1e-9)) + 1

    stages = Stages()
    vid = None
    perception = None

    def tick(obs, inp, o, gt):
        nonlocal vid
        t0 = time.perf_counter()
        rec(obs, inp, o, gt)
        stages.add("logging", time.perf_counter() - t0)
        if video and obs.image is not None:
            t0 = time.perf_counter()
            if vid is None:
                from harness.video import VideoRecorder
                vid = VideoRecorder(out / "camera.mp4", sc, u_star, v_star)
            est = perception.last_sonar
            vid.add(obs, o, None if est is None else est.centre)
            stages.add("video", time.perf_counter() - t0)
        if progress and (len(rec.rows) % 50 == 0):
            print(f"  t={obs.t:7.2f}s  err={rec.last_error_px:8.2f}px  mu_oa={o.mu_oa:.2f} mu_ob={o.mu_ob:.2f}",
                  file=sys.stderr, flush=True)

    def converged(o) -> bool:
        return (not o.lost and rec.last_error_px <= sc.converged_px and o.mu_oa == 0 and o.mu_ob == 0)

    wall0 = time.perf_counter()
    stats = None
    loop_wall = math.nan
    if driver_name in ("hil", "robot") and "log" not in driver_options:
        driver_options["log"] = str(out / "can.log")
    driver = drivers.create(driver_name, sc, **driver_options)
    if hasattr(driver, "stages"):
        driver.stages = stages
    interrupted = None
    try:
        with driver:
            info = driver.info()
            perception = Perception.for_run(sc, driver, stages)
            loop0 = time.perf_counter()
            stats = run_loop(driver, controller, perception, sc.Ts, n_steps, on_tick=tick, should_stop=converged,
                             stages=stages)
            loop_wall = time.perf_counter() - loop0
    except KeyboardInterrupt as exc:
        interrupted = "interrupted"
        interrupt_exc = exc
        info = driver.info() if driver.state != "unconfigured" else {}
    except drivers.DriverError as exc:
        if driver.state == "unconfigured" or not rec.rows:
            raise                                  # nothing ran: no outputs to write
        interrupted = "driver error"
        interrupt_exc = exc
        info = {}
    finally:
        if vid is not None:
            vid.close()
    wall = time.perf_counter() - wall0
    sim_time = rec.t[-1] if rec.t else 0.0
    final_err = rec.last_error_px
    success = (interrupted is None and math.isfinite(final_err) and final_err <= sc.success_px
               and not rec.collision and rec.occluded_steps == 0 and rec.out_of_view_steps == 0)
    Xs, Ys, zs = sc.s_star()
    p = sc.params
    summary = {
        "scenario": sc.name,
        "scenario_file": sc.path,
        "driver": driver_name,
        "driver_info": info,
        "seed": sc.seed,
        "success": bool(success),
        "stopped_by": interrupted or (stats.stopped_by if stats else "error"),
        "collision": bool(rec.collision),
        "min_clearance_m": _finite_or_none(min(rec.clearance, default=math.inf)),
        "occluded_steps": int(rec.occluded_steps),
        "out_of_view_steps": int(rec.out_of_view_steps),
        "lost_steps": int(rec.lost_steps),
        "numerical_faults": int(rec.faults),
        "final_feature_error_px": final_err if math.isfinite(final_err) else None,
        "final_feature_error_true_px": rec.last_true_error_px if math.isfinite(rec.last_true_error_px) else None,
        "steps": len(rec.rows),
        "Ts": sc.Ts,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "realtime_factor": (sim_time / wall) if wall > 0 else None,
        "deadline_misses": stats.deadline_misses if stats else None,
        "mu_oa_max": float(max(rec.mu_oa, default=0.0)),
        "mu_ob_max": float(max(rec.mu_ob, default=0.0)),
        "episodes": sorted(episodes(rec.t, rec.mu_oa, "oa")
                           + episodes(rec.t, rec.mu_ob, "ob", rec.xy, sc.cylinders, rec.mu_oa, rec.leave),
                           key=lambda e: (e["t_start"], e["controller"])),
        "camera": {k: getattr(sc.camera, k) for k in ("fx", "fy", "cx", "cy", "width", "height")},
        "robot": {"Dx": sc.robot.Dx, "a": sc.robot.a, "b": sc.robot.b,
                  "wheel_radius": sc.robot.wheel_radius, "wheel_separation": sc.robot.wheel_separation},
        "control": {"lambda_vs": p.lambda_vs, "lambda_oa": p.lambda_oa, "lambda_ob": p.lambda_ob,
                    "beta_oa": p.beta_oa, "beta_ob": p.beta_ob, "k": p.k, "v_r": p.v_r,
                    "D_minus": p.D_minus, "D_0": p.D_0, "D_plus": p.D_plus,
                    "d_minus": p.d_minus, "d_0": p.d_0, "d_plus": p.d_plus, "interaction": p.interaction},
        "s_star": [float(v) for pair in zip(Xs, Ys) for v in pair],
        "z_star": [float(v) for v in zs],
        "warnings": spacing_warnings(sc),
        "tick_ms": 1e3 * loop_wall / max(stages.ticks, 1) if math.isfinite(loop_wall) else None,
        "timing_ms_per_tick": stages.per_tick_ms(),
        "video": "camera.mp4" if vid is not None and vid.frames else None,
    }
    if hasattr(driver, "can_report"):
        summary["can"] = driver.can_report()
        summary["can_log"] = "can.log" if driver_options.get("log") else None
    if stats is not None and stats.errors:
        summary["loop_errors"] = stats.errors
    if interrupted == "driver error":
        summary["error"] = str(interrupt_exc)
    out.mkdir(parents=True, exist_ok=True)
    rec.write_trace(out / "trace.csv")
    atomic_write(out / "summary.json", lambda fh: json.dump(summary, fh, indent=2))
    if plots and rec.rows:
        from harness.plots import write_plots
        write_plots(out / "plots", sc, rec)
    if interrupted:
        raise interrupt_exc
    return summary
