"""The paper's figures 5-7 from a run: trajectory with envelopes, μ and the
relevant distances, control inputs."""

from __future__ import annotations

import math
from pathlib import Path


from harness.trace import read_trace


PLOTS = ("trajectory.png", "mu_distances.png", "controls.png")       # what write_plots writes


def box_outline(box, grow: float = 0.0, arc: int = 8) -> list[tuple[float, float]]:
    """The outline of a ``harness.world.Box`` grown by ``grow`` (the points within
    ``grow`` of it: its corners rounded, ``arc`` points each), counter-clockwise."""
    if grow <= 0:
        return list(box.corners)
    out = []
    for k, (x, y) in enumerate(box.corners):
        # corner k lies between the faces whose outward normals point at yaw + (k − 1)·π/2 and yaw + k·π/2
        a0 = box.yaw + (k - 1) * 0.5 * math.pi
        out += [(x + grow * math.cos(a0 + j * 0.5 * math.pi / arc), y + grow * math.sin(a0 + j * 0.5 * math.pi / arc))
                for j in range(arc + 1)]
    return out


def write_plots(folder: Path, sc, trace: Path) -> list[Path]:
    """The three figures of one run, from its trace.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    folder.mkdir(parents=True, exist_ok=True)
    c = read_trace(trace)
    t = c["t"]
    p = sc.control
    written = []

    # fig. 5: trajectory
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(c["x"], c["y"], "b-", lw=1.5, label="M (robot)")
    step = max(1, len(t) // 25)
    for i in range(0, len(t), step):
        if math.isfinite(c["theta"][i]):
            ax.arrow(c["x"][i], c["y"][i], 0.15 * math.cos(c["theta_pl"][i]), 0.15 * math.sin(c["theta_pl"][i]),
                     head_width=0.04, color="tab:orange", lw=0.8)
    for o in sc.obstacles:
        ax.add_patch(Circle((o.x, o.y), o.radius, color="0.4"))
        for d, style, name in ((p.d_plus, ":", "ξ+"), (p.d_0, "--", "ξ0"), (p.d_minus, "-.", "ξ−")):
            ax.add_patch(Circle((o.x, o.y), o.radius + d, fill=False, ls=style, color="k", lw=0.8))
    for b in sc.boxes_world:
        ax.add_patch(Polygon(box_outline(b), color="0.4"))
        for d, style in ((p.d_plus, ":"), (p.d_0, "--"), (p.d_minus, "-.")):
            ax.add_patch(Polygon(box_outline(b, d), fill=False, ls=style, color="k", lw=0.8))
    pts = sc.points
    ax.plot(pts[:2, 0], pts[:2, 1], "g-", lw=4, label="target")
    Cs, _ = sc.desired_camera()
    ax.plot(Cs[0], Cs[1], "g*", ms=12, label="desired camera")
    ax.plot(c["x"][0], c["y"][0], "bo", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{sc.name}: robot trajectory (fig. 5); arrows: pan direction")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    written.append(folder / PLOTS[0])
    fig.savefig(written[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # fig. 6: μ and distances
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axs[0].plot(t, c["mu_oa"], label="μ_oa")
    axs[0].plot(t, c["mu_ob"], label="μ_ob")
    axs[0].set_ylim(-0.05, 1.05)
    axs[0].legend()
    axs[0].set_title("μ and relevant distances (fig. 6)")
    axs[1].plot(t, c["d_occ_px"], label="d_occ (px)")
    for D, name in ((p.D_minus, "D−"), (p.D_0, "D0"), (p.D_plus, "D+")):
        axs[1].axhline(D, ls="--", lw=0.7, color="0.5")
    axs[1].set_ylim(0, max(3 * p.D_plus, 1))
    axs[1].legend()
    axs[2].plot(t, c["d_av_m"], label="d_av (m)")
    axs[2].plot(t, c["clearance_m"], label="body clearance (m)", alpha=0.7)
    for d in (p.d_minus, p.d_0, p.d_plus):
        axs[2].axhline(d, ls="--", lw=0.7, color="0.5")
    axs[2].set_ylim(0, 2 * p.d_plus)
    axs[2].legend()
    axs[2].set_xlabel("t (s)")
    written.append(folder / PLOTS[1])
    fig.savefig(written[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # fig. 7: control inputs
    fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for ax, name, unit in zip(axs, ("v", "omega", "varpi"), ("m/s", "rad/s", "rad/s")):
        ax.plot(t, c[name], "k-", label=f"{name} sent")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    axs[0].set_title("control inputs (fig. 7)")
    axs[2].set_xlabel("t (s)")
    written.append(folder / PLOTS[2])
    fig.savefig(written[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return written
