"""``harness faults PLAN``: CAN faults injected into the HIL mission, one verdict each.

Each fault of a plan (``configs/faults/*.yaml``, strict YAML: ``FaultPlan``) gets a
run of its own: the controller's HIL backend (kinematic world) on one bus, the motor
node on another, and ``drivers.can.faults.FaultGateway`` between them with that one
fault. From what the run left (the motor node's refusals, the E2E status it gave
every command frame, its watchdog's trips, the controller's feedback listener, the
wheels' speeds sampled at the node, the injections the gateway listed) the fault
gets its verdict: who detected it, the status sequence, the reaction time and what
the wheels did, against the plan's ``expect``. A reaction other than the expected one
fails the verdict; ``main`` exits 1 on any failed one.
"""

from __future__ import annotations

import functools
import json
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import can

from drivers.can import e2e
from drivers.can.faults import Fault, FaultGateway, resolve_frame
from harness.config import ConfigError, from_dict, load_yaml, resolve_shipped
from harness import resources

PLAN_DIR = resources.ROOT / "configs" / "faults"
REST_RAD_S = 0.01          # rad/s: a wheel this slow is at rest
TAIL_S = 0.8               # s the node and gateway run on after the mission (the stop frames, the wheels' halt)
DETECTING = (e2e.REPEATED, e2e.OKSOMELOST, e2e.WRONGSEQUENCE, e2e.ERROR, e2e.NONEWDATA)
HORIZON_PERIODS = 4        # command periods after a fault's last frame in which its effects count


@dataclass(frozen=True)
class FaultPlan:
    """A plan: the HIL mission each fault runs on (a shipped scenario name or a path,
    cut to ``duration_s``) and the faults."""

    faults: tuple[Fault, ...]
    scenario: str = "nominal.yaml"
    duration_s: float = 6.0

    def validate(self) -> None:
        if not self.faults:
            raise ConfigError(None, "faults", "a plan needs at least one fault")
        names = [f.name for f in self.faults]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(None, "faults", f"fault names must be unique ({dup[0]!r} twice)")
        if not self.duration_s > 0:
            raise ConfigError(None, "duration_s", "must be > 0")


def load_plan(path: str | Path) -> FaultPlan:
    """A plan file (or a shipped plan's name); errors name the file and the key."""
    from drivers.can.codec import Codec

    path = resolve_shipped(str(path), PLAN_DIR, "fault plan")
    plan = from_dict(FaultPlan, load_yaml(path), path)
    codec = Codec()
    for i, f in enumerate(plan.faults):
        for key in ("frame", "source"):
            name = getattr(f, key)
            if name is not None and not (f.kind == "block" and key == "frame"):
                try:
                    resolve_frame(codec, name, key)
                except ConfigError as exc:
                    raise ConfigError(path, f"faults[{i}].{key}", exc.reason) from None
        # the fault and the periods its effects are judged in must lie within the run
        cycle = codec.message(resolve_frame(codec, f.frame)).cycle_time / 1e3 if f.kind != "block" else 0.15
        start = f.at_s if f.at_s is not None else f.at_frame * cycle
        end = start + (f.duration_s if f.duration_s is not None else f.frames * cycle) + HORIZON_PERIODS * 0.15
        if end >= plan.duration_s:
            raise ConfigError(path, f"faults[{i}].{'at_s' if f.at_s is not None else 'at_frame'}",
                              f"the fault and the {HORIZON_PERIODS} periods after it (until {end:.2f} s) must end "
                              f"before the run does (duration_s {plan.duration_s:g})")
    return replace(plan, scenario=str(_scenario_path(plan.scenario, path)))


def _scenario_path(name: str, plan_path: Path) -> Path:
    from harness.scenario import SCENARIO_DIR

    p = Path(name)
    for cand in (Path(plan_path).parent / p, SCENARIO_DIR / p):
        if not p.is_absolute() and cand.is_file():
            return cand                     # beside the plan, else a shipped scenario
    p = resolve_shipped(name, SCENARIO_DIR, "scenario")
    if not p.is_file():
        raise ConfigError(plan_path, "scenario", f"{name!r}: no such file beside the plan or shipped")
    return p


# -- one fault's run ----------------------------------------------------------------------
@dataclass
class Evidence:
    """What one faulted run left, for the verdict."""

    injections: list            # drivers.can.faults.Injection
    node_statuses: list         # (t, fid, status) of every command frame the node judged
    feedback_statuses: list     # the controller's listener's, of the feedback frames
    watchdog_times: list        # the node's trips (monotonic)
    refusals: list              # (t, kind) of every frame the node refused
    wheels: list                # (t, left, right, pan) speeds at the node, rad/s
    ended_by: str | None        # the run's driver error, None when it ran its course
    summary: dict
    t_end: float                # the loop's last period's end (monotonic): the stop frames come after


def _open(channel: str, interface: str):
    from drivers.can.bus import open_bus

    return open_bus(channel, interface, receive_own_messages=False)


class _StopWatch(can.Listener):
    """The time (monotonic) of the first stop frame (mode 0) of the wheel command on
    a bus: the controller's loop has ended there."""

    def __init__(self):
        from drivers.can.codec import COMMAND_IDS, Codec

        self.codec, self.fid, self.first_stop = Codec(), COMMAND_IDS[0], None

    def on_message_received(self, msg: can.Message) -> None:
        from drivers.can.codec import MODE_STOP, FrameError

        if self.first_stop is not None or msg.arbitration_id != self.fid:
            return
        try:
            mode = self.codec.decode(self.fid, bytes(msg.data), msg.dlc)["Mode"]
        except FrameError:              # a corrupted frame says nothing of the loop
            return
        if mode == MODE_STOP:
            self.first_stop = time.monotonic()


def _controller_process(sc, out: Path, interface: str, channel: str, link: dict) -> tuple[dict, str | None]:
    """The mission's controller as its own process (``harness run --driver hil``), as
    on the robot: on a bus between processes the gateway and the node then share no
    interpreter with it. Its summary, and its driver error (None: it ran its course)."""
    import subprocess
    import sys

    import yaml

    from harness.scenario import scenario_to_dict

    path = out / "mission.yaml"
    _atomic(path, yaml.safe_dump(scenario_to_dict(sc), sort_keys=False))
    flags = []
    if "lead_ms" in link:
        flags += ["--can-lead-ms", f"{link['lead_ms']:g}"]
    if "feedback_timeout_s" in link:
        flags += ["--feedback-timeout-ms", f"{1e3 * link['feedback_timeout_s']:g}"]
    proc = subprocess.run([sys.executable, "-m", "harness", "run", str(path), "--driver", "hil", "--channel", channel,
                           "--interface", interface, "--world", "kinematic", "--out", str(out), "--quiet",
                           "--no-plots", "--no-video", *flags], capture_output=True, text=True)
    summary = out / "summary.json"
    if proc.returncode not in (0, 1, 3) or not summary.exists():
        from drivers.errors import DriverError

        raise DriverError(f"the controller's run on {interface} {channel} (exit {proc.returncode}) left no summary: "
                          f"{proc.stderr.strip()[-2000:]}")
    err = [ln for ln in proc.stderr.splitlines() if "driver error" in ln]
    return json.loads(summary.read_text()), (err[-1] if err else "driver error") if proc.returncode == 3 else None


def run_fault(plan: FaultPlan, fault: Fault, out: Path, interface: str = "virtual",
              channels: tuple[str, str] | None = None, link: dict | None = None) -> Evidence:
    """One HIL run of ``plan``'s mission with ``fault`` between controller and motor node;
    ``link``: the controller link's options (``lead_ms``, ``feedback_timeout_s``). On
    python-can's virtual bus the controller runs in this process; on any other the
    controller is a process of its own (``_controller_process``), and its side's
    E2E statuses are those of a feedback listener on that bus, fed what it is fed."""
    import drivers
    from drivers.can.codec import Codec
    from drivers.can.feedback import FeedbackListener
    from drivers.can.motor_node import MotorNode
    from harness.run import build, execute, write_outputs
    from harness.scenario import load_scenario

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctl, node_ch = channels or (f"faults-{fault.name}-ctl", f"faults-{fault.name}-node")
    sc = replace(load_scenario(plan.scenario), duration=plan.duration_s)
    buses, threads, stop, gateway, tap_log, notifiers = [], [], threading.Event(), None, None, []
    wheels: list = []
    ticks: list = []
    ended_by = None
    try:
        for ch in (ctl, node_ch, node_ch, node_ch):
            buses.append(_open(ch, interface))
        gw_ctl, gw_node, node_bus, tap = buses
        # the node's side as candump sees it, on a handle of its own (python-can's writer)
        tap_log = can.Notifier(tap, [can.CanutilsLogWriter(str(out / "node.can.log"), channel=node_ch)],
                               timeout=0.05)
        node = MotorNode(node_bus, announce=False)          # its trips are the verdict's to report
        threads.append(threading.Thread(target=node.run, args=(stop,), daemon=True, name="fault-bench-node",
                                        kwargs={"on_tick": lambda n: wheels.append((n.clock(), *n.vel))}))
        gateway = FaultGateway(gw_ctl, gw_node, [fault])
        gateway.start()
        threads[0].start()
        if interface != "virtual":
            listener, watch = FeedbackListener(Codec()), _StopWatch()
            buses.append(_open(ctl, interface))
            notifiers.append(can.Notifier(buses[-1], [listener, watch], timeout=0.05))
            summary, ended_by = _controller_process(sc, out, interface, ctl, link or {})
            fb = list(listener.statuses)
            ticks.append((watch.first_stop or time.monotonic()) - sc.Ts)
        else:
            run = build(sc, "hil", {"interface": interface, "channel": ctl, "world": "kinematic", **(link or {})},
                        out, video=False)
            run.observers.append(lambda *_: ticks.append(time.monotonic()))
            res, exc = execute(run)
            write_outputs(out, run, res, plots=False)
            summary = res.summary
            if exc is not None:
                if not isinstance(exc, drivers.DriverError):
                    raise exc
                ended_by = str(exc)
            ctl_link = getattr(run.driver, "link", None)
            fb = list(ctl_link.feedback.statuses) if ctl_link is not None else []
        time.sleep(TAIL_S)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
        if gateway is not None:
            gateway.stop()
        for n in notifiers:
            n.stop()
        if tap_log is not None:
            tap_log.stop()
            for lst in tap_log.listeners:
                lst.stop()
        for b in buses:
            b.shutdown()
    # the loop's last period ends Ts after its last tick; its stop frames follow
    t_end = (ticks[-1] + sc.Ts) if ticks else time.monotonic()
    ev = Evidence(list(gateway.injections), list(node.statuses), fb, list(node.stats.watchdog_times),
                  list(node.refusals), wheels, ended_by, summary, t_end)
    (out / "injections.json").write_text(json.dumps([asdict(i) for i in ev.injections], indent=1) + "\n")
    return ev


# -- the verdict --------------------------------------------------------------------------
def _runs(statuses: list) -> str:
    """A status sequence as runs: ``OK×12 OKSOMELOST OK×20``."""
    out, prev, n = [], None, 0
    for s in statuses + [None]:
        if s == prev:
            n += 1
            continue
        if prev is not None:
            out.append(prev if n == 1 else f"{prev}×{n}")
        prev, n = s, 1
    return " ".join(out)


def _with_nonewdata(statuses: list, fid: int, cycle_s: float, until: float | None = None) -> list:
    """One identifier's (t, status) with a NONEWDATA for each cycle in which no frame
    came (a gap longer than 1.5 cycles: one per missing cycle), up to ``until`` after
    its last frame too."""
    rows = [(t, s) for t, f, s in statuses if f == fid]
    out = []

    def gap(t0: float, t1: float) -> list:
        if t1 - t0 <= 1.5 * cycle_s:
            return []
        n = max(int(round((t1 - t0) / cycle_s)) - 1, 1)
        return [(t0 + (j + 1) * cycle_s, e2e.NONEWDATA) for j in range(n)]

    for k, (t, s) in enumerate(rows):
        if k:
            out += gap(rows[k - 1][0], t)
        out.append((t, s))
    if rows and until is not None:
        out += gap(rows[-1][0], until + cycle_s)
    return out


@functools.lru_cache(maxsize=None)
def _cycle_s(fid: int) -> float:
    """A frame's cycle time by the DBC (its GenMsgCycleTime), the DBC parsed once."""
    from drivers.can.codec import Codec

    return Codec().message(fid).cycle_time / 1e3


def judge(fault: Fault, ev: Evidence) -> dict:
    """The verdict of one fault from its run's evidence (see the module). Only what
    happened from the fault's first frame to ``HORIZON_PERIODS`` command periods after
    its last counts, and before the mission's end (its stop frames stop the wheels
    too); a detection is a real event: a frame the node refused or flagged (not a
    NONEWDATA, which the bench infers from the frames' times), a watchdog trip, or
    the controller's listener refusing feedback or ending the run."""
    from drivers.can.codec import COMMAND_IDS

    base = {"name": fault.name, "kind": fault.kind, "frame": "every frame" if fault.kind == "block" else fault.frame}
    if not ev.injections:
        return {**base, "pass": False, "failures": ["the fault never fired (no frame was touched)"]}
    cycle_s = _cycle_s(COMMAND_IDS[0])
    t_f, t_last = ev.injections[0].t, ev.injections[-1].t
    horizon = min(t_last + HORIZON_PERIODS * cycle_s, ev.t_end)
    if ev.ended_by is not None:
        horizon = ev.t_end                          # the run ended on the fault: its end is the reaction
    ids = sorted({i.frame_id for i in ev.injections})
    command_side = fault.kind in ("block", "babble") or any(f in COMMAND_IDS for f in ids)
    if command_side:
        ids = list(COMMAND_IDS) if fault.kind in ("block", "babble") else [f for f in ids if f in COMMAND_IDS]
        seq = sorted(p for fid in ids for p in _with_nonewdata(ev.node_statuses, fid, cycle_s, horizon))
        receiver = "motor node"
    else:
        seq = _with_nonewdata(ev.feedback_statuses, ids[0], _cycle_s(ids[0]), horizon)
        receiver = "feedback listener"
    during = [(t, st) for t, st in seq if t_f - 1e-3 <= t <= horizon]
    flagged = [t for t, st in during if st in DETECTING and st != e2e.NONEWDATA]
    refused = [(t, k) for t, k in ev.refusals if t_f - 1e-3 <= t <= horizon]
    detections = {}
    if command_side and (flagged or refused):
        detections["motor_node"] = min(flagged[:1] + [t for t, _ in refused[:1]])
    trips = [t for t in ev.watchdog_times if t_f - 1e-3 <= t <= horizon]
    if trips:
        detections["watchdog"] = trips[0]
    if ev.ended_by is not None:
        detections["feedback"] = ev.t_end
    elif not command_side and flagged:
        detections["feedback"] = flagged[0]
    # the wheels: at rest between the fault's start and the horizon (a stop the fault caused)
    moving_before = any(abs(l_) > REST_RAD_S or abs(r_) > REST_RAD_S for t, l_, r_, _ in ev.wheels if t < t_f)
    rest = next((t for t, l_, r_, _ in ev.wheels
                 if t_f <= t <= horizon + TAIL_S * (ev.ended_by is not None)
                 and abs(l_) <= REST_RAD_S and abs(r_) <= REST_RAD_S), None)
    reaction = "stop" if rest is not None else "ride_through"
    exp, fails = fault.expect, []
    if exp.detected_by == "none":
        if detections:
            fails.append(f"expected no detection, detected by {', '.join(sorted(detections))}")
    elif exp.detected_by not in detections:
        fails.append(f"expected detection by {exp.detected_by}, got {', '.join(sorted(detections)) or 'none'}")
    if not moving_before:
        fails.append("the wheels were not turning before the fault (nothing to stop)")
    if reaction != exp.reaction:
        fails.append(f"expected {exp.reaction}, the wheels did {reaction}")
    reaction_ms = None
    if exp.reaction == "stop" and rest is not None:
        reaction_ms = 1e3 * (rest - t_f)
    elif exp.detected_by in detections:
        reaction_ms = 1e3 * (detections[exp.detected_by] - t_f)
    if exp.within_ms is not None and (reaction_ms is None or reaction_ms > exp.within_ms):
        fails.append(f"reaction {'never' if reaction_ms is None else f'{reaction_ms:.0f} ms'}, "
                     f"allowed {exp.within_ms:g} ms")
    missing = [st for st in exp.statuses if st not in {x for _, x in during}]
    if missing:
        fails.append(f"the {receiver} never assigned {', '.join(missing)}")
    wd_ms = None
    if trips:
        # the watchdog runs on the identifier whose last valid frame is the oldest
        last = [max((t for t, f, st in ev.node_statuses if f == fid and st in (e2e.OK, e2e.OKSOMELOST)
                     and t < trips[0]), default=None) for fid in COMMAND_IDS]
        wd_ms = 1e3 * (trips[0] - min(last)) if None not in last else None
    speeds = [max(abs(l_), abs(r_)) for t, l_, r_, _ in ev.wheels if t_f <= t <= horizon]
    turned = _wheel_turns(ev.wheels, t_f, horizon)
    kinds = {}
    for _, k in refused:
        kinds[k] = kinds.get(k, 0) + 1
    return {**base, "pass": not fails, "failures": fails,
            "expected": {"detected_by": exp.detected_by, "reaction": exp.reaction, "within_ms": exp.within_ms,
                         "statuses": list(exp.statuses)},
            "detected_by": sorted(detections, key=detections.get), "reaction": reaction,
            "reaction_ms": None if reaction_ms is None else round(reaction_ms, 1),
            "watchdog_after_last_valid_ms": None if wd_ms is None else round(wd_ms, 1),
            "injected": len(ev.injections), "rejected": kinds, "receiver": receiver,
            "statuses": _runs([x for _, x in during]),
            "wheel_speed_max_rad_s": round(max(speeds), 3) if speeds else None,
            "wheel_turn_rad": [round(a, 3) for a in turned],
            "ended_by": ev.ended_by, "stopped_by": ev.summary.get("stopped_by")}


def _wheel_turns(wheels: list, t0: float, t1: float) -> tuple[float, float]:
    """How far each wheel turned (rad, left and right) from ``t0`` to ``t1``: the
    plant's wheel speeds at the node's ticks, integrated by the trapezoid rule."""
    import numpy as np

    rows = np.array([(t, l_, r_) for t, l_, r_, _ in wheels if t0 <= t <= t1], float).reshape(-1, 3)
    if len(rows) < 2:
        return 0.0, 0.0
    return float(np.trapezoid(rows[:, 1], rows[:, 0])), float(np.trapezoid(rows[:, 2], rows[:, 0]))


# -- the plan -----------------------------------------------------------------------------
def run_plan(plan: FaultPlan, out: Path, interface: str = "virtual", only=None, channels=None,
             progress=None, link: dict | None = None) -> dict:
    """Every fault of ``plan`` (or those named in ``only``), each in ``out/<name>/``;
    the report also goes to ``out/faults.json`` and ``out/faults.md``."""
    out = Path(out)
    faults = [f for f in plan.faults if not only or f.name in only]
    unknown = sorted(set(only or ()) - {f.name for f in plan.faults})
    if unknown:
        raise ConfigError("--only", unknown[0], f"no such fault in the plan ({', '.join(f.name for f in plan.faults)})")
    verdicts = []
    for f in faults:
        ev = run_fault(plan, f, out / f.name, interface, channels, link)
        v = judge(f, ev)
        verdicts.append(v)
        if progress is not None:
            progress(v)
    report = {"plan": plan.scenario, "duration_s": plan.duration_s, "interface": interface, "link": dict(link or {}),
              "passed": sum(v["pass"] for v in verdicts), "failed": sum(not v["pass"] for v in verdicts),
              "faults": verdicts}
    _atomic(out / "faults.json", json.dumps(report, indent=1) + "\n")
    _atomic(out / "faults.md", table(report))
    return report


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text)
    tmp.replace(path)


def table(report: dict) -> str:
    """The report as a Markdown table: fault × verdict × reaction time."""
    rows = ["| fault | kind | frame | verdict | detected by | reaction | reaction time | watchdog after the last "
            "valid command | wheels turned (left, right) | statuses |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for v in report["faults"]:
        ms = "" if v.get("reaction_ms") is None else f"{v['reaction_ms']:.0f} ms"
        wd = "" if v.get("watchdog_after_last_valid_ms") is None else f"{v['watchdog_after_last_valid_ms']:.0f} ms"
        verdict = "pass" if v["pass"] else "**FAIL**: " + "; ".join(v["failures"])
        turn = ", ".join(f"{a:.2f}" for a in v["wheel_turn_rad"]) + " rad" if v.get("wheel_turn_rad") else ""
        rows.append(f"| {v['name']} | {v['kind']} | {v['frame']} | {verdict} | "
                    f"{', '.join(v.get('detected_by', [])) or 'none'} | {v.get('reaction', '')} | {ms} | {wd} | "
                    f"{turn} | {v.get('statuses', '')} |")
    return "\n".join(rows) + "\n"


def main(plan_path: str, out: str | None, interface: str, only, channels, as_json: bool,
         link: dict | None = None) -> int:
    import sys

    from drivers.errors import DriverError

    try:
        plan = load_plan(plan_path)
        if channels is not None and (len(channels) != 2 or channels[0] == channels[1] or not all(channels)):
            raise ConfigError("--channels", "value", "give two different channels: the controller's, then the "
                                                     "motor node's (e.g. vcan0,vcan1)")
        if channels is None and interface != "virtual":
            raise ConfigError("--channels", "value", f"on {interface}, name the two channels (e.g. vcan0,vcan1)")
    except ConfigError as exc:
        print(f"harness faults: {exc}", file=sys.stderr)
        return 2
    out_dir = Path(out) if out is not None else Path("results") / "faults" / Path(plan_path).stem

    def progress(v):
        if not as_json:
            mark = "pass" if v["pass"] else "FAIL"
            ms = "" if v.get("reaction_ms") is None else f", {v['reaction_ms']:.0f} ms"
            print(f"  {mark}  {v['name']}: {', '.join(v.get('detected_by', [])) or 'undetected'}, "
                  f"{v.get('reaction', '?')}{ms}" + ("" if v["pass"] else f" ({'; '.join(v['failures'])})"),
                  flush=True)

    try:
        report = run_plan(plan, out_dir, interface, only, tuple(channels) if channels else None, progress, link)
    except ConfigError as exc:
        print(f"harness faults: {exc}", file=sys.stderr)
        return 2
    except DriverError as exc:          # a bus that does not open, a motor node that never answers
        print(f"harness faults: {exc}", file=sys.stderr)
        return 3
    if as_json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{report['passed']} of {len(report['faults'])} verdicts as expected; table in {out_dir / 'faults.md'}")
    return 0 if report["failed"] == 0 else 1


__all__ = ["FaultPlan", "load_plan", "run_fault", "judge", "run_plan", "table", "main"]
