"""``harness bench``: measured figures, printed (never asserted in tests).

Over 500 lines on purpose: one function per measured figure (the loop's tick,
real-time factors, the harness's share, HIL against direct, the campaign rate,
estimation drift, worker memory, the impairments' cost), each short and alone."""

from __future__ import annotations

import contextlib
import platform
import tempfile
from dataclasses import replace
import time

import numpy as np

import drivers
from drivers import Command
from harness.perception import perceive
from harness.run import make_controller, run_scenario, simulate
from harness.scenario import SCENARIO_DIR, load_scenario
from harness.timing import harness_ms, simulator_ms


def _record_inputs(sc):
    """The control inputs of a whole kinematic mission, to replay into the core."""
    ctrl = make_controller(sc)
    inputs = []
    with drivers.create("kinematic", sc) as d:
        for _ in range(sc.n_steps):
            inp = perceive(d.read(), sc.camera)
            inputs.append(inp)
            out = ctrl.step(inp)
            d.write(Command(*out.command))
            d.advance(sc.Ts)
    return inputs


def control_tick_cost(sc, repeats: int) -> dict:
    inputs = _record_inputs(sc)
    samples = []
    active = {"vs_only": [], "with_oa_or_ob": []}
    for _ in range(repeats):
        ctrl = make_controller(sc)
        for inp in inputs:
            t0 = time.perf_counter_ns()
            out = ctrl.step(inp)
            dt = (time.perf_counter_ns() - t0) / 1e3
            samples.append(dt)
            key = "vs_only" if out.qdot_oa is None and out.qdot_ob is None else "with_oa_or_ob"
            active[key].append(dt)
    s = np.array(samples)
    res = {"control_tick_median_us": round(float(np.median(s)), 1),
           "control_tick_p99_us": round(float(np.percentile(s, 99)), 1),
           "control_ticks_measured": int(s.size)}
    for k, v in active.items():
        if v:
            res[f"control_tick_{k}_median_us"] = round(float(np.median(v)), 1)
    return res


def pybullet_run(sc, sensors: str, repeats: int) -> dict:
    """Real-time factor and per-tick stage breakdown of one pybullet mission (video
    off). ``overhead`` is everything but the PyBullet calls (stages named pb_*)."""
    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(run_scenario(sc, "pybullet", tmp, plots=False, video=False,
                                     driver_options={"sensors": sensors}))
    s = sorted(runs, key=lambda r: r["tick_ms"])[len(runs) // 2]       # the median run
    tick = s["tick_ms"]
    stages = s["timing_ms_per_tick"]
    pb = simulator_ms(stages)
    pre = f"pybullet_{sensors}"
    out = {f"{pre}_success": s["success"], f"{pre}_steps": s["steps"], f"{pre}_sim_time_s": s["sim_time_s"],
           f"{pre}_realtime_factor_loop": round(s["Ts"] * 1e3 / tick, 1),
           f"{pre}_realtime_factor_run": round(s["realtime_factor"], 1),
           f"{pre}_tick_ms": round(tick, 3),
           f"{pre}_pybullet_calls_ms": round(pb, 3),
           f"{pre}_harness_overhead_ms": round(tick - pb, 3),
           f"{pre}_harness_overhead_pct": round(100 * (tick - pb) / tick, 1)}
    if "renderer" in s["driver_info"]:
        out[f"{pre}_renderer"] = s["driver_info"]["renderer"]
        out[f"{pre}_shadow_pass"] = s["driver_info"].get("shadow_pass")
    for k, v in stages.items():
        out[f"{pre}_stage_{k}_ms"] = round(v, 3)
    out[f"{pre}_stage_unaccounted_ms"] = round(tick - sum(stages.values()), 3)
    # as a campaign worker runs it: no files, the trace kept raw unless the run fails
    shares = []
    for _ in range(repeats):
        c = simulate(sc, "pybullet", {"sensors": sensors}).summary
        shares.append((c["tick_ms"], harness_ms(c["tick_ms"], c["timing_ms_per_tick"])))
    tick, own = sorted(shares)[len(shares) // 2]
    out[f"{pre}_campaign_harness_overhead_ms"] = round(own, 3)
    out[f"{pre}_campaign_harness_overhead_pct"] = round(100 * own / tick, 1)
    return out


@contextlib.contextmanager
def _renderer(render):
    """PyBullet's renderer replaced by ``render(real, renderer, *args, **kwargs)`` for the block."""
    from drivers.pybullet.camera import Renderer

    real = Renderer.render
    Renderer.render = lambda self, *a, **kw: render(real, self, *a, **kw)
    try:
        yield
    finally:
        Renderer.render = real


def record_frames(sc):
    """A rendered run of ``sc`` (its trace kept) and every frame it rendered, in order
    (the renderer's own arrays: about 2.4 MB a frame, all held in memory)."""
    frames: list = []

    def keep(real, self, *a, **kw):
        frames.append(real(self, *a, **kw))
        return frames[-1]

    with _renderer(keep):
        return simulate(sc, "pybullet", {"sensors": "rendered"}, trace=True), frames


def replay_frames(sc, frames: list, render: bool = False):
    """A rendered run of ``sc`` that is served ``frames`` in order instead of rendering
    (each period's frame is asked for at the pose the run reached, which is the
    recorded one only if the run follows the recorded trajectory). ``render``: the
    renderer still renders each period, and its image is thrown away (the harness's
    inputs stay the recorded ones: the same work, after a real render)."""
    served = iter(frames)

    def serve(real, self, *a, **kw):
        if render:
            real(self, *a, **kw)
        frame = next(served, None)
        if frame is None:
            raise RuntimeError(f"the replay asked for more than the {len(frames)} recorded frames")
        return frame

    with _renderer(serve):
        return simulate(sc, "pybullet", {"sensors": "rendered"}, trace=True)


def _replayed(sc, ref, frames, repeats: int, render: bool) -> tuple[float, float]:
    """Median harness and render ms a tick over ``repeats`` replays of ``frames``,
    each of which must give ``ref``'s trace (else this raises)."""
    own, rendered = [], []
    for _ in range(repeats):
        r = replay_frames(sc, frames, render)
        if r.trace.rows() != ref.trace.rows():
            raise RuntimeError("replayed frames gave another trajectory than the rendered run")
        own.append(harness_ms(r.summary["tick_ms"], r.summary["timing_ms_per_tick"]))
        rendered.append(r.summary["timing_ms_per_tick"]["pb_render"])
    return float(np.median(own)), float(np.median(rendered))


def replayed_frames(sc, repeats: int) -> dict:
    """The harness's own work on the rendered mission ``sc`` with the render taken
    out: the mission rendered once with its frames kept, then run ``repeats`` times on
    those frames, which must give the same trace (else this raises): the same work,
    without the render between periods. Then as many times again with a render
    between periods whose image is thrown away: the same work after a render, which
    is what the render costs it."""
    ref, frames = record_frames(sc)
    med, render = _replayed(sc, ref, frames, repeats, render=False)
    after, again = _replayed(sc, ref, frames, repeats, render=True)
    tick = ref.summary["tick_ms"]
    pre = "pybullet_rendered_replay"
    return {f"{pre}_harness_ms": round(med, 3), f"{pre}_render_ms": round(render, 3),
            f"{pre}_with_render_harness_ms": round(after, 3), f"{pre}_with_render_render_ms": round(again, 3),
            f"{pre}_rendered_run_tick_ms": round(tick, 3),
            f"{pre}_rendered_run_harness_ms": round(harness_ms(tick, ref.summary["timing_ms_per_tick"]), 3),
            f"{pre}_harness_pct_of_rendered_tick": round(100 * med / tick, 1)}


def codec_cost(n: int = 5000) -> dict:
    """cantools and the CRC table (built from crccheck) per frame: WheelCommand encode
    (with counter and CRC) and validated decode; and the controller's receive path, the
    feedback listener handling the motor node's WheelSpeedFeedback frames."""
    import can

    from drivers.can.codec import WHEEL_COMMAND, WHEEL_SPEED, Codec
    from drivers.can.feedback import FeedbackListener

    c = Codec()
    sig = {"LeftWheelVelocity": 1.234, "RightWheelVelocity": -0.5, "Mode": 1}
    t0 = time.perf_counter()
    for i in range(n):
        data = c.encode(WHEEL_COMMAND, sig, i)
    t1 = time.perf_counter()
    for _ in range(n):
        c.decode(WHEEL_COMMAND, data)
    t2 = time.perf_counter()
    fb = {"LeftWheelSpeed": 1.0, "RightWheelSpeed": -1.0, "Status": 0, "RejectedFrames": 0, "Mode": 1}
    msgs = [can.Message(arbitration_id=WHEEL_SPEED, data=c.encode(WHEEL_SPEED, fb, i), is_extended_id=False,
                        timestamp=time.time()) for i in range(n)]
    listener = FeedbackListener(c)
    t3 = time.perf_counter()
    for m in msgs:
        listener.on_message_received(m)
    t4 = time.perf_counter()
    return {"can_encode_us_per_frame": round(1e6 * (t1 - t0) / n, 2),
            "can_decode_us_per_frame": round(1e6 * (t2 - t1) / n, 2),
            "can_feedback_listener_us_per_frame": round(1e6 * (t4 - t3) / n, 2)}


def hil_virtual(sc) -> dict:
    """The HIL loop over python-can's in-process bus with the motor node in a thread
    (kinematic world): real-time factor and TX period deviation from check-frames."""
    from dataclasses import replace as _replace

    from harness.canlog import check_frames

    with tempfile.TemporaryDirectory() as tmp:
        s = run_scenario(_replace(sc, duration=15.0), "hil", tmp, plots=False,
                         driver_options={"interface": "virtual", "channel": "bench", "world": "kinematic",
                                         "motor_node": "thread"})
        rep = check_frames(f"{tmp}/can.log", f"{tmp}/trace.csv")
    d = rep["commands"]["WheelCommand"]["period_deviation_ms"]
    return {"hil_virtual_realtime_factor": round(s["realtime_factor"], 2), "hil_virtual_deadline_misses":
            s["deadline_misses"], "hil_virtual_tx_deviation_p50_ms": d["p50"], "hil_virtual_tx_deviation_p99_ms":
            d["p99"], "hil_virtual_tx_deviation_max_ms": d["max"], "hil_virtual_frames_ok": rep["ok"]}


def final_camera_pose(out: str, sc) -> tuple[np.ndarray, float]:
    """(x, y) of the optical centre and θ_pl at the end of a run, from its trace."""
    import csv

    from harness import world

    with open(f"{out}/trace.csv") as fh:
        r = list(csv.DictReader(fh))[-1]
    theta, theta_pl = float(r["theta"]), float(r["theta_pl"])
    st = world.RobotState(float(r["x"]), float(r["y"]), theta, theta_pl - theta, 0.0)
    C, _ = world.camera_pose(st, sc.robot.Dx, sc.robot.a, sc.robot.b, sc.robot.camera_height)
    return C[:2], theta_pl


def hil_rendered(sc, runs: int) -> dict:
    """The rendered paper mission through the in-process bus and the motor node, against
    one direct ``--driver pybullet`` run: how many succeed, and how far the successful
    ones' final camera pose is from the direct run's (the base heading is free with the
    pan platform, so it is not compared)."""
    with tempfile.TemporaryDirectory() as tmp:
        direct = run_scenario(sc, "pybullet", f"{tmp}/direct", plots=False, video=False)
        c_d, pl_d = final_camera_pose(f"{tmp}/direct", sc)
        ok, dpos, dpl, rtf = 0, [], [], []
        for k in range(runs):
            out = f"{tmp}/hil{k}"
            s = run_scenario(sc, "hil", out, plots=False, video=False,
                             driver_options={"interface": "virtual", "channel": f"bench-r{k}", "world": "pybullet",
                                             "motor_node": "thread"})
            rtf.append(s["realtime_factor"])
            if s["success"]:
                ok += 1
                c_h, pl_h = final_camera_pose(out, sc)
                dpos.append(float(np.hypot(*(c_h - c_d))))
                dpl.append(abs(pl_h - pl_d))
    return {"hil_rendered_direct_success": direct["success"], "hil_rendered_successes": f"{ok}/{runs}",
            "hil_rendered_camera_offset_max_mm": round(1e3 * max(dpos), 2) if dpos else None,
            "hil_rendered_pan_heading_offset_max_mrad": round(1e3 * max(dpl), 2) if dpl else None,
            "hil_rendered_realtime_factor": round(float(np.median(rtf)), 2)}


def sonar_tracking(sc, seeds: int) -> dict:
    """The sonar's obstacle model along the paper mission's path (a geometric-sensor
    PyBullet run), ray-cast on the PyBullet ring with ``seeds`` noise draws: the error
    of the normal at Q and of d_av against the exact cylinders, in every period inside
    ξ+, one scan alone and through the track."""
    import csv
    import math
    from dataclasses import replace as _replace

    from harness import world
    from harness.control.laws import wrap
    from harness.perception import ObstacleTracker, obstacle_from_sonar

    with tempfile.TemporaryDirectory() as tmp:
        run_scenario(sc, "pybullet", tmp, plots=False, video=False, driver_options={"sensors": "geometric"})
        with open(f"{tmp}/trace.csv") as fh:
            path = [world.RobotState(float(r["x"]), float(r["y"]), float(r["theta"]), 0.0, float(r["l"]))
                    for r in csv.DictReader(fh)]
    err = {"one": ([], []), "tracked": ([], [])}
    for seed in range(seeds):
        with drivers.create("pybullet", _replace(sc, seed=seed), sensors="rendered") as d:
            trk = ObstacleTracker(d.sonar_layout)
            for st in path:
                r = d.sonar_at(st)
                ests = {"tracked": trk(r, st.l, st.theta - sc.start.theta).model,
                        "one": obstacle_from_sonar(r, d.sonar_layout).model}
                d_av, normal, _, _ = world.nearest_obstacle(st, sc.cylinders, sc.boxes_world)
                if d_av > sc.control.d_plus:
                    continue
                for k, m in ests.items():
                    err[k][0].append(abs(wrap(m.normal_angle - normal)) if m else math.pi)
                    err[k][1].append(abs(m.d_av - d_av) if m else math.inf)
    out = {"sonar_path_periods_in_xi_plus": len(err["one"][0]), "sonar_path_seeds": seeds}
    for k, (en, ed) in err.items():
        en, ed = np.array(en), np.array(ed)
        out[f"sonar_{k}_normal_err_p95_rad"] = round(float(np.percentile(en, 95)), 3)
        out[f"sonar_{k}_normal_err_max_rad"] = round(float(en.max()), 3)
        out[f"sonar_{k}_normal_err_over_0.15_rad"] = int(np.count_nonzero(en > 0.15))
        out[f"sonar_{k}_d_av_err_p95_m"] = round(float(np.percentile(ed, 95)), 4)
        out[f"sonar_{k}_d_av_err_max_m"] = round(float(ed.max()), 4)
    return out


def rendered_seeds(sc, n: int) -> dict:
    """The direct rendered paper mission with seeds 0..n−1 (the seed draws the sonar
    noise): how many succeed, and which fail."""
    from dataclasses import replace as _replace

    failed = []
    for seed in range(n):
        with tempfile.TemporaryDirectory() as tmp:
            if not run_scenario(_replace(sc, seed=seed), "pybullet", tmp, plots=False, video=False)["success"]:
                failed.append(seed)
    return {"pybullet_rendered_seed_successes": f"{n - len(failed)}/{n}", "pybullet_rendered_seeds_failed": failed}


def campaign_scaling(n: int) -> dict:
    """The ``isolated`` family, ``n`` in-scope kinematic scenarios, run side by side on
    1 and 2 local worker processes and as Ray tasks on a local 2-CPU instance; Ray's
    start-up measured apart, and its per-task overhead as the extra wall time per
    run over the 2-process pool (same scenarios, same outcomes)."""
    from harness.campaign import Campaign, Spec, resolve_family

    try:
        import ray
    except ImportError:
        ray = None
    fam = str(resolve_family("isolated"))
    res = {"campaign_scaling_runs": n}
    walls = {}
    plan = [("local_w1", 1, "local"), ("local_w2", 2, "local")] + ([("ray_w2", 2, "ray")] if ray else [])
    for label, workers, backend in plan:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            s = Campaign(Spec(fam, 0, None, n, "kinematic"), tmp).run(workers, backend, quiet=True)
            walls[label] = time.perf_counter() - t0
        res[f"campaign_{label}_wall_s"] = round(walls[label], 2)
        res[f"campaign_{label}_successes"] = f"{s['counts']['success']}/{s['rated_runs']}"
    res["campaign_speedup_w2_over_w1"] = round(walls["local_w1"] / walls["local_w2"], 2)
    if ray is None:
        res["ray"] = "not installed (pip install '.[cluster]')"
        return res
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    res["ray_local_init_s"] = round(time.perf_counter() - t0, 2)
    ray.shutdown()
    res["ray_overhead_ms_per_task"] = round(1e3 * (walls["ray_w2"] - walls["local_w2"] - res["ray_local_init_s"]) / n,
                                            2)
    return res


def estimation_accuracy(pybullet: bool = True) -> dict:
    """The hidden-target estimate's error (px) after 0.5, 1, 2 and 5 s, per scheme:
    along the paper mission (every 5th period a start) and along avoidance manoeuvres
    (starts where μ_ob > 0: the paper mission's and obstacle_only's), on the kinematic
    backend (the command applied exactly: integration error alone) and on pybullet
    (wheel dynamics: the model's error too)."""
    from harness.tools.estimation_bench import hidden_errors, summary

    res = {}
    scenarios = {n: load_scenario(SCENARIO_DIR / f"{n}.yaml") for n in ("paper", "obstacle_only")}
    for drv in ("kinematic",) + (("pybullet",) if pybullet else ()):
        rows = {n: simulate(sc, drv, trace=True).trace.rows() for n, sc in scenarios.items()}
        for k, v in summary(hidden_errors(scenarios["paper"], rows["paper"])).items():
            res[f"estimation_{drv}_paper_{k}"] = v
        merged = {}
        for n, r in rows.items():
            e = hidden_errors(scenarios[n], r, avoidance=True)
            for scheme, by_age in e.items():
                m = merged.setdefault(scheme, {})
                for a, arr in by_age.items():
                    m[a] = np.concatenate([m.get(a, np.zeros(0)), arr])
        for k, v in summary(merged).items():
            res[f"estimation_{drv}_avoidance_{k}"] = v
    return res


WORKER_MEMORY_WARMUP = 5     # runs before the growth is counted (the first runs fill caches)


def _rss_mb() -> float | None:
    """This process's resident set (MB) from /proc (None where there is none)."""
    try:
        with open("/proc/self/status") as fh:
            return next(int(line.split()[1]) / 1024 for line in fh if line.startswith("VmRSS:"))
    except (OSError, StopIteration, ValueError):
        return None


def worker_memory(sc, n: int) -> dict:
    """A rendered campaign worker's memory: ``n`` short runs (0.6 s) of ``sc`` on one
    shared ``PyBulletClient``, as a worker calls ``simulate``, once reconnecting every
    ``RECYCLE_AFTER`` runs (the shipped client) and then keeping the connection for
    every run (in that order: memory the first loop frees is not there to flatter the
    second): RSS growth per run after the first WORKER_MEMORY_WARMUP, and the time
    per run."""
    from dataclasses import replace

    from drivers.pybullet import PyBulletClient

    short = replace(sc, duration=0.6)
    out = {"worker_memory_runs": n}
    for label, every in (("recycled", PyBulletClient.RECYCLE_AFTER), ("kept", n + 1)):
        client = PyBulletClient(recycle_after=every)
        rss = []
        t0 = time.perf_counter()
        try:
            for _ in range(n):
                simulate(short, "pybullet", {"sensors": "rendered", "client": client})
                rss.append(_rss_mb())
        finally:
            client.close()
        wall = time.perf_counter() - t0
        if rss[-1] is None:
            out[f"worker_memory_{label}"] = "no /proc/self/status here: RSS not measured"
            continue
        w = WORKER_MEMORY_WARMUP - 1
        out[f"worker_memory_{label}_reconnect_every"] = every if every <= n else None
        out[f"worker_memory_{label}_rss_mb"] = [round(rss[w], 1), round(rss[-1], 1)]
        out[f"worker_memory_{label}_growth_mb_per_run"] = round((rss[-1] - rss[w]) / (n - 1 - w), 3)
        out[f"worker_memory_{label}_s_per_run"] = round(wall / n, 4)
    return out


def robot_like_block():
    """A block with every timing and actuator model on, near the robot's values (the
    cost of the models, not a prediction: configs/campaigns/*_robot_like.yaml draw those)."""
    from harness.impairments import ActuatorsImp, Impairments, MotorImp, TimingImp
    return Impairments(timing=TimingImp(dead_time_s=0.15, jitter_s=0.02, frame_drop=0.05, sonar_age_s=0.15),
                       actuators=ActuatorsImp(motor=MotorImp(), wheel_radius_error=(0.005, -0.005),
                                              wheel_separation_error=0.01, slip=0.01, encoder_counts=2000,
                                              pan_backlash=0.005))


def impairments_cost(sc, repeats: int) -> dict:
    """The kinematic paper mission's tick without the impairments block, with every
    timing and actuator model on, and with the controller's compensations as well: runs
    alternated, the median of ``repeats`` each (the machine's drift falls on all three)."""
    from dataclasses import replace
    variants = {"ideal": sc, "impaired": replace(sc, impairments=robot_like_block())}
    variants["compensated"] = replace(variants["impaired"], control=replace(sc.control, dead_time_s=0.15,
                                                                           motor_deadband=0.008, pan_backlash=0.005))
    ticks = {k: [] for k in variants}
    for _ in range(repeats):
        for k, v in variants.items():
            s = simulate(v, "kinematic").summary
            ticks[k].append(s["tick_ms"])
    med = {k: float(np.median(t)) for k, t in ticks.items()}
    out = {f"impairments_kinematic_{k}_tick_us": round(1e3 * m, 1) for k, m in med.items()}
    out["impairments_kinematic_ratio"] = round(med["impaired"] / med["ideal"], 2)
    out["impairments_kinematic_compensated_ratio"] = round(med["compensated"] / med["ideal"], 2)
    return out


def robot_like_camera():
    """A camera block with every image model on, near a webcam's values (their cost,
    not a prediction: configs/campaigns/*_robot_like.yaml draw those)."""
    from harness.impairments import CalibrationErrorImp, CameraImp
    return CameraImp(read_noise_dn=2.0, shot_noise_gain=0.2, exposure_s=0.01, gain_drift=0.02,
                     distortion=(-0.3, 0.1, 0.0, 0.0, 0.0),
                     calibration_error=CalibrationErrorImp(fx=0.01, fy=0.01, cx_px=2.0, cy_px=-2.0, k1=0.01))


def camera_impairments_cost(sc, repeats: int) -> dict:
    """The rendered paper mission's tick with an impairments block whose camera is at
    its defaults (no camera model) and with every camera model on, runs alternated,
    medians of ``repeats``; and the camera model's own stage (ms a tick). The two runs'
    trajectories differ a little (the impaired one sees another image)."""
    from dataclasses import replace

    from harness.impairments import Impairments
    variants = {"ideal_camera": replace(sc, impairments=Impairments()),
                "camera": replace(sc, impairments=Impairments(camera=robot_like_camera()))}
    ticks = {k: [] for k in variants}
    stage = []
    for _ in range(repeats):
        for k, v in variants.items():
            s = simulate(v, "pybullet", {"sensors": "rendered"}).summary
            ticks[k].append(s["tick_ms"])
            if k == "camera":
                stage.append(s["timing_ms_per_tick"].get("camera_model", 0.0))
    med = {k: float(np.median(t)) for k, t in ticks.items()}
    pre = "impairments_rendered"
    return {f"{pre}_ideal_camera_tick_ms": round(med["ideal_camera"], 3),
            f"{pre}_camera_tick_ms": round(med["camera"], 3),
            f"{pre}_camera_added_ms": round(med["camera"] - med["ideal_camera"], 3),
            f"{pre}_camera_model_stage_ms": round(float(np.median(stage)), 3)}


def sonar_ring_cost(sc, repeats: int) -> dict:
    """The ultrasonic ring's cost a period, as the simulated backends fire it
    (drivers.geometric.simulated_ring: every group of the period from its own pose, one
    evaluation), on the paper mission's world (two cylinders, the board and its post)
    and on room_furnished's (walls, furniture boxes with their edges, a column), the
    robot driving along its start heading: medians of ``repeats`` rounds of 200 periods."""
    import math
    from dataclasses import replace as _replace

    from drivers.geometric import simulated_ring
    from harness.scenario import SCENARIO_DIR, load_scenario
    from harness.urdf import load_robot_description

    out = {}
    room = load_scenario(SCENARIO_DIR / "room_furnished.yaml")
    for name, world_sc in (("paper", sc), ("room", room)):
        world_sc = _replace(world_sc, sensors=_replace(world_sc.sensors, sonar=_replace(world_sc.sensors.sonar,
                                                                                         model="ring")))
        ring, _ = simulated_ring(world_sc, load_robot_description(world_sc.robot.urdf))
        st, cfg = world_sc.start, world_sc.sensors.sonar
        per = max(1, int(round(world_sc.Ts / cfg.fire_interval_s)))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for k in range(200):
                firings = [(k * per + g, st.x + 0.01 * (k * per + g) * math.cos(st.theta),
                            st.y + 0.01 * (k * per + g) * math.sin(st.theta), st.theta) for g in range(per)]
                ring.fire_all(firings)
            times.append((time.perf_counter() - t0) / 200)
        out[f"sonar_ring_{name}_ms"] = round(1e3 * float(np.median(times)), 3)
        out[f"sonar_ring_{name}_obstacles"] = len(world_sc.sonar_obstacles)
    return out


def run_bench(quick: bool = False, pybullet: bool = True, hil_runs: int | None = None, seeds: int = 0,
              campaign: int = 0, estimation: bool = False, worker_memory_runs: int = 0,
              impairments: bool = False, sonar_ring: bool = False, falsify_seeds: int = 0,
              falsify_budget: int = 0) -> dict:
    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    # heard through the sonar ring, as the robot hears it (paper.yaml's own mission
    # takes each obstacle's exact model)
    sc = replace(sc, sensors=replace(sc.sensors, sonar=replace(sc.sensors.sonar, model="ring")))
    res = {"machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
           "python": platform.python_version()}
    if falsify_seeds:                  # its own figures: the rest of the bench is not re-run
        from harness.tools.falsify_bench import efficiency
        res.update(efficiency(falsify_seeds, cap=60 if quick else 150, budget=falsify_budget))
        return res
    if sonar_ring:                     # likewise
        res.update(sonar_ring_cost(sc, 3 if quick else 9))
        return res
    if estimation:                     # likewise
        res.update(estimation_accuracy(pybullet))
        return res
    if impairments:                    # likewise
        res.update(impairments_cost(sc, 3 if quick else 9))
        if pybullet:
            res.update(camera_impairments_cost(sc, 1 if quick else 3))
        return res
    if worker_memory_runs:             # likewise
        res.update(worker_memory(sc, worker_memory_runs))
        return res
    res.update(control_tick_cost(sc, 2 if quick else 10))
    rtf = []
    for _ in range(1 if quick else 3):
        with tempfile.TemporaryDirectory() as tmp:
            s = run_scenario(sc, "kinematic", tmp, plots=False)
        rtf.append(s["realtime_factor"])
        res["kinematic_paper_sim_time_s"] = s["sim_time_s"]
        res["kinematic_paper_steps"] = s["steps"]
    res["kinematic_paper_realtime_factor"] = round(float(np.median(rtf)), 1)
    res["kinematic_paper_tick_us"] = round(1e6 * s["Ts"] / float(np.median(rtf)), 1)
    res.update(codec_cost())
    res.update(hil_virtual(sc))
    if pybullet:
        res.update(pybullet_run(sc, "geometric", 1 if quick else 3))
        res.update(pybullet_run(sc, "rendered", 1 if quick else 3))
        res.update(replayed_frames(sc, 1 if quick else 3))
        with tempfile.TemporaryDirectory() as tmp:       # the cost of camera.mp4, measured apart
            s = run_scenario(sc, "pybullet", tmp, plots=False, video=True)
        res["pybullet_rendered_video_stage_ms"] = round(s["timing_ms_per_tick"].get("video", 0.0), 3)
        res["pybullet_rendered_video_on_realtime_factor_loop"] = round(s["Ts"] * 1e3 / s["tick_ms"], 1)
        res.update(sonar_tracking(sc, 2 if quick else 10))
        res.update(hil_rendered(sc, hil_runs if hil_runs is not None else (1 if quick else 3)))
        if seeds > 0:
            res.update(rendered_seeds(sc, seeds))
    if campaign > 0:
        res.update(campaign_scaling(campaign))
    return res
