"""``harness bench --markdown``: the bench's figures as Markdown, one row a figure
with what it is, its goal where it has one and whether the run met it, under a line
naming the machine and the date. BENCHMARKS.md is this module's output, whole."""

from __future__ import annotations

import datetime
import os
import platform
import re
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Goal:
    """A figure's goal as the table states it, and the test of a measured value
    (``figures``: the whole run's, for a goal that scales with another figure)."""
    text: str
    met: Callable[[object, dict], bool]


def _at_most(limit: float, unit: str, why: str = "") -> Goal:
    return Goal(f"≤ {limit:g} {unit}{why}".strip(), lambda v, _: v <= limit)


def _at_least(limit: float, unit: str, why: str = "") -> Goal:
    text = f"≥ ×{limit:g}" if unit == "×" else f"≥ {limit:g} {unit}"
    return Goal(f"{text}{why}".strip(), lambda v, _: v >= limit)


def _below(limit: float, unit: str, why: str = "") -> Goal:
    return Goal(f"< {limit:g} {unit}{why}".strip(), lambda v, _: v < limit)


def _all(text: str) -> Goal:
    """A ``"k/n"`` figure whose goal is every one of the n."""
    def met(v, _):
        k, _, n = str(v).partition("/")
        return k == n
    return Goal(text, met)


YES = Goal("yes", lambda v, _: v is True)
# the goal: 1,000 isolated kinematic scenarios on 2 local workers in ≤ 90 s, scaled to the bench's count
CAMPAIGN_WALL = Goal("≤ 0.09 s × runs (1,000 in ≤ 90 s)",
                     lambda v, f: v <= 0.09 * f["campaign_scaling_runs"])
# a rendered campaign is paid in render time: the harness's own share of a rendered tick under 10 %
RENDERED_SHARE = _below(10, "%")
# the geometric tick's harness share below 34 %, its first measured value (the goal's text says so)
GEOMETRIC_SHARE = _below(34, "%", " (down from the first 34 %)")

STAGES = {
    "pb_render": "PyBullet's getCameraImage (RGB and depth)",
    "pb_physics": "PyBullet's physics, 36 steps at 240 Hz",
    "pb_ground_truth": "PyBullet's occlusion rays, contacts and closest points (ground truth)",
    "pb_state": "PyBullet's base pose, joint states and pan link",
    "detect_pnp": "ArUco detection in a window around the last detection, solvePnP",
    "occluder": "the occluder's borders from the depth image",
    "sonar_fit": "the sonar echoes' circle fit and the obstacle track",
    "sonar_model": "the sonar ring (harness.sonar_ring: each group fired from its own pose)",
    "depth_linearise": "the depth buffer to metres, where perception reads it",
    "geometric_sensors": "the exact sensors (projection, silhouette, obstacle model)",
    "control": "the controller's step",
    "logging": "the trace row and the summary's bookkeeping",
    "motor_pi": "the drives' integral terms",
    "video": "camera.mp4's frame (drawn, handed to the encoder thread)",
    "camera_model": "the camera impairments' image model",
    "unaccounted": "the tick less every named stage (the loop's glue)",
}

# what a group of a key pattern stands for in a description (else the group itself)
LABELS = {
    "one": "one scan", "tracked": "tracked (what the controller gets)",
    "local_w1": "1 local worker process", "local_w2": "2 local worker processes",
    "ray_w2": "Ray tasks on a local 2-CPU instance",
    "recycled": "reconnected every 10 runs (shipped)", "kept": "one connection kept throughout",
    "ideal": "no impairments", "impaired": "every timing and actuator model on",
    "compensated": "every timing and actuator model on, and the controller's compensations",
    "ideal_camera": "camera at its defaults", "camera": "every camera model on",
}

# (section, key pattern, unit, what the figure is, goal); a pattern's groups fill the
# description's {0}, {1}, ... (through LABELS); the first pattern that matches a key describes it
_ROWS: list[tuple[str, str, str, str, Goal | None]] = []


def _row(section: str, pattern: str, unit: str, meaning: str, goal: Goal | None = None) -> None:
    _ROWS.append((section, pattern, unit, meaning, goal))


S = "Control core and kinematic backend (paper mission)"
_row(S, "control_tick_median_us", "µs", "the controller's step, median over every tick of the mission replayed",
     _at_most(100, "µs"))
_row(S, "control_tick_p99_us", "µs", "the controller's step, 99th percentile")
_row(S, "control_ticks_measured", "", "controller steps timed")
_row(S, "control_tick_vs_only_median_us", "µs", "the controller's step, median, visual servoing alone")
_row(S, "control_tick_with_oa_or_ob_median_us", "µs", "the controller's step, median, with q̇_oa or q̇_ob computed")
_row(S, "kinematic_paper_sim_time_s", "s", "simulated time of the kinematic mission")
_row(S, "kinematic_paper_steps", "", "periods of the kinematic mission")
_row(S, "kinematic_paper_realtime_factor", "×", "kinematic mission's real-time factor (harness run, files written)")
_row(S, "kinematic_paper_tick_us", "µs", "kinematic mission's whole loop a period (driver, perception, control, trace)")

S = "CAN codec and the HIL loop (python-can's in-process bus, kinematic world, 15 s)"
_row(S, "can_encode_us_per_frame", "µs", "WheelCommand encode (cantools, counter, CRC)")
_row(S, "can_decode_us_per_frame", "µs", "WheelCommand validated decode (DLC, CRC, cantools)")
_row(S, "can_feedback_listener_us_per_frame", "µs", "the controller's receive path, a WheelSpeedFeedback frame")
_row(S, "hil_virtual_realtime_factor", "×", "HIL real-time factor (a wall-clock backend: ×1 by design)")
_row(S, "hil_virtual_deadline_misses", "", "HIL periods that missed their deadline")
_row(S, "hil_virtual_tx_deviation_p99_ms", "ms",
     "WheelCommand TX period deviation, p99 (check-frames on can.log; the goal ≤ 1 ms is the broadcast "
     "manager's on a host vcan0, which this bus is not)")
_row(S, "hil_virtual_tx_deviation_(p50|max)_ms", "ms", "WheelCommand TX period deviation, {0}")
_row(S, "hil_virtual_frames_ok", "", "check-frames passes on the run's can.log", YES)

S = "PyBullet backend, paper mission, video off (the median of the runs)"
_row(S, "pybullet_(geometric|rendered)_success", "", "{0} mission succeeds", YES)
_row(S, "pybullet_(geometric|rendered)_steps", "", "{0} mission's periods")
_row(S, "pybullet_(geometric|rendered)_sim_time_s", "s", "{0} mission's simulated time")
_row(S, "pybullet_rendered_realtime_factor_loop", "×", "rendered real-time factor, the loop", _at_least(6, "×"))
_row(S, "pybullet_geometric_realtime_factor_loop", "×", "geometric real-time factor, the loop", _at_least(100, "×"))
_row(S, "pybullet_(geometric|rendered)_realtime_factor_run", "×", "{0} real-time factor, the run (set-up included)")
_row(S, "pybullet_(geometric|rendered)_tick_ms", "ms", "{0} tick: wall time a 150 ms period")
_row(S, "pybullet_(geometric|rendered)_pybullet_calls_ms", "ms", "{0} tick's PyBullet calls (the pb_* stages)")
_row(S, "pybullet_(geometric|rendered)_harness_overhead_ms", "ms",
     "{0} tick's harness work: the tick less PyBullet's calls")
_row(S, "pybullet_rendered_harness_overhead_pct", "%", "rendered tick's harness share (harness run)", RENDERED_SHARE)
_row(S, "pybullet_geometric_harness_overhead_pct", "%", "geometric tick's harness share (harness run)",
     GEOMETRIC_SHARE)
_row(S, "pybullet_(geometric|rendered)_campaign_harness_overhead_ms", "ms",
     "{0} tick's harness work as a campaign worker runs it (no files)")
_row(S, "pybullet_rendered_campaign_harness_overhead_pct", "%", "rendered tick's harness share, campaign worker",
     RENDERED_SHARE)
_row(S, "pybullet_geometric_campaign_harness_overhead_pct", "%", "geometric tick's harness share, campaign worker",
     GEOMETRIC_SHARE)
_row(S, "pybullet_rendered_renderer", "", "the renderer (egl: the EGL plugin; tiny: TinyRenderer, no EGL)")
_row(S, "pybullet_rendered_shadow_pass", "", "the EGL plugin's shadow-map pass (off by default: about half a frame)")
_row(S, "pybullet_(geometric|rendered)_stage_(\\w+?)_ms", "ms", "{0} tick's stage `{1}`: {stage}")
_row(S, "pybullet_rendered_video_stage_ms", "ms", "rendered tick's `video` stage, with camera.mp4 on")
_row(S, "pybullet_rendered_video_on_realtime_factor_loop", "×", "rendered real-time factor, the loop, camera.mp4 on")

S = "The rendered mission replayed on its own frames (the same trace, the render taken out)"
_row(S, "pybullet_rendered_replay_harness_ms", "ms", "harness work a tick, frames replayed, no render")
_row(S, "pybullet_rendered_replay_render_ms", "ms", "pb_render a tick while replayed (serving a recorded frame)")
_row(S, "pybullet_rendered_replay_with_render_harness_ms", "ms",
     "harness work a tick, frames replayed after a render thrown away (what the render costs the harness's caches)")
_row(S, "pybullet_rendered_replay_with_render_render_ms", "ms", "pb_render a tick, the render thrown away")
_row(S, "pybullet_rendered_replay_rendered_run_tick_ms", "ms", "the recorded rendered run's tick")
_row(S, "pybullet_rendered_replay_rendered_run_harness_ms", "ms", "the recorded rendered run's harness work a tick")
_row(S, "pybullet_rendered_replay_harness_pct_of_rendered_tick", "%",
     "replayed harness work as a share of the rendered run's tick")

S = "Sonar obstacle model along the paper mission's path, against the exact cylinders in ξ+"
_row(S, "sonar_path_periods_in_xi_plus", "", "periods scored (inside ξ+, over every noise draw)")
_row(S, "sonar_path_seeds", "", "noise draws of the ring")
_row(S, "sonar_(one|tracked)_normal_err_p95_rad", "rad", "normal at Q, error p95, {0}")
_row(S, "sonar_(one|tracked)_normal_err_max_rad", "rad", "normal at Q, worst error, {0}")
_row(S, "sonar_(one|tracked)_normal_err_over_0.15_rad", "", "periods with the normal off by > 0.15 rad, {0}")
_row(S, "sonar_(one|tracked)_d_av_err_p95_m", "m", "d_av, error p95, {0}")
_row(S, "sonar_(one|tracked)_d_av_err_max_m", "m", "d_av, worst error, {0}")

S = "Rendered HIL paper mission (in-process bus, motor node thread) against one direct pybullet run"
_row(S, "hil_rendered_direct_success", "", "the direct run succeeds", YES)
_row(S, "hil_rendered_successes", "", "HIL runs that succeed", _all("every run"))
_row(S, "hil_rendered_camera_offset_max_mm", "mm", "worst final camera position off the direct run's",
     _at_most(20, "mm", " (the stated tolerance)"))
_row(S, "hil_rendered_pan_heading_offset_max_mrad", "mrad", "worst final pan heading off the direct run's",
     _at_most(10, "mrad", " (the stated tolerance)"))
_row(S, "hil_rendered_realtime_factor", "×", "HIL real-time factor, median (×1 by design)")
_row(S, "pybullet_rendered_seed_successes", "", "direct rendered missions with seeds 0..N−1 that succeed (--seeds)",
     _all("every seed"))
_row(S, "pybullet_rendered_seeds_failed", "", "the seeds that failed")

S = "Campaign scaling (--campaign N: isolated, kinematic, side by side)"
_row(S, "campaign_scaling_runs", "", "in-scope scenarios run by each")
_row(S, "campaign_local_w2_wall_s", "s", "wall time, 2 local worker processes", CAMPAIGN_WALL)
_row(S, "campaign_(local_w1|ray_w2)_wall_s", "s", "wall time, {0}")
_row(S, "campaign_(local_w1|local_w2|ray_w2)_successes", "", "successes, {0}")
_row(S, "campaign_speedup_w2_over_w1", "×", "speed-up of 2 workers over 1")
_row(S, "ray", "", "Ray")
_row(S, "ray_local_init_s", "s", "ray.init of a local 2-CPU instance")
_row(S, "ray_overhead_ms_per_task", "ms", "Ray's extra wall time a task over the 2-process pool")

S = "Hidden-target estimate (--estimation): worst point's error after each age hidden, px at f = 500"
_row(S, "estimation_(kinematic|pybullet)_(paper|avoidance)_(\\w+?)_([\\d.]+)s_(median|max)_px", "px",
     "{0}, {1} starts, {2}: {4} after {3} s hidden")
_row(S, "estimation_(kinematic|pybullet)_(paper|avoidance)_starts", "", "{0}, {1}: start periods scored")

S = "Impairments' cost (--impairments)"
_row(S, "impairments_kinematic_(ideal|impaired|compensated)_tick_us", "µs",
     "kinematic tick, {0}")
_row(S, "impairments_kinematic_ratio", "×", "impaired kinematic tick over the ideal one")
_row(S, "impairments_kinematic_compensated_ratio", "×", "compensated kinematic tick over the ideal one")
_row(S, "impairments_rendered_(ideal_camera|camera)_tick_ms", "ms",
     "rendered tick, {0}")
_row(S, "impairments_rendered_camera_added_ms", "ms", "what the camera models add to the rendered tick")
_row(S, "impairments_rendered_camera_model_stage_ms", "ms", "the camera model's own stage")

S = "The sonar ring in exact geometry (--sonar-ring: harness.sonar_ring, 16 sensors)"
_row(S, "sonar_ring_(paper|room)_ms", "ms", "a period's ring on the {0} scene", _at_most(0.3, "ms", " a period"))
_row(S, "sonar_ring_(paper|room)_obstacles", "", "{0} scene: circles, faces and edges")

S = ("harness falsify against random sampling (--falsify N: seeds 0..N-1, kinematic; each stopped after the "
     "batch of its first failure)")
_row(S, "falsify_driver", "", "backend")
_row(S, "falsify_batch", "", "runs a batch (harness falsify --batch)")
_row(S, "falsify_seeds", "", "seeds, each family and method")
_row(S, "falsify_cap_runs", "", "runs at most a seed (a search without a failure by then counts as beyond it)")
_row(S, "falsify_(\\w+?)_(random|search)_first_failure_runs", "", "{0}, {1}: runs to the first failure, seed by seed")
_row(S, "falsify_(\\w+?)_(random|search)_first_failure_median", "runs", "{0}, {1}: median runs to the first failure")
_row(S, "falsify_(\\w+?)_(random|search)_found", "", "{0}, {1}: seeds with a failure within the cap")
_row(S, "falsify_(\\w+?)_first_failure_ratio", "×", "{0}: random's median over the search's (0: the search's beyond the cap)",
     _at_least(5.0, "×"))
_row(S, "falsify_(\\w+?)_(random|search)_clusters_in_(\\d+)", "", "{0}, {1}: distinct failure clusters in {2} runs")
_row(S, "falsify_(\\w+?)_(random|search)_failures_in_(\\d+)", "", "{0}, {1}: failures in {2} runs")

S = "A rendered campaign worker's memory (--worker-memory N: N short runs on one PyBullet client)"
_row(S, "worker_memory_runs", "", "short rendered runs (0.6 s) on one client, each way")
_row(S, "worker_memory_(recycled|kept)_reconnect_every", "", "{0}: runs a connection (none: never reconnected)")
_row(S, "worker_memory_(recycled|kept)_rss_mb", "MB", "{0}: resident set after the warm-up and at the end")
_row(S, "worker_memory_(recycled|kept)_growth_mb_per_run", "MB", "{0}: resident set's growth a run")
_row(S, "worker_memory_(recycled|kept)_s_per_run", "s", "{0}: wall time a run")
_row(S, "worker_memory_(recycled|kept)", "", "{0}: the resident set (where /proc has none)")

#: run_bench's keys that the header line states instead of a row
HEADER_KEYS = ("machine", "python")


def describe(key: str) -> tuple[str, str, str, Goal | None] | None:
    """(section, unit, what the figure is, goal) for a bench key; None for a key
    this table does not know."""
    for section, pattern, unit, meaning, goal in _ROWS:
        m = re.fullmatch(pattern, key)
        if m:
            stage = STAGES.get(m.group(m.lastindex), "a stage of the loop") if "{stage}" in meaning else ""
            return section, unit, meaning.format(*(LABELS.get(g, g) for g in m.groups()), stage=stage), goal
    return None


def _value(v, unit: str) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, list):
        return ", ".join(str(x) for x in v) or "none"
    if isinstance(v, float):
        v = f"{v:.6g}"
    if unit == "×":
        return f"×{v}"
    return f"{v} {unit}".strip()


def verdict(key: str, v, figures: dict) -> str:
    """"met", "**not met**", "not measured" (a goal and no value), or "" (no goal)."""
    d = describe(key)
    goal = d[3] if d else None
    if goal is None:
        return ""
    if v is None:
        return "not measured"
    return "met" if goal.met(v, figures) else "**not met**"


def machine() -> dict[str, str]:
    """The machine the figures were measured on: CPU model, cores, OS, Python, the
    versions of numpy and pybullet, and its 1-minute load average now (taken before the
    bench starts, it says how busy others kept a shared machine)."""
    from importlib import metadata

    cpu = ""
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), "")
    except OSError:
        pass
    versions = {}
    for dist in ("numpy", "pybullet"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = "not installed"
    try:
        load = f"{os.getloadavg()[0]:.1f}"
    except (AttributeError, OSError):
        load = "unknown"
    return {"cpu": cpu or platform.processor() or platform.machine(), "cores": str(os.cpu_count()),
            "os": f"{platform.system()} {platform.release()} {platform.machine()}",
            "python": platform.python_version(), **versions, "load": load}


def render(figures: dict, command: str, host: dict[str, str] | None = None, date: str | None = None) -> str:
    """BENCHMARKS.md: the intro, the machine and the date, then one table a section of
    ``figures`` (run_bench's result, in its order). ``command``: the exact command
    line that measured them, which regenerates the file; ``host``: ``machine()`` as it
    was when the bench started."""
    host = host if host is not None else machine()
    date = date or datetime.date.today().isoformat()
    lines = [
        "# Benchmarks",
        "",
        "What `harness bench` measures on the shipped paper mission (`configs/scenarios/paper.yaml`, heard through the sonar ring): the",
        "controller's step, the kinematic, PyBullet (geometric and rendered sensors) and HIL loops, the CAN codec,",
        "the sonar obstacle model against the exact cylinders. Each figure is a median of repeated runs",
        "(`--quick`: fewer) and is never asserted by the tests: a shared machine's figures vary by tens of",
        "per cent from one run to the next, so compare runs made together on one machine. `harness bench --json`",
        "prints the same figures by key. *Harness work* is a tick's wall time less PyBullet's calls (the `pb_*`",
        "stages); the render dominates a rendered tick, so a faster renderer raises the harness's share.",
        "",
        "This file is generated; regenerate it with",
        "",
        "```",
        command,
        "```",
        "",
        "Other figures, printed by their own command (each takes `--markdown` too): `harness bench --estimation`",
        "(the hidden-target estimate's drift per integration scheme), `harness bench --impairments` (what the",
        "impairment models cost a period), `harness bench --worker-memory 100` (a rendered campaign worker's memory",
        "growth a run), `harness bench --seeds 40` (rendered missions over 40 sonar-noise seeds). The CAN figures on",
        "vcan0 (in a VM) come from `pytest -s tests/test_socketcan.py` (its `figures.json`).",
        "",
        f"Measured {date} on {host['cpu']}, {host['cores']} cores, {host['os']}; Python {host['python']}, "
        f"numpy {host['numpy']}, pybullet {host['pybullet']}; load average {host['load']} when it started."
        + (" With `--quick`: one run of each mission where the full bench takes the median of three, so these "
           "figures are noisier (the full bench takes several minutes on two cores)."
           if "--quick" in command.split() else ""),
    ]
    sections: dict[str, list[str]] = {}
    for key, v in figures.items():
        if key in HEADER_KEYS:
            continue
        d = describe(key)
        section, unit, meaning, goal = d if d else ("Other figures", "", "", None)
        sections.setdefault(section, []).append(
            f"| `{key}` | {meaning} | {_value(v, unit)} | {goal.text if goal else ''} | {verdict(key, v, figures)} |")
    for section, rows in sections.items():
        lines += ["", f"## {section}", "", "| figure | what | measured | goal | met |", "| --- | --- | --- | --- | --- |",
                  *rows]
    return "\n".join(lines) + "\n"
