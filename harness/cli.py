"""``harness`` command line."""

from __future__ import annotations

import argparse
import json
import sys

from harness.config import ConfigError


def _cmd_run(args) -> int:
    from harness.run import run_scenario
    from harness.scenario import load_scenario, resolve_scenario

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

    res = run_bench(quick=args.quick, pybullet=not args.no_pybullet)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:40s} {v}")
    return 0


def main(argv: list[str] | None = None) -> int:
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
    r.set_defaults(func=_cmd_run)
    b = sub.add_parser("bench", help="measure the control core, the kinematic and the pybullet missions")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument("--no-pybullet", action="store_true", help="skip the pybullet missions")
    b.set_defaults(func=_cmd_bench)
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("harness: interrupted; robot commanded to zero, outputs written", file=sys.stderr)
        return 130
    except Exception as exc:
        from drivers.errors import DriverError
        if isinstance(exc, DriverError):
            print(f"harness: driver error: {exc}", file=sys.stderr)
            return 3
        raise


if __name__ == "__main__":
    sys.exit(main())
