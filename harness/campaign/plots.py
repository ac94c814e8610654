"""A campaign's plots: success rate against obstacle count and spacing (with 95 %
Wilson intervals), the minimum-clearance histogram, and a gallery of the failures'
trajectories to look at first."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from harness.campaign.runner import RATED
from harness.campaign.stats import wilson
from harness.trace import read_trace

COLOURS = {"success": "tab:green", "collision": "tab:red", "occluded": "tab:purple", "lost": "tab:orange",
           "not_converged": "tab:gray", "blocked": "tab:brown"}
SPACING_BINS = (0.0, 0.5, 0.75, 1.0, 1.5, 2.0, math.inf)      # nearest gap / 2 d+
GALLERY = 24


def _rate_bars(ax, labels, groups, xlabel):
    ks = [sum(r["outcome"] == "success" for r in g) for g in groups]
    ns = [len(g) for g in groups]
    p = [k / n if n else np.nan for k, n in zip(ks, ns)]
    ci = [wilson(k, n) for k, n in zip(ks, ns)]
    err = np.array([[max(pi - lo, 0.0), max(hi - pi, 0.0)] if n else [0, 0] for pi, (lo, hi), n in zip(p, ci, ns)]).T
    x = np.arange(len(labels))
    ax.bar(x, p, yerr=err, capsize=4, color="tab:green", alpha=0.8)
    for xi, k, n in zip(x, ks, ns):
        ax.text(xi, 0.02, f"{k}/{n}", ha="center", fontsize=8)
    ax.set_xticks(x, labels)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (95 % Wilson)")
    ax.grid(axis="y", alpha=0.3)


def write_campaign_plots(out: Path, rows: list[dict], summary: dict, d_plus: float) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = out / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    ran = [r for r in rows if r["outcome"] in RATED]
    title = f"{summary['family']} seed {summary['seed']}, {summary['driver']} ({summary['sensors'] or 'default'})"
    written = []

    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    counts = sorted({int(r["obstacles"]) for r in ran})
    _rate_bars(axs[0], [str(c) for c in counts], [[r for r in ran if int(r["obstacles"]) == c] for c in counts],
               "obstacles")
    gap = np.array([float(r["spacing_over_2dplus"]) if r["spacing_over_2dplus"] else np.inf for r in ran])
    labels, groups = [], []
    for lo, hi in zip(SPACING_BINS[:-1], SPACING_BINS[1:]):
        sel = [r for r, g in zip(ran, gap) if lo <= g < hi]
        labels.append(f"{lo:g}–{hi:g}" if math.isfinite(hi) else f"≥{lo:g}")
        groups.append(sel)
    labels.append("one/none")
    groups.append([r for r, g in zip(ran, gap) if not math.isfinite(g)])
    _rate_bars(axs[1], labels, groups, "nearest obstacle spacing / 2 d+ (dashed: 2 d+)")
    axs[1].axvline(2.5, color="k", lw=0.8, ls="--")
    fig.suptitle(title)
    written.append(folder / "success_rate.png")
    fig.savefig(written[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(-0.3, 1.5, 37)
    for o in RATED:
        v = [float(r["min_clearance_m"]) for r in ran if r["outcome"] == o and r["min_clearance_m"]]
        if v:
            ax.hist(np.clip(v, bins[0], bins[-1]), bins=bins, alpha=0.6, label=f"{o} ({len(v)})", color=COLOURS[o])
    ax.axvline(0, color="k", lw=1)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.set_xlabel("minimum body clearance over the run (m; < 0: collision)")
    ax.set_ylabel("runs")
    ax.set_title(title)
    written.append(folder / "clearance.png")
    fig.savefig(written[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)

    fails = [r for r in ran if r["outcome"] != "success"][:GALLERY]
    if fails:
        written.append(_gallery(plt, out, fails, folder / "failures.png", title, d_plus))
    return written


def _gallery(plt, out: Path, fails: list[dict], path: Path, title: str, d_plus: float) -> Path:
    from matplotlib.patches import Circle, Polygon

    from harness.run_plots import box_outline
    from harness.world import Box

    cols = min(6, len(fails))
    rows = math.ceil(len(fails) / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(3 * cols, 3 * rows), squeeze=False)
    for ax in axs.flat:
        ax.set_axis_off()
    for ax, r in zip(axs.flat, fails):
        stem = out / "scenarios" / f"{int(r['index']):05d}"
        sc = yaml.safe_load(stem.with_suffix(".yaml").read_text())
        for o in sc["obstacles"]:
            ax.add_patch(Circle((o["x"], o["y"]), o["radius"], color="0.35" if o["height"] > 1.0 else "0.65"))
            ax.add_patch(Circle((o["x"], o["y"]), o["radius"] + d_plus, fill=False, ls=":", lw=0.6, color="k"))
        for o in sc.get("boxes", []):
            b = Box(o["x"], o["y"], o["yaw"], o["size_x"], o["size_y"], o["height"])
            ax.add_patch(Polygon(box_outline(b), color="0.35" if b.height > 1.0 else "0.65"))
            ax.add_patch(Polygon(box_outline(b, d_plus), fill=False, ls=":", lw=0.6, color="k"))
        trace = stem.parent / f"{stem.name}.trace.csv"
        if trace.exists():
            c = read_trace(trace)
            ax.plot(c["x"], c["y"], "-", lw=1.2, color=COLOURS[r["outcome"]])
        tx, ty = sc["target"]["position"][:2]
        ax.plot([tx], [ty], "g s", ms=6)
        ax.plot([sc["start"]["x"]], [sc["start"]["y"]], "bo", ms=4)
        ax.set_aspect("equal")
        ax.set_axis_on()
        ax.tick_params(labelsize=6)
        ax.set_title(f"#{r['index']} {r['outcome']}", fontsize=8, color=COLOURS[r["outcome"]])
    fig.suptitle(f"{title}: failures (first {len(fails)}); grey: tall / light: low obstacles, dotted: ξ+")
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def write_sweep_plot(path: Path, sw: dict) -> Path:
    """The success and collision rates, with their 95 % Wilson intervals, against the
    sweep's level (labelled with its values); dashed: the success floor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = sw["levels"]
    x = np.arange(len(levels))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(levels)), 4))
    for what, colour, dx in (("success", "tab:green", -0.06), ("collision", "tab:red", 0.06)):
        rated = [lv[what] for lv in levels]
        p = np.array([r["rate"] if r["n"] else np.nan for r in rated])
        lo, hi = (np.array([r["wilson95"][j] for r in rated]) for j in (0, 1))
        err = np.vstack([np.clip(p - lo, 0, None), np.clip(hi - p, 0, None)])
        ax.errorbar(x + dx, p, yerr=err, fmt="o-", capsize=4, color=colour, label=f"{what} rate (95 % Wilson)")
    ax.axhline(sw["success_floor"], color="k", lw=0.8, ls="--")
    ax.set_xticks(x, ["\n".join(f"{v}" for v in lv["values"].values()) for lv in levels])
    ax.set_xlabel(", ".join(sw["keys"]))
    ax.set_ylim(-0.03, 1.05)
    ax.set_ylabel("rate over the in-scope runs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left")
    ns = sorted({lv["n"] for lv in levels})
    ax.set_title(f"{sw['family']} seed {sw['seed']}, {sw['driver']} ({sw['sensors'] or 'default'}), "
                 f"n = {'/'.join(map(str, ns))} per level")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
