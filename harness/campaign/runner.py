"""Where a campaign's runs execute: local worker processes, or Ray tasks.

A task is a plain function of its inputs (``run_task``: a standalone scenario
document, the backend and its options) returning a plain dict. Workers keep what
is costly to set up between tasks: their imports and, for PyBullet, one DIRECT
client that each run resets instead of reconnecting.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import wait

OUTCOMES = ("success", "collision", "blocked", "occluded", "lost", "not_converged", "error", "rejected")
RATED = OUTCOMES[:6]      # the controller's outcomes, the ones a rate counts (not error, not rejected)
_USED: set = set()             # the backend classes this worker ran (their shared resources, closed at exit)
# A worker process is replaced after this many runs: PyBullet keeps every obstacle
# mesh it has loaded (one file a shape) for the life of the process, reconnects or
# not, so a rendered worker still grows with every run (harness bench --worker-memory measures
# it); a fresh process every 200 runs bounds that growth for a few seconds of start-up.
# Scenario i is a pure function of its inputs, so which process runs it changes nothing.
WORKER_MAX_RUNS = 200


@dataclass
class Task:
    index: int
    scenario: dict             # standalone scenario document (harness.scenario.scenario_to_dict)
    driver: str
    options: dict = field(default_factory=dict)
    attempts: int = 0


def outcome(summary: dict) -> str:
    """success; else the first of collision, blocked (stopped: the desired pose
    cannot be reached outside ξ−), occluded, lost (out of view, not detected, a
    point never seen that the seen ones cannot place (target_unseen), or, with
    occlusion accept/both, estimated for longer than max_estimate_age_s),
    not_converged. With accept/both an occlusion alone is no failure. A run a driver
    error cut short is an ``error``: it says nothing of the controller."""
    if summary["stopped_by"] == "driver error":
        return "error"
    if summary["success"]:
        return "success"
    if summary["collision"]:
        return "collision"
    if summary["stopped_by"] == "blocked":
        return "blocked"
    if summary["stopped_by"] in ("target_lost", "target_unseen"):   # an estimate too old; a board unplaceable
        return "lost"
    avoid = summary.get("control", {}).get("occlusion", "avoid") == "avoid"     # a summary without the key: avoid
    if summary["occluded_steps"] and avoid:
        return "occluded"
    if (summary["out_of_view_steps"] and avoid) or summary["lost_steps"]:
        return "lost"
    return "not_converged"


def _options(driver: str, options: dict) -> dict:
    """The backend's options for a run in this worker (``Driver.worker_options``)."""
    import drivers
    cls = drivers.get_driver_class(driver)
    _USED.add(cls)
    return cls.worker_options(options)


def run_task(task: Task) -> dict:
    """Run one scenario; an exception inside the run is a result (``error`` with its
    traceback), never raised. Failures carry their trace rows and trajectory."""
    from harness.campaign.robustness import robustness
    from harness.run import simulate
    from harness.scenario import REPO, scenario_from_dict
    from harness.timing import harness_ms

    t0 = time.perf_counter()
    res = {"index": task.index, "attempts": task.attempts + 1, "pid": os.getpid()}
    try:
        # relative file names in the document (the URDF) are the package's own
        sc = scenario_from_dict(task.scenario, REPO / f"<campaign #{task.index}>", check=False)
        r = simulate(sc, task.driver, _options(task.driver, task.options), trace=True)
    except Exception:
        res.update(outcome="error", error=traceback.format_exc(), wall_time_s=time.perf_counter() - t0)
        return res
    s = r.summary
    res.update(outcome=outcome(s), final_error_px=s["settled_feature_error_px"],   # the one success is judged on
               min_clearance_m=s["min_clearance_m"], mu_oa_max=s["mu_oa_max"], mu_ob_max=s["mu_ob_max"],
               episodes=len(s["episodes"]), steps=s["steps"], sim_time_s=s["sim_time_s"],
               stopped_by=s["stopped_by"], wall_time_s=time.perf_counter() - t0,
               tick_ms=s["tick_ms"], harness_ms=harness_ms(s["tick_ms"], s["timing_ms_per_tick"]),
               # what the shadow pass did: on, off or none ("on (it cannot be switched off here: …)" is on)
               shadow_pass=s["driver_info"].get("shadow_pass", "").split(" ", 1)[0] or None)
    res.update(robustness(s, res["outcome"], sc.duration, sc.success_px))
    if res["outcome"] == "error":
        res["error"] = f"driver error after {s['steps']} periods: {s.get('error', 'unknown')}\n"
    if res["outcome"] != "success":
        res["trace"] = r.trace.rows()
    return res


def _died(task: Task, why: str) -> dict:
    return {"index": task.index, "attempts": task.attempts, "outcome": "error",
            "error": f"no result on each of {task.attempts} tries: the worker {why}"}


# -- local processes --------------------------------------------------------------
def _start_quietly(proc) -> None:
    """Start a worker process so that a stop signal cannot cut its start short: SIGTERM
    is held until the start-up data is written (cut short, the child prints an
    EOFError traceback), and SIGINT is ignored meanwhile, which the child inherits
    through exec (Ctrl-C in a terminal reaches the whole process group; the parent
    stops the campaign). A Ctrl-C within those few milliseconds is lost."""
    if threading.current_thread() is not threading.main_thread():
        proc.start()                    # signal handlers belong to the main thread
        return
    held = []
    old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
    old_term = signal.signal(signal.SIGTERM, lambda sig, frame: held.append(frame))
    try:
        proc.start()
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    if held and callable(old_term):
        old_term(signal.SIGTERM, held[0])
    elif held and old_term == signal.SIG_DFL:
        os.kill(os.getpid(), signal.SIGTERM)


def _serve(conn) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)        # the parent stops the campaign
    while True:
        task = conn.recv()
        if task is None:
            for cls in _USED:
                cls.close_worker()
            return
        conn.send(run_task(task))


class _Worker:
    def __init__(self, ctx):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child,), daemon=True)
        _start_quietly(self.proc)
        child.close()
        self.task: Task | None = None
        self.since = 0.0
        self.runs = 0

    def give(self, task: Task) -> bool:
        """Hand over ``task``; False when the worker is gone."""
        self.task, self.since = task, time.monotonic()
        try:
            self.conn.send(task)
            return True
        except OSError:
            return False

    def result(self) -> dict | None:
        try:
            return self.conn.recv() if self.conn.poll() else None
        except (EOFError, OSError):
            return None

    def stop(self, grace_s: float = 0.0) -> None:
        if grace_s and self.proc.is_alive():
            try:
                self.conn.send(None)                 # finish cleanly (its PyBullet client closes)
            except OSError:
                pass
            self.proc.join(grace_s)
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(5)
        self.conn.close()


class LocalPool:
    """Worker processes kept between batches of tasks (``results``): a search that
    submits one batch after another pays their start-up once. A worker that dies, or
    runs one task longer than ``timeout_s``, is replaced and its task tried again,
    ``retries`` times, then recorded as an error. A worker that has run ``max_runs``
    tasks is replaced by a fresh process (``WORKER_MAX_RUNS``)."""

    def __init__(self, workers: int, retries: int = 1, timeout_s: float | None = None,
                 max_runs: int | None = None):
        self.ctx = mp.get_context("spawn")
        self.workers, self.retries, self.timeout_s = max(1, workers), retries, timeout_s
        self.max_runs = WORKER_MAX_RUNS if max_runs is None else max_runs
        self.pool: list[_Worker] = []

    def _lost(self, pending: deque, i: int, why: str):
        w = self.pool[i]
        task = w.task
        task.attempts += 1
        w.stop()
        self.pool[i] = _Worker(self.ctx)
        if task.attempts <= self.retries:
            pending.appendleft(task)
            return None
        return _died(task, why)

    def _hand_out(self, pending: deque) -> None:
        pool = self.pool
        for i, w in enumerate(pool):
            if w.task is None and pending and w.runs >= self.max_runs:
                w.stop(grace_s=5.0)                 # its quota: a fresh process for the next task
                w = pool[i] = _Worker(self.ctx)
            if w.task is None and pending and not w.give(pending.popleft()):
                pending.appendleft(w.task)
                w.task = None
                w.stop()
                pool[i] = _Worker(self.ctx)

    def results(self, tasks):
        """Yield each task's result as it finishes."""
        pending = deque(tasks)
        while len(self.pool) < min(self.workers, len(pending)):
            self.pool.append(_Worker(self.ctx))
        timeout_s = self.timeout_s
        while pending or any(w.task for w in self.pool):
            self._hand_out(pending)
            busy = [w for w in self.pool if w.task is not None]
            ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy],
                         timeout=None if timeout_s is None else 1.0)
            for i, w in enumerate(self.pool):
                if w.task is None:
                    continue
                out = None
                if w.conn in ready or w.proc.sentinel in ready:
                    res = w.result()
                    if res is not None:
                        w.task = None
                        w.runs += 1
                        yield res
                        continue
                    if not w.proc.is_alive():
                        out = self._lost(pending, i, f"died (exit code {w.proc.exitcode})")
                        if out is None:
                            continue
                if out is None and timeout_s is not None and time.monotonic() - w.since > timeout_s:
                    out = self._lost(pending, i, f"was still running after {timeout_s:g} s (killed)")
                if out is not None:
                    yield out

    def close(self) -> None:
        for w in self.pool:
            w.stop(grace_s=1.0 if w.task is None else 0.0)
        self.pool = []


def local_results(tasks, workers: int, retries: int = 1, timeout_s: float | None = None,
                  max_runs: int | None = None):
    """Yield each task's result as it finishes, on ``workers`` processes (LocalPool)."""
    pool = LocalPool(workers, retries, timeout_s, max_runs)
    try:
        yield from pool.results(tasks)
    finally:
        pool.close()


# -- Ray ---------------------------------------------------------------------------
class RayPool:
    """Ray tasks: on the cluster at ``address``, or on a local instance of ``workers``
    CPUs, Ray started once for every batch (``results``) and shut down by ``close``
    (when this pool started it). Ray retries a task whose worker died ``retries``
    times; then it is recorded as an error."""

    def __init__(self, address: str | None, workers: int, retries: int = 1):
        try:
            import ray
        except ImportError:
            from drivers.errors import DriverConfigurationError
            raise DriverConfigurationError("--backend ray needs Ray: pip install '.[cluster]'") from None
        from harness.scenario import REPO

        self.ray, self.retries = ray, retries
        kwargs = {"include_dashboard": False, "logging_level": "ERROR", "log_to_driver": False}
        if address is None:
            kwargs["num_cpus"] = workers
        elif (REPO / "pyproject.toml").exists():
            # the cluster runs this checkout's code (uploaded once; .gitignore'd files stay here)
            kwargs["runtime_env"] = {"working_dir": str(REPO), "excludes": [".git", ".venv", "results", "docs"]}
        self.started = not ray.is_initialized()
        if self.started:
            ray.init(address=address, **kwargs)
        # max_calls: Ray's own fresh worker process every WORKER_MAX_RUNS tasks (see there)
        self.remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False,
                                 max_calls=WORKER_MAX_RUNS)(run_task)

    def results(self, tasks):
        """Yield each task's result as it finishes."""
        ray = self.ray
        refs = {}
        try:
            refs = {self.remote.remote(t): t for t in tasks}
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        yield ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        task.attempts = self.retries + 1
                        res = _died(task, f"died ({type(exc).__name__})")
                        res["error"] += f"\n{exc}"
                        yield res
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False


def ray_results(tasks, address: str | None, workers: int, retries: int = 1):
    """Yield each task's result from Ray tasks (RayPool)."""
    pool = RayPool(address, workers, retries)
    try:
        yield from pool.results(tasks)
    finally:
        pool.close()
