"""``trace.csv``: one row per period, streamed to disk as the run goes (each row
flushed, the file renamed to its final name when the run ends), and read back
for the plots. Also the atomic file writer every output of a run goes through."""

from __future__ import annotations

import csv
import math
import os
import tempfile
from pathlib import Path

import numpy as np

TRACE_COLUMNS = (
    ["t", "x", "y", "theta", "theta_pl", "l"]
    + [f"{c}_{a}" for c in ("vs", "oa", "ob") for a in ("v", "omega", "varpi")]
    + ["v", "omega", "varpi", "mu_oa", "mu_ob", "occlu", "avoid", "leave",
       "d_occ_px", "d_bord_px", "d_av_m", "alpha_rad"]
    + [f"X{i}" for i in range(4)] + [f"Y{i}" for i in range(4)] + [f"z{i}" for i in range(4)]
    + [f"u{i}" for i in range(4)] + [f"v{i}" for i in range(4)]
    + ["visible", "clearance_m", "occluded"]
    + ["n_obstacles", "d_av2_m", "barrier"]      # the clutter extension: obstacles within d+
    # feature estimation (occlusion accept/both): per point estimated or measured, the
    # estimate's age, the pixels the control law ran on and the true ones they are scored
    # against; the re-anchoring jump of a point seen again
    + [f"est{i}" for i in range(4)] + [f"age{i}_s" for i in range(4)]
    + [f"u_ctl{i}" for i in range(4)] + [f"v_ctl{i}" for i in range(4)]
    + [f"u_true{i}" for i in range(4)] + [f"v_true{i}" for i in range(4)]
    + ["reanchor_px"]
)


def _per_point(name: str, unit: str, meaning: str) -> dict[str, tuple[str, str]]:
    return {name.format(i=i): (unit, meaning.format(i=i)) for i in range(4)}


_CONTROLLERS = {"vs": "the visual servoing's output q̇_vs", "oa": "the occlusion avoidance's output q̇_oa",
                "ob": "the obstacle avoidance's output q̇_ob"}
_COMMAND = {"v": ("m/s", "v", "the base's forward speed"), "omega": ("rad/s", "ω", "the base's turn rate"),
            "varpi": ("rad/s", "ϖ", "the pan platform's rate relative to the base")}

# each column's unit and meaning (docs/reference/outputs.md is generated from them);
# "truth": measured by the simulator, empty without ground truth (the robot); a
# controller's output is empty while it has nothing to act on
TRACE_COLUMN_DOCS: dict[str, tuple[str, str]] = {
    "t": ("s", "the period's time from the start"),
    "x": ("m", "truth: M's x in the world"),
    "y": ("m", "truth: M's y in the world"),
    "theta": ("rad", "truth: the base's heading θ"),
    "theta_pl": ("rad", "truth: the pan direction θ_pl in the world"),
    "l": ("m", "the curvilinear abscissa from odometry"),
    **{f"{c}_{a}": (_COMMAND[a][0], f"{_CONTROLLERS[c]}, its {_COMMAND[a][1]}") for c in _CONTROLLERS for a in _COMMAND},
    **{a: (unit, f"the command sent: {sym}, {meaning}") for a, (unit, sym, meaning) in _COMMAND.items()},
    "mu_oa": ("", "μ_oa in [0, 1]: the occlusion avoidance's weight (eq. 18)"),
    "mu_ob": ("", "μ_ob in [0, 1]: the obstacle avoidance's weight (eq. 18)"),
    "occlu": ("0/1", "the supervisor's OCCLU flag"),
    "avoid": ("0/1", "the supervisor's AVOID flag"),
    "leave": ("0/1", "the supervisor's LEAVE flag"),
    "d_occ_px": ("px", "d_occ, the target to the occluder in the image (eq. 10); empty without an occluder"),
    "d_bord_px": ("px", "d_bord, the occluder's border to the image's side; empty without an occluder"),
    "d_av_m": ("m", "d_av, M to the closest obstacle; empty without one"),
    "alpha_rad": ("rad", "α, the obstacle avoidance's angle (eq. 14)"),
    **_per_point("X{i}", "", "point {i}'s normalized image abscissa X the controller read (the paper's axes)"),
    **_per_point("Y{i}", "", "point {i}'s normalized image ordinate Y the controller read"),
    **_per_point("z{i}", "m", "point {i}'s depth the controller read"),
    **_per_point("u{i}", "px", "point {i}'s detected u; empty: not detected"),
    **_per_point("v{i}", "px", "point {i}'s detected v"),
    "visible": ("points", "the target points measured (not estimated) this period"),
    "clearance_m": ("m", "truth: the robot's collision geometry to the nearest obstacle"),
    "occluded": ("points", "truth: the target points hidden by an obstacle"),
    "n_obstacles": ("obstacles", "the obstacles within d+ (the clutter extension)"),
    "d_av2_m": ("m", "the second-closest obstacle's d_av"),
    "barrier": ("0/1", "the clutter barrier changed v this period"),
    **_per_point("est{i}", "0/1", "point {i} estimated (1) or measured (0); empty under occlusion: avoid"),
    **_per_point("age{i}_s", "s", "since point {i} was last measured"),
    **_per_point("u_ctl{i}", "px", "the u of point {i} the control law ran on; empty unless a point was estimated"),
    **_per_point("v_ctl{i}", "px", "the v of point {i} the control law ran on"),
    **_per_point("u_true{i}", "px", "truth: point {i}'s u"),
    **_per_point("v_true{i}", "px", "truth: point {i}'s v"),
    "reanchor_px": ("px", "the largest estimate-to-measurement jump of a point seen again"),
}


def num(x) -> str:
    """A cell: empty for None or non-finite, else the value rounded to 1e-9."""
    if x is None:
        return ""
    x = float(x)
    return "" if not math.isfinite(x) else repr(round(x, 9))


def nums(values) -> list[str]:
    """``num`` of each of an array's (or a sequence's) values, as floats: one
    conversion for the lot (the run path formats a row each period)."""
    # v - v is 0 for a finite v, NaN for ±inf and NaN
    return [repr(round(v, 9)) if v - v == 0.0 else "" for v in np.asarray(values, float).ravel().tolist()]


def trace_row(t: float, l: float, inp, out, gt, px: np.ndarray, ctl_px: np.ndarray | None = None) -> list[str]:
    """The row of one period: time and odometry, controller input and output, the
    detected pixels, truth; ``ctl_px``: the pixels the control law ran on, when some
    were estimated."""
    def three(q):
        return [""] * 3 if q is None else nums(q)

    row = [num(t)]
    row += nums((gt.x, gt.y, gt.theta, gt.theta_pl)) if gt is not None else [""] * 4
    row += [num(l)]
    row += three(out.qdot_vs) + three(out.qdot_oa) + three(out.qdot_ob) + three(out.command)
    row += [num(out.mu_oa), num(out.mu_ob), str(int(out.occlu)), str(int(out.avoid)), str(int(out.leave)),
            num(out.d_occ_px), num(out.d_bord_px), num(out.d_av), num(out.alpha)]
    row += nums(inp.X) + nums(inp.Y) + nums(inp.z)
    row += nums(px.T)
    row += [str(out.visible)]
    row += [num(gt.clearance_m), str(gt.occluded)] if gt is not None else ["", ""]
    row += [str(out.n_obstacles), num(out.d_av2), str(int(out.barrier))]
    row += [str(int(e)) for e in out.estimated] if out.estimated is not None else [""] * 4
    row += nums(out.age_s) if out.age_s is not None else [""] * 4
    row += nums(ctl_px.T) if ctl_px is not None else [""] * 8
    row += nums(gt.pixels.T) if gt is not None else [""] * 8
    row += [num(out.reanchor_px)]
    return row


def _umask() -> int:
    """The process's umask, read without changing it (os.umask sets it, racing the
    threads a run has: CAN, Ray)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def open_temp(path: Path):
    """A temporary file beside ``path`` (fd, name), with the mode a plain ``open``
    would give ``path`` (0666 less the umask; mkstemp's own 0600 would make summary.json
    and trace.csv unreadable to the group where the plots are not)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.fchmod(fd, 0o666 & ~_umask())
    return fd, tmp


def atomic_write(path: Path, writer) -> None:
    """Write through a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = open_temp(path)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            writer(fh)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


class TraceWriter:
    """Streams rows to ``.trace.csv.*`` beside ``path``, flushed row by row (a crash
    leaves every finished period on disk); ``commit`` renames it to ``path``,
    ``discard`` removes it. The folder is created on the first row, not before."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.fh = None
        self.tmp = None
        self.rows = 0

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = open_temp(self.path)
        self.fh = os.fdopen(fd, "w", newline="")
        self.csv = csv.writer(self.fh)
        self.csv.writerow(TRACE_COLUMNS)

    def add(self, *period) -> None:
        """One period (``trace_row``'s arguments), written and flushed."""
        if self.fh is None:
            self._open()
        self.csv.writerow(trace_row(*period))
        self.fh.flush()
        self.rows += 1

    def commit(self) -> None:
        if self.fh is None:
            self._open()                 # a run without periods still gets its header
        self.fh.close()
        os.replace(self.tmp, self.path)
        self.fh = None

    def discard(self) -> None:
        if self.fh is not None:
            self.fh.close()
            os.unlink(self.tmp)
            self.fh = None


class TraceRows:
    """A trace kept in memory, formatted only when asked (``rows``): a campaign keeps
    the trace of the runs that fail, and most runs do not. It holds each period's
    objects, which nothing changes after the period (the loop replaces, never
    mutates, a ControlOutput; each observation brings new arrays)."""

    def __init__(self):
        self.periods: list[tuple] = []

    def add(self, *period) -> None:
        self.periods.append(period)

    def rows(self) -> list[list[str]]:
        return [trace_row(*p) for p in self.periods]

    def __len__(self) -> int:
        return len(self.periods)

    def discard(self) -> None:
        self.periods.clear()


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """trace.csv's columns as float arrays (empty cells: nan)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    out = {}
    for i, name in enumerate(header):
        out[name] = np.array([float(r[i]) if r[i] != "" else np.nan for r in body])
    return out
