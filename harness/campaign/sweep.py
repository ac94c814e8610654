"""``harness campaign FAMILY --sweep KEY=v1,v2,...``: the same scenarios at each level
of one or more keys (``impairments.*`` scenario keys, ``control.*`` controller.yaml
keys; several sweeps of one length are zipped), one campaign folder per level
(``OUT/level-<i>/``, resumable as any campaign), and the rates against the level:
``OUT/sweep.json``, ``OUT/sweep.md``, ``OUT/sweep.png``."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import yaml

from harness.campaign.campaign import Campaign, Spec, control_overrides
from harness.campaign.impdraw import set_key
from harness.campaign.runner import RATED
from harness.campaign.stats import rate
from harness.config import ConfigError, StrictLoader
from harness.scenario import with_control
from harness.trace import atomic_write

OPTION = "harness campaign --sweep"
SECTIONS = ("impairments", "control")
SUCCESS_FLOOR = 0.9         # the level reported: the first whose success rate falls below this


def parse_sweeps(items: list[str]) -> list[tuple[str, list]]:
    """``KEY=v1,v2,...`` → [(KEY, [v1, v2, ...])], each value read as YAML (the list
    is a YAML flow sequence: ``[0.01, 0],[0.02, 0]`` sweeps a pair). Syntax only:
    the values are checked against the family (``check_levels``)."""
    axes, seen = [], set()
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(OPTION, key or item, f"expects KEY=v1,v2,..., got {item!r}")
        if key.split(".", 1)[0] not in SECTIONS or "." not in key:
            raise ConfigError(OPTION, key, "unknown key: sweep impairments.<key> (a scenario's impairments block) "
                              "or control.<key> (a controller.yaml key)")
        if key in seen:
            raise ConfigError(OPTION, key, "given twice")
        seen.add(key)
        try:
            vals = yaml.load(f"[{values}]", Loader=StrictLoader)
        except yaml.YAMLError as exc:
            raise ConfigError(OPTION, key, f"unreadable values {values!r}: {str(exc).splitlines()[0]}") from None
        if not vals or any(v is None for v in vals):
            raise ConfigError(OPTION, key, f"expects one or more comma-separated values, got {values!r}")
        axes.append((key, vals))
    lengths = {len(v) for _, v in axes}
    if len(lengths) > 1:
        raise ConfigError(OPTION, axes[0][0], "sweeps of unequal length: "
                          + ", ".join(f"{k} has {len(v)}" for k, v in axes) + " (zipped sweeps need one length)")
    return axes


def check_levels(axes: list[tuple[str, list]], camp: Campaign) -> None:
    """Every level's values, checked as the scenario or controller.yaml key is (against
    the family's base, with the campaign's --control); errors name the option and key."""
    for key, vals in axes:
        section, sub = key.split(".", 1)
        if section == "control" and sub in control_overrides(camp.spec.control):
            raise ConfigError(OPTION, key, "also given by --control: give it once")
        for v in vals:
            if section == "impairments":
                set_key(camp.base.impairments, sub, v, OPTION, camp.base.Ts)
                continue
            try:
                with_control(camp.base, {sub: v}, OPTION)
            except ConfigError as exc:
                raise ConfigError(OPTION, f"control.{exc.key}", exc.reason) from None


def level_campaigns(spec: Spec, items: list[str], out: Path | None) -> list[tuple[dict, Campaign]]:
    """One campaign per level, with its values {KEY: value}: level i sets every key's
    i-th value. Everything is checked and nothing written."""
    axes = parse_sweeps(items)
    plain = Campaign(spec)
    check_levels(axes, plain)
    out = Path(out) if out is not None else plain.out.with_name(f"{plain.family.name}-sweep")
    levels = [{k: v[i] for k, v in axes} for i in range(len(axes[0][1]))]
    camps = [(lv, Campaign(replace(spec, overrides=spec.overrides + tuple(lv.items())), out / f"level-{i}"))
             for i, lv in enumerate(levels)]
    for _, c in camps:
        c.check_folder()            # another campaign in any level's folder: refused before any level runs
    return camps


def _level(i: int, values: dict, s: dict) -> dict:
    n, c = s["rated_runs"], s["counts"]
    return {"level": i, "values": values, "folder": s["out"], "drawn": s["drawn"], "n": n,
            "successes": c["success"], "collisions": c["collision"], "counts": {k: c[k] for k in (*RATED, "error")},
            "success": rate(c["success"], n), "collision": rate(c["collision"], n), "complete": s["complete"]}


def summarise_sweep(values: list[dict], summaries: list[dict]) -> dict:
    """Per level: n (rated, in scope), successes, collisions, each outcome, the two
    rates with their 95 % Wilson intervals; and the first level whose success rate
    (k/n) is below SUCCESS_FLOOR (None: none)."""
    levels = [_level(i, v, s) for i, (v, s) in enumerate(zip(values, summaries))]
    below = next((lv["level"] for lv in levels if lv["n"] and lv["success"]["rate"] < SUCCESS_FLOOR), None)
    first = summaries[0]
    return {"family": first["family"], "seed": first["seed"], "driver": first["driver"], "sensors": first["sensors"],
            "keys": list(values[0]), "levels": levels, "success_floor": SUCCESS_FLOOR, "first_level_below_floor": below}


def format_sweep(sw: dict) -> str:
    """The sweep as a Markdown table (sweep.md, and the command's output)."""
    def pct(r):
        lo, hi = r["wilson95"]
        return "—" if r["n"] == 0 else f"{100 * r['rate']:.1f} % ({100 * lo:.1f}–{100 * hi:.1f})"

    others = [k for k in (*RATED, "error") if k not in ("success", "collision")]
    head = ["level", *sw["keys"], "n", "success", "success rate (95 % Wilson)", "collisions",
            "collision rate (95 % Wilson)", *others]
    lines = [f"# Sweep: {sw['family']} seed {sw['seed']} on {sw['driver']} ({sw['sensors'] or 'default'} sensors)",
             "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for lv in sw["levels"]:
        cells = [lv["level"], *[json.dumps(lv["values"][k]) for k in sw["keys"]], lv["n"], lv["successes"],
                 pct(lv["success"]), lv["collisions"], pct(lv["collision"]),
                 *[lv["counts"][k] for k in others]]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    below = sw["first_level_below_floor"]
    lines += ["", f"Success first drops below {100 * sw['success_floor']:g} % at level {below} ("
              + ", ".join(f"{k} = {json.dumps(sw['levels'][below]['values'][k])}" for k in sw["keys"]) + ")."
              if below is not None else f"Success stays at or above {100 * sw['success_floor']:g} % at every level."]
    return "\n".join(lines) + "\n"


def write_sweep(out: Path, sw: dict) -> None:
    atomic_write(out / "sweep.json", lambda fh: json.dump(sw, fh, indent=2))
    atomic_write(out / "sweep.md", lambda fh: fh.write(format_sweep(sw)))
    from harness.campaign.plots import write_sweep_plot
    write_sweep_plot(out / "sweep.png", sw)


def run_sweep(spec: Spec, items: list[str], out: Path | None, workers: int | None = None, backend: str = "local",
              address: str | None = None, quiet: bool = False, timeout_s: float | None = None) -> dict:
    """Run every level (each resumable: finished runs are skipped), then write the
    sweep's table and plot beside the level folders."""
    camps = level_campaigns(spec, items, out)
    summaries = []
    for i, (values, c) in enumerate(camps):
        if not quiet:
            said = ", ".join(f"{k}={json.dumps(v)}" for k, v in values.items())
            print(f"harness: sweep level {i} of 0..{len(camps) - 1} ({said}), writing {c.out}/", file=sys.stderr)
        summaries.append(c.run(workers, backend, address, quiet, timeout_s))
    sw = summarise_sweep([v for v, _ in camps], summaries)
    write_sweep(camps[0][1].out.parent, sw)
    return sw
