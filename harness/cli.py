"""``harness`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harness.config import ConfigError


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: the robot is commanded to zero, outputs written."""


def _on_sigterm(*_):
    raise Terminated()


def _cmd_run(args) -> int:
    import signal

    from harness.run import run_scenario
    from harness.scenario import load_scenario, resolve_scenario

    signal.signal(signal.SIGTERM, _on_sigterm)
    sc = load_scenario(resolve_scenario(args.scenario))
    driver = args.driver or sc.driver
    out = args.out or f"results/{sc.name}"
    print(f"harness: running {sc.name} ({sc.path}) on {driver}, writing {out}/", file=sys.stderr)
    opts = {}
    if args.sensors:
        opts["sensors"] = args.sensors
    if args.gui:
        opts["gui"] = True
    if args.renderer:
        opts["renderer"] = args.renderer
    if args.physics_hz:
        opts["physics_hz"] = args.physics_hz
    if driver in ("hil", "robot"):
        for k in ("channel", "interface", "bitrate"):
            if getattr(args, k) is not None:
                opts[k] = getattr(args, k)
        if args.can_lead_ms is not None:
            opts["lead_ms"] = args.can_lead_ms
        if driver == "hil":
            opts["world"] = args.world
            if args.motor_node_thread:
                opts["motor_node"] = "thread"
    elif any(getattr(args, k) is not None for k in ("channel", "interface", "bitrate")):
        print("harness: error: --channel/--interface/--bitrate need --driver hil or robot", file=sys.stderr)
        return 2
    if driver == "robot":
        if args.camera is not None:
            opts["camera"] = args.camera
        if args.calibration is not None:
            opts["calibration"] = args.calibration
        if args.no_sonar:
            opts["sonar"] = False
        if args.sensor_timeout_ms is not None:
            opts["camera_timeout_s"] = opts["sonar_timeout_s"] = args.sensor_timeout_ms / 1e3
    elif args.camera is not None or args.calibration is not None or args.no_sonar or args.sensor_timeout_ms:
        print("harness: error: --camera/--calibration/--no-sonar/--sensor-timeout-ms need --driver robot",
              file=sys.stderr)
        return 2
    if opts and driver == "kinematic":
        if opts.get("sensors") == "rendered" or set(opts) - {"sensors"}:
            print(f"harness: error: {', '.join('--' + k.replace('_', '-') for k in opts)} need a simulator "
                  "backend with a renderer (--driver pybullet)", file=sys.stderr)
            return 2
        opts = {}
    s = run_scenario(sc, driver, out, progress=not args.quiet, plots=not args.no_plots, driver_options=opts,
                     video=not args.no_video)
    def fmt(x, spec):
        return "n/a" if x is None else format(x, spec)

    print(f"{'SUCCESS' if s['success'] else 'FAILURE'}: {sc.name} on {driver}: "
          f"final error {fmt(s['final_feature_error_px'], '.3f')} px, "
          f"collision={s['collision']}, occluded_steps={s['occluded_steps']}, "
          f"out_of_view_steps={s['out_of_view_steps']}, min clearance {fmt(s['min_clearance_m'], '.3f')} m, "
          f"{s['steps']} steps, {s['sim_time_s']:.1f} s simulated, x{fmt(s['realtime_factor'], '.1f')} real time")
    if "renderer" in s["driver_info"]:
        print(f"  sensors {s['driver_info']['sensors']}, renderer {s['driver_info']['renderer']}")
    for e in s["episodes"]:
        extra = "".join(f", {k}={e[k]}" for k in ("obstacle", "mu_oa_peak", "rises_again") if k in e)
        print(f"  mu_{e['controller']}: {e['t_start']:.2f}-{e['t_end']:.2f} s, peak {e['mu_peak']:.2f}{extra}")
    for w in s["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0 if s["success"] else 1


def _cmd_bench(args) -> int:
    from harness.bench import run_bench

    res = run_bench(quick=args.quick, pybullet=not args.no_pybullet, hil_runs=args.hil_runs, seeds=args.seeds)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:40s} {v}")
    return 0


def _cmd_motor_node(args) -> int:
    from drivers.can.motor_node import MotorNodeCfg, main as node_main

    cfg = MotorNodeCfg(watchdog_s=args.watchdog_ms / 1e3, feedback_period_s=args.feedback_ms / 1e3)
    return node_main(args.channel, args.interface, cfg, verbose=args.verbose, report=args.report)


def _cmd_sonar_node(args) -> int:
    from drivers.can.sonar_node import main as node_main, parse_circle

    try:
        circles = [parse_circle(t) for t in args.obstacle]
    except ValueError as exc:
        print(f"harness sonar-node: error: {exc}", file=sys.stderr)
        return 2
    if not args.period_ms > 0:
        print("harness sonar-node: error: --period-ms must be > 0", file=sys.stderr)
        return 2
    return node_main(args.channel, args.interface, args.urdf, circles, args.period_ms / 1e3, args.report)


def _cmd_replay(args) -> int:
    from harness.canlog import replay

    ids = {int(x, 16) for x in args.ids.split(",")} if args.ids else None
    n = replay(args.log, args.channel, args.interface, ids)
    print(f"harness: replayed {n} frames from {args.log} on {args.channel}", file=sys.stderr)
    return 0


def _cmd_check_frames(args) -> int:
    from harness.canlog import check_frames, format_report

    rep = check_frames(args.log, args.trace, Ts=args.period_ms / 1e3)
    print(json.dumps(rep, indent=2) if args.json else format_report(rep))
    return 0 if rep["ok"] else 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="harness", description="Occlusion/obstacle-avoiding visual servoing harness")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario and write results/<scenario>/")
    r.add_argument("scenario", nargs="?", default=None, help="scenario file or shipped name (default: paper)")
    r.add_argument("--driver", default=None, help="backend (default: the scenario's)")
    r.add_argument("--out", default=None, help="output folder (default: results/<scenario>)")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--no-video", action="store_true", help="do not write camera.mp4")
    r.add_argument("--sensors", choices=("rendered", "geometric"), default=None,
                   help="simulator sensors (default: the scenario's, else the backend's)")
    r.add_argument("--gui", action="store_true", help="pybullet: open the GUI instead of DIRECT")
    r.add_argument("--renderer", choices=("auto", "egl", "tiny"), default=None, help="pybullet: camera renderer")
    r.add_argument("--physics-hz", type=int, default=None, help="pybullet: physics rate (default 240)")
    r.add_argument("--channel", default=None, help="hil/robot: CAN channel (vcan0, can0; default: python-can config)")
    r.add_argument("--interface", default=None, help="hil/robot: python-can interface (default: python-can config, "
                   "e.g. socketcan)")
    r.add_argument("--bitrate", type=int, default=None, help="hil/robot: bitrate where the interface sets it")
    r.add_argument("--can-lead-ms", type=float, default=None,
                   help="hil/robot: how long before each transmission the loop's update must land (default 30)")
    r.add_argument("--world", choices=("kinematic", "pybullet"), default="pybullet",
                   help="hil: the simulated world the motor node's feedback drives (default pybullet)")
    r.add_argument("--motor-node-thread", action="store_true",
                   help="hil: run the motor node in this process (for the virtual interface)")
    r.add_argument("--camera", default=None,
                   help="robot: OpenCV VideoCapture source: device index, /dev/videoN, URL or video file (default 0)")
    r.add_argument("--calibration", default=None,
                   help="robot: OpenCV camera calibration file (default configs/camera.yaml)")
    r.add_argument("--no-sonar", action="store_true", help="robot: run without the ultrasonic ring's frames")
    r.add_argument("--sensor-timeout-ms", type=float, default=None,
                   help="robot: the oldest camera frame or sonar reading a period accepts (default 500)")
    r.set_defaults(func=_cmd_run)
    b = sub.add_parser("bench", help="measure the control core, the kinematic and the pybullet missions")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument("--no-pybullet", action="store_true", help="skip the pybullet missions")
    b.add_argument("--hil-runs", type=int, default=None, metavar="N",
                   help="rendered HIL paper missions to run (default 3, --quick 1)")
    b.add_argument("--seeds", type=int, default=0, metavar="N",
                   help="also run the direct rendered paper mission with seeds 0..N-1 and count successes")
    b.set_defaults(func=_cmd_bench)
    m = sub.add_parser("motor-node", help="play the robot's motor controllers on a CAN bus")
    m.add_argument("--channel", required=True)
    m.add_argument("--interface", default="socketcan")
    m.add_argument("--watchdog-ms", type=float, default=450.0)
    m.add_argument("--feedback-ms", type=float, default=10.0)
    m.add_argument("--report", default=None, help="write the final counts (JSON) to this file")
    m.add_argument("--verbose", action="store_true", help="print every rejected frame")
    m.set_defaults(func=_cmd_motor_node)
    sn = sub.add_parser("sonar-node", help="play the robot's ultrasonic board on a CAN bus (fixed obstacles)")
    sn.add_argument("--channel", required=True)
    sn.add_argument("--interface", default="socketcan")
    sn.add_argument("--urdf", default=str(Path(__file__).resolve().parents[1] / "urdf" / "scout.urdf"),
                    help="robot description with the sonar frames (default urdf/scout.urdf)")
    sn.add_argument("--obstacle", action="append", default=[], metavar="X,Y,R",
                    help="a cylinder in the robot's frame at the start (m; x forward, y left), then fixed in the "
                    "world by the wheel-position frames; repeatable; none: no echoes")
    sn.add_argument("--period-ms", type=float, default=100.0)
    sn.add_argument("--report", default=None, help="write the exact d_av of every period (JSON) to this file")
    sn.set_defaults(func=_cmd_sonar_node)
    rp = sub.add_parser("replay", help="replay a candump -L log with its recorded timing")
    rp.add_argument("log")
    rp.add_argument("--channel", required=True)
    rp.add_argument("--interface", default="socketcan")
    rp.add_argument("--ids", default=None, help="only these identifiers (hex, comma-separated)")
    rp.set_defaults(func=_cmd_replay)
    cf = sub.add_parser("check-frames", help="validate the command frames of a candump -L log")
    cf.add_argument("log")
    cf.add_argument("--trace", default=None, help="trace.csv of the run: compare the decoded velocities")
    cf.add_argument("--period-ms", type=float, default=150.0)
    cf.add_argument("--json", action="store_true")
    cf.set_defaults(func=_cmd_check_frames)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"harness: {what}; robot commanded to zero, outputs written", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except Exception as exc:
        from drivers.errors import DriverError
        from drivers.errors import DriverConfigurationError
        if isinstance(exc, DriverConfigurationError):
            print(f"harness: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, DriverError):
            print(f"harness: driver error: {exc}", file=sys.stderr)
            return 3
        raise


if __name__ == "__main__":
    sys.exit(main())
