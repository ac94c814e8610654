"""``harness`` command line: the parser and each subcommand's handler.

Over 500 lines on purpose: every handler is a few lines that call the library
(run, campaign, bench, the CAN nodes, check-frames, replay) and they share the
backends' flags, the error exits and the SIGTERM rule; one file is the command
line's one place."""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
from pathlib import Path

from harness import resources
from harness.config import ConfigError


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: the robot is commanded to zero, outputs written."""


def _folder(text: str) -> str:
    """An output folder argument: an empty one (an unset shell variable) is refused, not
    taken for the default."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (an unset shell variable?): name a folder, or leave "
                                         "the option out for the default")
    return text


def _file(text: str) -> str:
    """An output file argument: an empty one (an unset shell variable) is refused."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (an unset shell variable?): name a file")
    return text


def _on_sigterm(*_):
    raise Terminated()


def _backend_options(chosen: str | None = None) -> dict[str, dict]:
    """Every backend's declared flags, ``{dest: {backend: Option}}``: the registered
    ones and a ``--driver module:Class`` given on the command line. A backend that
    fails to load offers none (choosing it reports why)."""
    import drivers

    names = drivers.available()
    if chosen and chosen not in names:
        names.append(chosen)
    table: dict[str, dict] = {}
    for name in names:
        try:
            cls = drivers.get_driver_class(name)
        except drivers.DriverConfigurationError:
            continue
        for opt in cls.cli_options:
            table.setdefault(opt.flag.lstrip("-").replace("-", "_"), {})[name] = opt
    return table


def _driver_options(args, driver: str) -> tuple[dict, str | None]:
    """The chosen backend's options from its own flags (its own conversion and
    default); a flag it does not declare is an error naming the backends that do."""
    opts, foreign = {}, {}
    for dest, owners in args.backend_options.items():
        value = getattr(args, dest)
        opt = owners.get(driver)
        if opt is None:
            if value is not None:
                foreign.setdefault(" or ".join(sorted(owners)), []).append(next(iter(owners.values())).flag)
            continue
        if value is None:
            value = opt.default
        elif opt.store is not None:
            value = opt.store
        elif opt.problem(value):
            return {}, opt.problem(value)
        if value is not None:
            opts.update(opt.options(value))
    if foreign:
        return {}, "; ".join(f"{'/'.join(flags)}: need --driver {who}" for who, flags in foreign.items())
    return opts, None


def _add_backend_options(parser: argparse.ArgumentParser, chosen: str | None) -> None:
    """One argparse flag per declared flag; backends sharing a flag must declare it
    alike (same value type and choices), else the later one's is left out."""
    table = _backend_options(chosen)
    for dest, owners in table.items():
        first = next(iter(owners.values()))
        for name, o in list(owners.items()):
            if (o.store is None, o.type, o.choices) != (first.store is None, first.type, first.choices):
                print(f"harness: warning: backend {name} declares {o.flag} unlike "
                      f"{next(iter(owners))}; its {o.flag} is left out", file=sys.stderr)
                del owners[name]
        who = "/".join(sorted(owners))
        if first.store is not None:
            parser.add_argument(first.flag, dest=dest, action="store_const", const=True, default=None,
                                help=f"{who}: {first.help}")
        else:
            parser.add_argument(first.flag, dest=dest, type=first.type, choices=first.choices, default=None,
                                help=f"{who}: {first.help}")
    parser.set_defaults(backend_options=table)


def _chosen_driver(argv: list[str]) -> str | None:
    """``--driver X`` of a ``run`` command line, before parsing it."""
    for i, a in enumerate(argv):
        if a == "--driver" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--driver="):
            return a.split("=", 1)[1]
    return None


INTERFACE_HELP = "python-can interface (default: python-can's configuration, else socketcan on Linux)"


def _sigterm_raises() -> None:
    """SIGTERM raises ``Terminated``: handled like Ctrl-C, exit 143."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():     # handlers belong to the main thread
        signal.signal(signal.SIGTERM, _on_sigterm)


def _cmd_run(args) -> int:
    import drivers
    from harness.run import run_scenario
    from harness.summary import final_brief
    from harness.scenario import load_scenario, resolve_scenario

    _sigterm_raises()
    sc = load_scenario(resolve_scenario(args.scenario))
    if args.control:
        from harness.campaign.campaign import control_overrides
        from harness.scenario import with_control
        sc = with_control(sc, control_overrides(tuple(args.control), "harness run"), "harness run --control")
    driver = args.driver or sc.driver
    out = args.out or f"results/{sc.name}"
    opts, bad = _driver_options(args, driver)
    if bad:
        print(f"harness: error: {bad}", file=sys.stderr)
        return 2
    banner = f"harness: running {sc.name} ({sc.path}) on {driver}, writing {out}/"
    s = run_scenario(sc, driver, out, progress=not args.quiet, plots=not args.no_plots, driver_options=opts,
                     video=not args.no_video, banner=banner)
    def fmt(x, spec):
        return "n/a" if x is None else format(x, spec)

    truth = (f"collision={s['collision']}, occluded_steps={s['occluded_steps']}, "
             f"out_of_view_steps={s['out_of_view_steps']}, min clearance {fmt(s['min_clearance_m'], '.3f')} m"
             if s["ground_truth"] else "no ground truth (collision, occlusion not measured)")
    timing = (f", {s['deadline_misses']} deadline misses (worst {s['max_overrun_ms']:.0f} ms late)"
              if s.get("deadline_misses") else "") + final_brief(s, drivers.get_driver_class(s["driver"]))
    print(f"{'SUCCESS' if s['success'] else 'FAILURE'}: {sc.name} on {driver}: "
          f"final error {fmt(s['final_feature_error_px'], '.3f')} px (settled {fmt(s['settled_feature_error_px'], '.3f')} "
          f"px), {truth}, "
          f"{s['steps']} steps, {s['sim_time_s']:.1f} s, x{fmt(s['realtime_factor'], '.1f')} real time{timing}"
          + (f", stopped by {s['stopped_by']}" if s["stopped_by"] not in ("converged", "duration") else ""))
    if "renderer" in s["driver_info"]:
        shadow = s["driver_info"].get("shadow_pass")
        print(f"  sensors {s['driver_info']['sensors']}, renderer {s['driver_info']['renderer']}"
              + (f", shadow pass {shadow}" if shadow not in (None, "none") else ""))
    for e in s["episodes"]:
        extra = "".join(f", {k}={e[k]}" for k in ("obstacle", "mu_oa_peak", "rises_again") if k in e)
        print(f"  mu_{e['controller']}: {e['t_start']:.2f}-{e['t_end']:.2f} s, peak {e['mu_peak']:.2f}{extra}")
    for w in s["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0 if s["success"] else 1


def _pool_options_refused(args, cmd: str) -> bool:
    """``--workers`` below 1 or ``--address`` without ``--backend ray``: said, and True."""
    if args.workers is not None and args.workers < 1:
        print(f"harness {cmd}: error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return True
    if args.address is not None and args.backend != "ray":
        print(f"harness {cmd}: error: --address needs --backend ray", file=sys.stderr)
        return True
    return False


def _cmd_campaign(args) -> int:
    if args.family == "compare":
        from harness.campaign.compare import compare, format_compare

        if len(args.others) != 2:
            print("harness campaign compare: error: give two campaign folders: compare A B", file=sys.stderr)
            return 2
        rep = compare(*args.others)
        print(json.dumps(rep, indent=2) if args.json else format_compare(rep))
        return 1 if rep["regressions"] else 0
    if args.others:
        print(f"harness campaign: error: unexpected arguments {args.others}", file=sys.stderr)
        return 2
    from harness.campaign import Campaign, Spec, resolve_family
    from harness.campaign.report import format_summary

    if _pool_options_refused(args, "campaign"):
        return 2
    _sigterm_raises()
    n = args.n if args.n is not None or args.in_scope is not None else 100
    spec = Spec(str(resolve_family(args.family)), args.seed, n, args.in_scope, args.driver, args.sensors,
                tuple(args.control), args.shadow_pass)
    if args.sweep:
        return _cmd_sweep(args, spec)
    camp = Campaign(spec, args.out)
    if not args.quiet:
        print(f"harness: campaign {camp.family.name} seed {args.seed} on {camp.driver}, writing {camp.out}/",
              file=sys.stderr)
    try:
        s = camp.run(args.workers, args.backend, args.address, args.quiet, args.run_timeout)
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"harness: campaign {what}; every finished run is kept in {camp.out}/runs.csv "
              "(the same command resumes)", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    print(format_summary(s))
    return 0


def _cmd_falsify(args) -> int:
    from harness.campaign import resolve_family
    from harness.campaign.robustness import FAILURES
    from harness.falsify import Falsify, FalsifySpec, format_report

    if _pool_options_refused(args, "falsify"):
        return 2
    _sigterm_raises()
    fail_on = tuple(o.strip() for o in args.fail_on.split(",")) if args.fail_on else FAILURES
    spec = FalsifySpec(str(resolve_family(args.family)), args.budget, args.seed, args.batch, args.driver,
                       args.sensors, tuple(args.control), args.random, args.shrink_runs, fail_on)
    f = Falsify(spec, args.out)
    if not args.quiet:
        print(f"harness: falsify {f.camp.family.name} seed {args.seed} on {f.camp.driver}, writing {f.out}/",
              file=sys.stderr)
    try:
        rep = f.run(args.workers, args.backend, args.address, args.quiet)
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"harness: falsify {what}; every finished run is kept in {f.out}/runs.csv "
              "(the same command resumes)", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    print(json.dumps(rep, indent=2) if args.json else format_report(rep), end="" if not args.json else "\n")
    return 0


def _cmd_sweep(args, spec) -> int:
    from harness.campaign.sweep import format_sweep, level_campaigns, run_sweep

    out = level_campaigns(spec, args.sweep, args.out)[0][1].out.parent       # checked: a bad --sweep exits 2 here
    if not args.quiet:
        print(f"harness: sweep of {', '.join(s.partition('=')[0] for s in args.sweep)} on {spec.family_path}, "
              f"writing {out}/", file=sys.stderr)
    try:
        sw = run_sweep(spec, args.sweep, args.out, args.workers, args.backend, args.address, args.quiet,
                       args.run_timeout)
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"harness: sweep {what}; every finished run is kept in {out}/level-*/runs.csv "
              "(the same command resumes)", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    print(format_sweep(sw), end="")
    return 0


def _bench_command(args) -> str:
    """The ``harness bench`` command line that ``args`` stand for (written into the
    Markdown, which that command regenerates)."""
    parts = ["harness bench"]
    for flag, value in (("--quick", args.quick), ("--no-pybullet", args.no_pybullet), ("--estimation", args.estimation),
                        ("--impairments", args.impairments), ("--sonar-ring", args.sonar_ring)):
        if value:
            parts.append(flag)
    for flag, value, default in (("--hil-runs", args.hil_runs, None), ("--seeds", args.seeds, 0),
                                 ("--campaign", args.campaign, 0), ("--worker-memory", args.worker_memory, 0),
                                 ("--falsify", args.falsify, 0), ("--falsify-budget", args.falsify_budget, 0)):
        if value != default:
            parts.append(f"{flag} {value}")
    parts.append("--markdown" if args.markdown == "-" else f"--markdown {shlex.quote(args.markdown)}")
    return " ".join(parts)


def _cmd_bench(args) -> int:
    from harness.tools.bench import WORKER_MEMORY_WARMUP, run_bench

    if args.worker_memory and args.worker_memory <= WORKER_MEMORY_WARMUP + 1:
        print(f"harness bench: error: --worker-memory {args.worker_memory}: must be more than "
              f"{WORKER_MEMORY_WARMUP + 1} (runs after the first {WORKER_MEMORY_WARMUP} give the growth)",
              file=sys.stderr)
        return 2
    if args.falsify < 0 or args.falsify_budget < 0 or (args.falsify_budget and not args.falsify):
        print("harness bench: error: --falsify N takes N >= 1 seeds, and --falsify-budget B >= 1 runs goes "
              "with it", file=sys.stderr)
        return 2
    if args.markdown == "-" and args.json:
        print("harness bench: error: --markdown without a PATH prints the Markdown; --json would print over it "
              "(give --markdown a PATH to write the file and print the JSON)", file=sys.stderr)
        return 2
    if args.markdown not in (None, "-"):       # refused now, not after minutes of measuring
        target = Path(args.markdown)
        why = ("its folder does not exist" if not target.resolve().parent.is_dir() else
               "a folder" if target.is_dir() else
               "not writable" if not os.access(target if target.exists() else target.resolve().parent, os.W_OK)
               else None)
        if why:
            print(f"harness bench: error: --markdown {args.markdown}: {why}", file=sys.stderr)
            return 2
    if args.markdown is not None:
        from harness.tools.bench_markdown import machine, render

        host = machine()                   # before the bench loads the machine itself
    res = run_bench(quick=args.quick, pybullet=not args.no_pybullet, hil_runs=args.hil_runs, seeds=args.seeds,
                    campaign=args.campaign, estimation=args.estimation, worker_memory_runs=args.worker_memory,
                    impairments=args.impairments, sonar_ring=args.sonar_ring, falsify_seeds=args.falsify,
                    falsify_budget=args.falsify_budget)
    if args.markdown is not None:
        md = render(res, _bench_command(args), host)
        if args.markdown == "-":
            print(md, end="")
            return 0
        Path(args.markdown).write_text(md, encoding="utf-8")
        print(f"harness bench: wrote {args.markdown}", file=sys.stderr)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:40s} {v}")
    return 0


def _cmd_motor_node(args) -> int:
    from drivers.can.motor_node import MotorNodeCfg, main as node_main

    watchdog = {} if args.watchdog_ms is None else {"watchdog_s": args.watchdog_ms / 1e3}
    cfg = MotorNodeCfg(feedback_period_s=args.feedback_ms / 1e3, **watchdog)
    try:
        cfg.validate()
    except ConfigError as exc:
        flag = {"watchdog_s": "--watchdog-ms", "feedback_period_s": "--feedback-ms"}.get(exc.key, exc.key)
        print(f"harness motor-node: error: {flag}: {exc.reason}", file=sys.stderr)
        return 2
    if cfg.feedback_period_s >= cfg.watchdog_s:
        print("harness motor-node: error: --feedback-ms must be shorter than --watchdog-ms", file=sys.stderr)
        return 2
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
    from harness.canlog import parse_ids, replay

    ids = parse_ids(args.ids) if args.ids is not None else None
    n = replay(args.log, args.channel, args.interface, ids)
    print(f"harness: replayed {n} frames from {args.log} on {args.channel}", file=sys.stderr)
    return 0


def _ms_window(text: str) -> tuple[float, float]:
    """``--cycle-abs-ms LO,HI``: two numbers of milliseconds, 0 <= LO < HI."""
    parts = text.split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise ConfigError("--cycle-abs-ms", "value", f"{text!r}: give two numbers of ms, LO,HI (e.g. 100,200)") \
            from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise ConfigError("--cycle-abs-ms", "value", f"{text!r}: need 0 <= LO < HI")
    return lo, hi


def _cmd_check_frames(args) -> int:
    from harness.canlog import check_frames, format_report, parse_ids

    if args.period_ms is not None and not (args.period_ms > 0 and math.isfinite(args.period_ms)):
        print(f"harness check-frames: error: --period-ms must be > 0, got {args.period_ms:g}", file=sys.stderr)
        return 2
    if not (0 < args.cycle_rel and math.isfinite(args.cycle_rel)):
        print(f"harness check-frames: error: --cycle-rel must be > 0, got {args.cycle_rel:g}", file=sys.stderr)
        return 2
    abs_ms = _ms_window(args.cycle_abs_ms) if args.cycle_abs_ms is not None else None
    try:
        ids = None if args.cycle_ids is None else "all" if args.cycle_ids.strip() == "all" else parse_ids(args.cycle_ids)
    except ConfigError as exc:          # parse_ids names replay's --ids
        raise ConfigError("--cycle-ids", exc.key, exc.reason) from None
    rep = check_frames(args.log, args.trace, Ts=args.period_ms / 1e3 if args.period_ms is not None else None,
                       cycle_rel=args.cycle_rel, cycle_abs_ms=abs_ms, cycle_ids=ids)
    print(json.dumps(rep, indent=2) if args.json else format_report(rep))
    return 0 if rep["ok"] else 1


def _cmd_faults(args) -> int:
    from harness.faults import main as faults_main

    channels = args.channels.split(",") if args.channels else None
    link = {}
    for flag, value, key in (("--can-lead-ms", args.can_lead_ms, "lead_ms"),
                             ("--feedback-timeout-ms", args.feedback_timeout_ms, "feedback_timeout_s")):
        if value is None:
            continue
        if not math.isfinite(value) or value <= 0:
            raise ConfigError(flag, "value", f"must be a number of ms > 0, got {value:g}")
        link[key] = value if key == "lead_ms" else value / 1e3
    return faults_main(args.plan, args.out, args.interface, args.only, channels, args.json, link)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (its usage block is for --help)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser. Given the command line, the backends' flags are loaded for ``run``
    only (importing every backend would slow every other command)."""
    ap = _Parser(prog="harness", description="Occlusion/obstacle-avoiding visual servoing harness")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a scenario and write results/<scenario>/")
    r.add_argument("scenario", nargs="?", default=None, help="scenario file or shipped name (default: paper)")
    r.add_argument("--driver", default=None, help="backend (default: the scenario's)")
    r.add_argument("--out", default=None, type=_folder, help="output folder (default: results/<scenario>)")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--no-video", action="store_true", help="do not write camera.mp4")
    r.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="a controller.yaml key for this run (repeatable), e.g. occlusion=both")
    if argv is None or argv[:1] == ["run"]:
        _add_backend_options(r, _chosen_driver(argv or []))
    else:
        r.set_defaults(backend_options={})
    r.set_defaults(func=_cmd_run)
    c = sub.add_parser("campaign", help="run a scenario family by the hundred or thousand, with statistics; "
                       "'campaign compare A B' lists changed outcomes")
    c.add_argument("family", help="family file or shipped name (configs/campaigns/NAME.yaml: isolated, clutter, paper_like, posts, each also "
                   "as NAME_robot_like; room; clutter_sonar_imperfect, room_sonar_imperfect), or 'compare'")
    c.add_argument("others", nargs="*", help=argparse.SUPPRESS)
    c.add_argument("--n", type=int, default=None, help="scenarios to draw: indices 0..N-1 (default 100)")
    c.add_argument("--in-scope", type=int, default=None, metavar="N",
                   help="draw until N scenarios are in scope (at most 50·N draws) instead of --n")
    c.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    c.add_argument("--driver", default=None, help="backend (default: the base scenario's)")
    c.add_argument("--sensors", choices=("rendered", "geometric"), default=None,
                   help="simulator sensors (default: the base scenario's, else the backend's)")
    c.add_argument("--shadow-pass", default=None, metavar="MODE",
                   help="rendered pybullet runs: the EGL renderer's shadow-map pass, auto, on or off (default auto: "
                   "off where it can be switched); recorded in campaign.json, and a resume must match it")
    c.add_argument("--workers", type=int, default=None, help="local processes or local Ray CPUs (default: all cores)")
    c.add_argument("--backend", choices=("local", "ray"), default="local")
    c.add_argument("--address", default=None, help="ray: an existing cluster's address (default: a local instance)")
    c.add_argument("--run-timeout", type=float, default=None, metavar="S",
                   help="local workers: a run still going after S s of wall time is killed, tried once more, "
                   "then recorded as an error")
    c.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="a controller.yaml key for this campaign's runs (repeatable), e.g. clutter=paper: "
                   "campaigns of one family and seed with different controllers compare scenario by scenario")
    c.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="run the same scenarios at each value of KEY, impairments.<key> or control.<key> (repeatable: "
                   "sweeps of one length are zipped), one campaign in OUT/level-<i>/ each, and write "
                   "OUT/sweep.{json,md,png} (default OUT results/campaigns/<family>-sweep)")
    c.add_argument("--out", default=None, type=_folder, help="output folder (default results/campaigns/<family>)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--json", action="store_true", help="compare: JSON output")
    c.set_defaults(func=_cmd_campaign)
    f = sub.add_parser("falsify", help="search a family's draws for failures (cross-entropy), shrink and "
                       "cluster them, and estimate the failure rate by importance sampling")
    f.add_argument("family", help="family file or shipped name (as campaign's)")
    f.add_argument("--budget", type=int, required=True, metavar="N", help="runs to spend on the search")
    f.add_argument("--seed", type=int, default=0, help="the search's seed (default 0)")
    f.add_argument("--batch", type=int, default=50, metavar="B",
                   help="runs between two updates of the search's proposal (default 50)")
    f.add_argument("--random", action="store_true",
                   help="plain random sampling from the family instead: the baseline, in the same folder layout")
    f.add_argument("--shrink-runs", type=int, default=30, metavar="N",
                   help="re-runs to shrink each failure cluster's representative (default 30; 0: no shrinking)")
    f.add_argument("--fail-on", default=None, metavar="OUTCOMES",
                   help="the outcomes that count as a failure, a comma list of collision, blocked, occluded, lost, "
                   "not_converged (default: all); the search then follows their margins alone, e.g. "
                   "--fail-on collision searches the clearance")
    f.add_argument("--driver", default=None, help="backend (default: the base scenario's)")
    f.add_argument("--sensors", choices=("rendered", "geometric"), default=None,
                   help="simulator sensors (default: the base scenario's, else the backend's)")
    f.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="a controller.yaml key for every run (repeatable)")
    f.add_argument("--workers", type=int, default=None, help="local processes or local Ray CPUs (default: all cores)")
    f.add_argument("--backend", choices=("local", "ray"), default="local")
    f.add_argument("--address", default=None, help="ray: an existing cluster's address (default: a local instance)")
    f.add_argument("--out", default=None, type=_folder,
                   help="output folder (default results/falsify/<family>, with --random <family>-random)")
    f.add_argument("--quiet", action="store_true", help="no progress bar")
    f.add_argument("--json", action="store_true", help="print falsify.json instead of the table")
    f.set_defaults(func=_cmd_falsify)
    b = sub.add_parser("bench", help="measure the control core, the kinematic and the pybullet missions")
    b.add_argument("--json", action="store_true")
    b.add_argument("--markdown", nargs="?", const="-", default=None, type=_file, metavar="PATH",
                   help="print the figures as Markdown tables, each against its goal, with the machine and the "
                        "date; with PATH, write them to PATH (and print the figures as without it): BENCHMARKS.md is this")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument("--no-pybullet", action="store_true", help="skip the pybullet missions")
    b.add_argument("--hil-runs", type=int, default=None, metavar="N",
                   help="rendered HIL paper missions to run (default 3, --quick 1)")
    b.add_argument("--seeds", type=int, default=0, metavar="N",
                   help="also run the direct rendered paper mission with seeds 0..N-1 and count successes")
    b.add_argument("--campaign", type=int, default=0, metavar="N",
                   help="also run N isolated kinematic scenarios on 1 and 2 workers and on local Ray (scaling)")
    b.add_argument("--estimation", action="store_true",
                   help="only the hidden-target estimate's error after 0.5/1/2/5 s per scheme (paper mission, "
                        "avoidance manoeuvres; kinematic and pybullet)")
    b.add_argument("--worker-memory", type=int, default=0, metavar="N",
                   help="only a rendered campaign worker's memory: N short rendered runs on one PyBullet client, "
                        "kept and reconnected every 10 runs (RSS growth per run)")
    b.add_argument("--impairments", action="store_true",
                   help="only the impairments' cost: the kinematic tick with the timing and actuator models "
                        "on (and the controller's compensations) against the ideal tick, and the rendered tick "
                        "with the camera models on against the camera at its defaults")
    b.add_argument("--sonar-ring", action="store_true",
                   help="only the sonar ring model's cost a period (harness.sonar_ring) on the paper mission's "
                        "cylinders and on a cluttered room")
    b.add_argument("--falsify", type=int, default=0, metavar="N",
                   help="only what harness falsify buys over random sampling: runs to the first failure over seeds "
                        "0..N-1 on clutter and posts (kinematic), the search against --random")
    b.add_argument("--falsify-budget", type=int, default=0, metavar="B",
                   help="with --falsify: also the failure clusters each finds in B runs (seed 0)")
    b.set_defaults(func=_cmd_bench)
    m = sub.add_parser("motor-node", help="play the robot's motor controllers on a CAN bus")
    m.add_argument("--channel", required=True)
    m.add_argument("--interface", default=None, help=INTERFACE_HELP)
    m.add_argument("--watchdog-ms", type=float, default=None,
                   help="stop the motors after this long without a valid command (default: 3 command periods, "
                        "from configs/robot.dbc)")
    m.add_argument("--feedback-ms", type=float, default=10.0)
    m.add_argument("--report", default=None, help="write the final counts (JSON) to this file")
    m.add_argument("--verbose", action="store_true", help="print every rejected frame")
    m.set_defaults(func=_cmd_motor_node)
    sn = sub.add_parser("sonar-node", help="play the robot's ultrasonic board on a CAN bus (fixed obstacles)")
    sn.add_argument("--channel", required=True)
    sn.add_argument("--interface", default=None, help=INTERFACE_HELP)
    sn.add_argument("--urdf", default=str(resources.path("urdf/scout.urdf")),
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
    rp.add_argument("--interface", default=None, help=INTERFACE_HELP)
    rp.add_argument("--ids", default=None, help="only these identifiers (hex, comma-separated)")
    rp.set_defaults(func=_cmd_replay)
    cf = sub.add_parser("check-frames", help="validate the command frames of a candump -L log")
    cf.add_argument("log")
    cf.add_argument("--trace", default=None, help="trace.csv of the run: compare the decoded velocities")
    cf.add_argument("--period-ms", type=float, default=None,
                    help="the command period (default: the DBC's GenMsgCycleTime, 150 ms)")
    cf.add_argument("--cycle-rel", type=float, default=0.5, metavar="FRACTION",
                    help="cycle-time monitor: the relative window, ± this fraction of each message's cycle time "
                         "(default 0.5)")
    cf.add_argument("--cycle-abs-ms", default=None, metavar="LO,HI",
                    help="cycle-time monitor: an absolute window for every interval, in ms")
    cf.add_argument("--cycle-ids", default=None, metavar="IDS",
                    help="the identifiers whose cycle-time violations fail the check (hexadecimal, "
                         "comma-separated, or all; default: the commands, 110,111); the others are reported")
    cf.add_argument("--json", action="store_true")
    cf.set_defaults(func=_cmd_check_frames)
    fp = sub.add_parser("faults", help="inject the CAN faults of a plan into the HIL mission, one verdict each")
    fp.add_argument("plan", help="fault plan file or shipped name (configs/faults/NAME.yaml: bench)")
    fp.add_argument("--out", default=None, help="output folder (default: results/faults/<plan>)")
    fp.add_argument("--only", action="append", default=None, metavar="NAME", help="run this fault only (repeatable)")
    fp.add_argument("--interface", default="virtual",
                    help="python-can interface of the two buses (default: virtual, in this process)")
    fp.add_argument("--channels", default=None, metavar="CTL,NODE",
                    help="the controller's and the motor node's channels (e.g. vcan0,vcan1; default: virtual "
                         "channels of the fault's name)")
    fp.add_argument("--can-lead-ms", type=float, default=None,
                    help="the controller link's lead before each transmission (default 30; wider on a slow host)")
    fp.add_argument("--feedback-timeout-ms", type=float, default=None,
                    help="the controller's limit on a feedback frame's age (default 600; the feedback faults' "
                         "verdicts assume it)")
    fp.add_argument("--json", action="store_true", help="print the report as JSON")
    fp.set_defaults(func=_cmd_faults)
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv).parse_args(argv)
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
        where = getattr(exc, "outputs_written", None)
        print(f"harness: {what}; " + (f"robot commanded to zero, outputs written to {where}/" if where else
                                       "before the run started: nothing was written"), file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except Exception as exc:
        from drivers.errors import DriverConfigurationError, DriverError
        if isinstance(exc, DriverConfigurationError):
            print(f"harness: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, DriverError):
            print(f"harness: driver error: {exc}", file=sys.stderr)
            return 3
        return _internal_error(exc, getattr(exc, "outputs_written", None))


INTERNAL_ERROR = 4      # a fault of the harness itself: not 1, "mission failed" (the robot's unit accepts 1)


def _internal_error(exc: BaseException, results_dir: str | None) -> int:
    """One line on stderr; the traceback in the run's results folder when this run
    wrote its outputs there (``results_dir``), else in a file of the system's
    temporary folder (an earlier run's folder is not this run's)."""
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(exc))
    folder = Path(results_dir) if results_dir else None
    try:
        if folder is not None:
            from harness.trace import atomic_write
            path = folder / "traceback.txt"
            atomic_write(path, lambda fh: fh.write(text))
        else:
            fd, name = tempfile.mkstemp(prefix="harness-traceback-", suffix=".txt")
            with open(fd, "w") as fh:
                fh.write(text)
            path = Path(name)
        where = f"traceback in {path}"
    except OSError as e:
        where = f"the traceback could not be written ({e.strerror})"
    print(f"harness: internal error: {type(exc).__name__}: {exc}; {where}", file=sys.stderr)
    return INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
