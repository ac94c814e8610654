"""Scenario families: strict typed YAML naming a base scenario and the distributions
each drawn scenario takes its target, start, obstacles and sensor noise from.

Scenario *i* of a family is a pure function of (family, seed, i): its generator is
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(i,)))`` and the draws are
made in one fixed order, so the outcome does not depend on how many workers ran
the campaign, in which order, or on which backend. A family's ``impairments:`` block
(harness.campaign.impdraw) draws from a stream of its own, so it leaves those draws
as they are; ``extends: FAMILY`` takes another family's keys.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from harness import resources
from harness.campaign.dist import Dist, Value, draw
from harness.campaign.impdraw import ImpairmentsDraw, check_block, draw_block
from harness.config import ConfigError, from_dict, load_yaml, resolve_shipped, to_dict
from harness.control import ControlParams
from harness.scenario import (BoxCfg, CylinderCfg, Scenario, StartCfg, TargetCfg, check_scope, with_control,
                              load_scenario, resolve_scenario)
from harness.world import wrap

FAMILY_DIR = resources.path("configs/campaigns")


def _check(v: Value | None, key: str, lo: float = -math.inf, integer: bool = False, strict: bool = False) -> None:
    if v is None:
        return
    vals = v.values() if isinstance(v, Dist) else [v]
    for x in vals:
        if integer and x != int(x):
            raise ConfigError(None, key, f"must be a whole number, got {x}")
        if x < lo or (strict and x == lo):
            raise ConfigError(None, key, f"must be {'>' if strict else '>='} {lo}, got {x}")


@dataclass(frozen=True)
class TargetDraw:
    """The target board."""

    x: Value                            # m: its centre in the world
    y: Value                            # m
    z: Value | None = None              # m; null: the base scenario's
    size: Value | None = None           # m: its side; null: the base scenario's
    yaw_offset: Value = 0.0             # rad: its normal against the direction from the target to the start
    yaw: Value | None = None            # rad: its normal in the world (a board on a wall); null: yaw_offset's

    def validate(self) -> None:
        _check(self.size, "size", 0.0, strict=True)


@dataclass(frozen=True)
class StartDraw:
    """The robot's start: the pan angle θ_pl − θ is ``pan_offset − heading_offset``."""

    x: Value = 0.0                      # m: M in the world
    y: Value = 0.0                      # m
    heading_offset: Value = 0.0         # rad: θ minus the bearing of the target from M
    pan_offset: Value = 0.0             # rad: θ_pl minus that bearing


@dataclass(frozen=True)
class ObstaclesDraw:
    """A group of cylinders, or of boxes (``shape: box``); the groups are drawn in
    order. An obstacle that cannot be placed within ``gap_min`` and ``gap_max`` of the
    others drawn (a box by its circumscribed circle) in ``tries`` draws rejects the
    scenario. The draws replace the base scenario's cylinders; its boxes (a room's
    walls) are kept, and left to the scope check."""

    count: Value = 0                    # obstacles in the group (whole numbers)
    shape: Literal["cylinder", "box"] = "cylinder"  # upright cylinders (radius) or boxes (size_x, size_y, yaw)
    placement: Literal["segment", "absolute"] = "segment"   # along the start→target segment, or at (x, y)
    along: Value = 0.5                  # segment: the fraction of the segment from the start
    lateral: Value = 0.0                # m, segment: to the segment's left
    x: Value | None = None              # m, absolute: in the world (required there)
    y: Value | None = None              # m, absolute: in the world (required there)
    radius: Value = 0.25                # m: a cylinder's
    size_x: Value = 0.6                 # m: a box's side along its own x axis
    size_y: Value = 0.4                 # m: and across it
    yaw: Value = 0.0                    # rad: a box's x axis against the start→target direction
    height: Value = 1.5                 # m: a low one blocks the base, not the view
    gap_min: float = 0.0                # m, surface to surface: every other obstacle at least this far
    gap_max: float | None = None        # m: the nearest other obstacle at most this far; null: no bound
    tries: int = 50                     # draws of a cylinder's place before the scenario is rejected

    def validate(self) -> None:
        _check(self.count, "count", 0, integer=True)
        _check(self.radius, "radius", 0.0, strict=True)
        _check(self.size_x, "size_x", 0.0, strict=True)
        _check(self.size_y, "size_y", 0.0, strict=True)
        _check(self.height, "height", 0.0, strict=True)
        if self.placement == "absolute" and (self.x is None or self.y is None):
            raise ConfigError(None, "x" if self.x is None else "y", "required with placement: absolute")
        if self.gap_max is not None and self.gap_max < self.gap_min:
            raise ConfigError(None, "gap_max", f"must be >= gap_min = {self.gap_min}")
        if self.tries < 1:
            raise ConfigError(None, "tries", "must be >= 1")


@dataclass(frozen=True)
class NoiseDraw:
    """Sensor noise."""

    pixel_noise_px: Value | None = None     # px: geometric sensors' pixel noise; null: the base scenario's
    sonar_noise_m: Value | None = None      # m: the sonar's range noise; null: the base scenario's

    def validate(self) -> None:
        _check(self.pixel_noise_px, "pixel_noise_px", 0.0)
        _check(self.sonar_noise_m, "sonar_noise_m", 0.0)


@dataclass(frozen=True)
class SonarDraw:
    """The ultrasonic ring's keys (a scenario's ``sensors.sonar``), each drawn or set;
    null: the base scenario's. Drawn from a stream of its own, so the layouts stay
    those drawn without it."""

    model: Literal["ring", "exact"] | None = None   # ring or exact; null: the base scenario's
    cutoff_deg: Value | None = None     # °: the specular cut-off
    beam_deg: Value | None = None       # °: the cone's horizontal opening
    noise_per_m: Value | None = None    # m/m: the range noise's growth with range
    fire_interval_s: Value | None = None    # s between two groups' firings
    groups: Value | None = None         # firing groups (whole)
    dropout: Value | None = None        # probability of no echo
    crosstalk: Value | None = None      # probability of a spurious short echo
    multipath: Value | None = None      # probability of a spurious long echo

    DRAWN = ("cutoff_deg", "beam_deg", "noise_per_m", "fire_interval_s", "groups", "dropout", "crosstalk",
             "multipath")

    def validate(self) -> None:
        for k in self.DRAWN:
            _check(getattr(self, k), k, 0.0, integer=k == "groups")

    def apply(self, sonar, rng: np.random.Generator):
        """``sonar`` (a SonarCfg) with this block's keys drawn into it."""
        vals = {k: draw(rng, getattr(self, k), k == "groups") for k in self.DRAWN if getattr(self, k) is not None}
        if self.model is not None:
            vals["model"] = self.model
        return replace(sonar, **vals)


@dataclass(frozen=True)
class Family:
    """A family file. ``extends: FAMILY`` (a family file relative to this one, or a
    shipped name) takes that family's keys, this file's replacing them whole; its
    relative ``base`` still names the same scenario."""

    name: str                                   # names the campaign's folder and its scenarios
    base: str                                   # scenario file (relative to this file) or shipped name
    target: TargetDraw                          # the target's draws
    description: str = ""                       # what the family is for (not part of its digest)
    start: StartDraw = field(default_factory=StartDraw)     # the start's draws
    obstacles: list[ObstaclesDraw] = field(default_factory=list)   # groups, drawn in order
    noise: NoiseDraw = field(default_factory=NoiseDraw)     # the sensors' noise draws
    sonar: SonarDraw = field(default_factory=SonarDraw)     # the ring's keys, drawn or set
    duration: float | None = None               # s; the base scenario's when left out
    impairments: ImpairmentsDraw | None = None  # the robot's imperfections, drawn (harness.campaign.impdraw)
    control: dict[str, Any] = field(default_factory=dict)  # controller.yaml keys for every scenario (as --control)
    path: str = field(default="<memory>", compare=False)

    def validate(self) -> None:
        if not self.name or any(c in self.name for c in "/\\") or self.name in (".", ".."):
            raise ConfigError(None, "name", f"must be a plain folder name, got {self.name!r}")
        if self.duration is not None and self.duration <= 0:
            raise ConfigError(None, "duration", "must be > 0")


@dataclass(frozen=True)
class Drawn:
    """Scenario ``index`` of a family: the scenario, or why the scope check (or the
    obstacle placement) rejected it."""

    index: int
    scenario: Scenario | None
    rejected: str | None = None


def load_family(path: str | Path) -> tuple[Family, Scenario]:
    """The family and its base scenario (loaded without its scope check: only the
    drawn scenarios are checked)."""
    fam, base, _ = _load(Path(path), ())
    return fam, base


def _load(path: Path, chain: tuple[Path, ...]) -> tuple[Family, Scenario, dict]:
    """The family, its base and its keys as a mapping (its ``extends:`` resolved)."""
    data = load_yaml(path)
    if isinstance(data, dict) and "path" in data:
        raise ConfigError(path, "path", "unknown key")
    if isinstance(data, dict) and "extends" in data:
        data = _extend(path, data, chain)
    if isinstance(data, dict) and isinstance(data.get("impairments"), str):
        data = {**data, "impairments": _included(path, data["impairments"])}
    fam = replace(from_dict(Family, data, path, ""), path=str(path))
    base_path = Path(fam.base)
    if not base_path.is_absolute() and (path.parent / base_path).exists():
        base_path = path.parent / base_path
    else:
        base_path = resolve_scenario(fam.base)
    try:
        base = load_scenario(base_path, check=False)
    except ConfigError as exc:
        raise ConfigError(path, "base", f"{exc}") from None
    if fam.impairments is not None:
        check_block(fam.impairments, base.impairments, base.Ts, path)
    _check_sonar(fam.sonar, base.sensors.sonar, path)
    if fam.sonar.model is not None:     # every draw's model: what a campaign's --control is checked on
        base = replace(base, sensors=replace(base.sensors, sonar=replace(base.sensors.sonar, model=fam.sonar.model)))
    if fam.control:
        base = with_control(base, fam.control, path, "control.")
    return fam, base, data


def _check_sonar(block: SonarDraw, sonar, path: Path) -> None:
    """Each value the block can draw, in the base scenario's ring, checked as the
    scenario's ``sensors.sonar`` is."""
    for k in block.DRAWN:
        v = getattr(block, k)
        for x in (v.values() if isinstance(v, Dist) else [] if v is None else [v]):
            try:
                replace(sonar, **{k: int(x) if k == "groups" else float(x)}).validate()
            except ConfigError as exc:
                raise ConfigError(path, f"sonar.{k}", f"{x}: {exc.reason}") from None


def _included(path: Path, name: str) -> dict:
    """``impairments: FILE``: the block from a file of its own (relative to the family's),
    so that families sharing one robot share one block."""
    inc = (path.parent / name).resolve()
    block = load_yaml(inc)
    if not isinstance(block, dict):
        raise ConfigError(inc, "", f"must be a mapping (the impairments block of {path}), got {type(block).__name__}")
    return block


def _extend(path: Path, data: dict, chain: tuple[Path, ...]) -> dict:
    """``extends: FAMILY``: that family's keys (it must load by itself), with this
    file's keys replacing them whole; its relative ``base`` stays the same file."""
    data = dict(data)
    name = data.pop("extends")
    if not isinstance(name, str):
        raise ConfigError(path, "extends", f"must be a family file or shipped name, got {name!r}")
    parent = path.parent / name
    if not parent.is_file():
        try:
            parent = resolve_family(name)
        except ConfigError as exc:
            raise ConfigError(path, "extends", exc.reason) from None
    if not parent.is_file():
        raise ConfigError(path, "extends", f"no such family file: {name}")
    if parent.resolve() in chain + (path.resolve(),):
        raise ConfigError(path, "extends", f"{name}: a family cannot extend itself (through {parent})")
    _, _, keys = _load(parent, chain + (path.resolve(),))
    base = keys.get("base")
    if isinstance(base, str) and not Path(base).is_absolute() and (parent.parent / base).exists():
        keys = {**keys, "base": os.path.relpath(parent.parent / base, path.parent)}
    return {**keys, **data}


def resolve_family(name: str) -> Path:
    """A path, or a shipped family's name (``isolated`` → configs/campaigns/isolated.yaml)."""
    return resolve_shipped(name, FAMILY_DIR, "family")


def family_digest(fam: Family, base: Scenario) -> str:
    """What the drawn scenarios depend on: the family's keys and its base scenario's,
    less the backend (``driver``, ``sensors.mode``: campaigns of one family on two
    backends run the same scenarios) and less where the files lie: the URDF counts by
    its contents, so two checkouts of the same files give the same digest."""
    urdf = base.robot.urdf
    if urdf:
        urdf = hashlib.sha256(Path(urdf).read_bytes()).hexdigest()
    base = replace(base, path="", driver="", sensors=replace(base.sensors, mode=None),
                   robot=replace(base.robot, urdf=urdf))
    doc, fam_doc = to_dict(base), to_dict(replace(fam, path="", description=""))
    # a family of the ideal robot has no impairments key in its digest: the block's
    # schema does not change it, nor the campaign folders that record it
    for d in (doc, fam_doc):
        if d.get("impairments", 0) is None:
            del d["impairments"]
    if not fam_doc.get("control", 0):
        fam_doc.pop("control", None)        # nor does a family without controller keys change its digest
    defaults = {f.name: f.default for f in fields(ControlParams)}
    for k in ("dead_time_s", "motor_deadband", "pan_backlash", "vs_damping", "desired_features"):
        if doc["control"].get(k, defaults[k]) == defaults[k]:     # nor a controller without the compensations
            doc["control"].pop(k, None)
    blob = json.dumps([fam_doc, doc], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _bearing(frm, to) -> float:
    return math.atan2(to[1] - frm[1], to[0] - frm[0])


def _gap(c: CylinderCfg, others: list[CylinderCfg]) -> float:
    return min((math.hypot(c.x - o.x, c.y - o.y) - c.radius - o.radius for o in others), default=math.inf)


def _obstacles(rng, groups: list[ObstaclesDraw], start, target) -> tuple[list, list, str | None]:
    """(cylinders, boxes, why not): the groups' obstacles, drawn in order."""
    seg = np.subtract(target, start)
    length = float(np.hypot(*seg))
    ux, uy = (float(u) for u in seg / length)
    heading = math.atan2(uy, ux)
    placed: list[tuple[float, float, float]] = []      # every drawn obstacle's circle (x, y, reach)
    cylinders: list[CylinderCfg] = []
    boxes: list[BoxCfg] = []
    for spec in groups:
        for _ in range(draw(rng, spec.count, integer=True)):
            k = len(placed)
            for _ in range(spec.tries):
                if spec.shape == "box":
                    sx, sy, yaw = draw(rng, spec.size_x), draw(rng, spec.size_y), draw(rng, spec.yaw)
                    reach = 0.5 * math.hypot(sx, sy)
                else:
                    reach = draw(rng, spec.radius)
                h = draw(rng, spec.height)
                if spec.placement == "segment":
                    s, lat = draw(rng, spec.along) * length, draw(rng, spec.lateral)
                    x, y = start[0] + s * ux - lat * uy, start[1] + s * uy + lat * ux
                else:
                    x, y = draw(rng, spec.x), draw(rng, spec.y)
                gaps = [math.hypot(x - ox, y - oy) - reach - orr for ox, oy, orr in placed]
                if all(g >= spec.gap_min for g in gaps) and (spec.gap_max is None or not placed
                                                            or min(gaps) <= spec.gap_max):
                    placed.append((float(x), float(y), reach))
                    if spec.shape == "box":
                        boxes.append(BoxCfg(float(x), float(y), wrap(heading + yaw), sx, sy, h))
                    else:
                        cylinders.append(CylinderCfg(float(x), float(y), reach, h))
                    break
            else:
                return [], [], (f"obstacles[{k}]: no placement in {spec.tries} draws keeps gap_min = {spec.gap_min} m"
                                + (f" and gap_max = {spec.gap_max} m" if spec.gap_max is not None else ""))
    return cylinders, boxes, None


def draw_scenario(fam: Family, base: Scenario, seed: int, index: int, source=None) -> Drawn:
    """Scenario ``index`` of ``fam`` under campaign ``seed`` (see the module's doc).
    ``source``: every draw (layout, ring, impairments) from it instead, a generator's
    ``uniform``/``integers`` answered from chosen numbers (harness.falsify)."""
    rng = source or np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    t = fam.target
    tx, ty = draw(rng, t.x), draw(rng, t.y)
    tz = draw(rng, t.z) if t.z is not None else base.target.position[2]
    size = draw(rng, t.size) if t.size is not None else base.target.size
    s = fam.start
    sx, sy = draw(rng, s.x), draw(rng, s.y)
    bearing = _bearing((sx, sy), (tx, ty))
    theta = bearing + draw(rng, s.heading_offset)
    theta_pl = bearing + draw(rng, s.pan_offset)
    yaw = _bearing((tx, ty), (sx, sy)) + draw(rng, t.yaw_offset)
    if t.yaw is not None:
        yaw = draw(rng, t.yaw)
    obstacles, boxes, why = _obstacles(rng, fam.obstacles, (sx, sy), (tx, ty))
    sensors = base.sensors
    if fam.noise.pixel_noise_px is not None:
        sensors = replace(sensors, pixel_noise_px=draw(rng, fam.noise.pixel_noise_px))
    if fam.noise.sonar_noise_m is not None:
        sensors = replace(sensors, sonar=replace(sensors.sonar, noise_m=draw(rng, fam.noise.sonar_noise_m)))
    sc_seed = int(rng.integers(2 ** 31))
    if fam.sonar != SonarDraw():                # a stream of its own, as the impairments' (spawn key 1)
        sonar_rng = source or np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, 2)))
        sensors = replace(sensors, sonar=fam.sonar.apply(sensors.sonar, sonar_rng))
        try:                                    # the draws together (dropout + crosstalk + multipath < 1)
            sensors.sonar.validate()
        except ConfigError as exc:
            why = why or f"sonar.{exc.key}: {exc.reason}"
    imp = base.impairments
    if fam.impairments is not None:             # a stream of its own: the layouts stay those drawn without it
        imp = draw_block(fam.impairments, imp, base.Ts, seed, index, fam.path, source)
    sc = replace(base, impairments=imp, name=f"{fam.name}-s{seed}-{index:05d}", seed=sc_seed,
                 duration=fam.duration if fam.duration is not None else base.duration,
                 target=TargetCfg((tx, ty, tz), wrap(yaw), size),
                 start=StartCfg(sx, sy, wrap(theta), wrap(theta_pl - theta)),
                 obstacles=obstacles, boxes=list(base.boxes) + boxes, sensors=sensors,
                 path=f"<{fam.name} seed {seed} #{index}>")
    if why is not None:
        return Drawn(index, None, why)
    try:
        check_scope(sc)
    except ConfigError as exc:
        return Drawn(index, None, f"{exc.key}: {exc.reason}")
    return Drawn(index, sc)


def nearest_spacing(sc: Scenario) -> float:
    """The smallest surface-to-surface gap between two obstacles (inf with fewer than two)."""
    cyl = sc.obstacles
    return min((_gap(c, cyl[:i] + cyl[i + 1:]) for i, c in enumerate(cyl)), default=math.inf)
