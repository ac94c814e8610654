"""A scenario run as a library call — build → run → summarise → write — and the run
contract the CLI writes: summary.json, trace.csv, plots/ and, for backends with a
camera image, camera.mp4 (docs/reference.md, "Run outputs").

``simulate`` returns a typed ``RunResult`` and needs no files; ``run_scenario``
writes the outputs too. ``trace.csv`` is streamed as the run goes. Video is an
observer of the loop; the summary's schema is ``harness.summary.Summary``; each
backend names the files it writes (``Driver.output_files``) and what its sections of
the summary say went wrong (``Driver.findings``), so nothing here branches on a
driver.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import drivers
from harness.control import Controller
from harness.loop import run_loop
from harness.perception import Perception
from harness.summary import Recorder, summarise
from harness.scenario import Scenario
from drivers.base import staged_path
from harness.config import ConfigError
from harness.trace import TRACE_COLUMNS, TraceRows, TraceWriter, atomic_write  # noqa: F401 (re-exported)

__all__ = ["TRACE_COLUMNS", "RunResult", "atomic_write", "build", "execute", "make_controller",
           "run_scenario", "simulate", "write_outputs"]


def desired_features(sc: Scenario):
    """(X*, Y*, z*): eq. 2's s*, the desired pose's projection through the scenario's
    camera, or with controller.yaml ``desired_features: taught`` the features the
    (impaired) camera measures there, as a robot's s* is taught by showing it the goal;
    z* stays the model's (the interaction matrix's depths, eq. 3)."""
    Xs, Ys, zs = sc.s_star()
    if sc.control.desired_features == "taught" and sc.impairments is not None:
        from drivers.impaired_camera import taught_features
        Xs, Ys = taught_features(sc)
    return Xs, Ys, zs


def make_controller(sc: Scenario) -> Controller:
    Xs, Ys, zs = desired_features(sc)
    return Controller(sc.control, sc.geometry, sc.camera, sc.robot.limits, Xs, Ys, zs, sc.Ts)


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
    driver_class: type            # the backend's class (the instance may be a wrapper around it)
    observers: list = field(default_factory=list)
    video: object = None


class _Banner:
    """A line on stderr at the first period."""

    def __init__(self, text: str):
        self.text = text

    def __call__(self, obs, seen, inp, out, gt) -> None:
        if self.text:
            print(self.text, file=sys.stderr, flush=True)
            self.text = None


class _Progress:
    """A line on stderr every 50 periods."""

    def __init__(self, rec: Recorder):
        self.rec = rec

    def __call__(self, obs, seen, inp, out, gt) -> None:
        if self.rec.steps % 50 == 0:
            print(f"  t={obs.t:7.2f}s  err={self.rec.last_error_px:8.2f}px  mu_oa={out.mu_oa:.2f} "
                  f"mu_ob={out.mu_ob:.2f}", file=sys.stderr, flush=True)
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
    if sc.control.desired_features == "taught" and not cls.simulated:
        raise ConfigError(sc.path, "control.desired_features",
                          f"taught: s* is taught from a simulated camera; the {driver_name} backend's would be "
                          "taught from its own camera at the goal, which the harness does not do yet (use model)")
    if out is not None:
        for key, name in cls.output_files.items():
            options.setdefault(key, str(Path(out) / name))
    controller = make_controller(sc)
    u_star, v_star = sc.camera.to_pixels(controller.X_star, controller.Y_star)
    rec = Recorder(u_star, v_star, TraceWriter(Path(out) / "trace.csv") if out is not None else sink, sc.Ts)
    rec.intrinsics = sc.camera
    if sc.impairments is not None:
        from drivers.impaired import ImpairedDriver
        driver = ImpairedDriver(cls, sc, **options)
    else:
        driver = cls(sc, **options)
    run = Run(sc, driver_name, driver, controller, rec, cls)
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
    OpenCV can take seconds on a slow machine, and a receiving thread running meanwhile
    falls behind the feedback), and the perception is built before activate() starts the command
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

    def tick(obs, seen, inp, o, gt):
        t0 = time.perf_counter()
        rec(obs, seen, inp, o, gt)
        t1 = time.perf_counter()
        stages.add("logging", t1 - t0)
        for ob in observers[1:]:
            ob(obs, seen, inp, o, gt)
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
    summary = summarise(run, stats, info, time.perf_counter() - wall0, loop_wall, interrupted, exc)
    res = RunResult(summary.to_json(), np.array(run.recorder.xy, float).reshape(-1, 4))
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


HARNESS_FILES = ("camera.mp4", "traceback.txt")       # the video; the CLI's traceback of an internal error


def earlier_outputs(out: Path, produced: set[str]) -> list[Path]:
    """The files in ``out`` an earlier run wrote that this one did not (``produced``):
    the harness's own, and those a registered backend names (``Driver.output_files``).
    The backends are looked up only for a file that is there to be judged, so a run
    into a fresh folder loads none, and one that cannot be loaded wrote nothing."""
    present = {p.name for p in out.iterdir() if p.is_file()} - produced - {"summary.json", "trace.csv"}
    if not present:
        return []
    names = set(HARNESS_FILES)
    if present - names:
        for name in drivers.available():
            try:
                names.update(drivers.get_driver_class(name).output_files.values())
            except Exception:       # a plugin that fails to import: it wrote nothing here
                pass
    return [out / n for n in sorted(present & names)]


def write_outputs(out: Path, run: Run, res: RunResult, plots: bool = True) -> None:
    """summary.json (atomically), the streamed trace.csv and the backend's staged files
    under their final names, plots/. A file of an earlier run in the same folder that
    this run does not write again (``earlier_outputs``) is removed, so the folder holds
    one run."""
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
    for path in earlier_outputs(out, produced):
        path.unlink(missing_ok=True)
    atomic_write(out / "summary.json", lambda fh: json.dump(res.summary, fh, indent=2))
    if not (plots and res.summary["steps"]):
        _remove_plots(out / "plots")        # an earlier run's: the folder holds one run
    else:
        try:
            import matplotlib  # noqa: F401  (the sim extra's; the robot's core install has none)
        except ImportError:
            print("harness: plots not written: matplotlib is not installed (the core install; the sim extra "
                  "has it, or pass --no-plots)", file=sys.stderr)
            return
        from harness.run_plots import write_plots
        write_plots(out / "plots", run.sc, out / "trace.csv")


def _remove_plots(folder: Path) -> None:
    """An earlier run's plots (the PNGs ``write_plots`` writes), and the folder if that
    leaves it empty."""
    if not folder.is_dir():
        return
    from harness.run_plots import PLOTS
    for name in PLOTS:
        (folder / name).unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:
        pass                        # something else of the user's is in it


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
