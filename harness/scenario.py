"""Scenario files: typed, strict, validated before any run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from harness import board, resources, world
from harness.config import ConfigError, from_dict, load_yaml, resolve_shipped, to_dict
from harness.control import ControlParams, Intrinsics, Limits, ParameterError, RobotGeometry
from harness.impairments import Impairments
from harness.sonar_ring import Beam, Circle, box_faces
from harness.urdf import load_robot_description
from harness.urdf import robot_footprint
from harness.control.laws import occlusion_geometry
from harness.control import Occluder

# The root of the shipped files (configs/, urdf/): the checkout, or harness/shipped in
# an installed wheel. Relative file names in a campaign's documents are relative to it.
REPO = resources.ROOT
SCENARIO_DIR = resources.path("configs/scenarios")


# the target board's mount, as drivers/pybullet builds it: a slab BOARD_SLAB thick
# behind the board's face, on a post of POST_RADIUS whose axis is POST_SETBACK behind it
BOARD_SLAB = 0.02
POST_RADIUS = 0.025
POST_SETBACK = 0.05

EDGE_RADIUS = 0.001     # m: a box's vertical edge, as the ring hears it (a line that diffracts)


def _box_echoes(cx, cy, size_x, size_y, yaw, height, bottom=0.0) -> list:
    """A box's faces and its vertical edges, as the ring hears them (``Scenario.sonar_obstacles``)."""
    faces = box_faces(cx, cy, size_x, size_y, yaw, height, bottom)
    return faces + [Circle(f.x0, f.y0, EDGE_RADIUS, height, bottom) for f in faces]


GEOMETRY_KEYS = ("Dx", "a", "b", "camera_height", "body_radius", "wheel_radius", "wheel_separation")


@dataclass(frozen=True)
class RobotCfg:
    """Robot limits and geometry. With ``urdf`` the geometry comes from that file (the
    single source of truth): a geometry key may then be left out, and one that is
    stated must agree with the URDF."""

    limits: Limits                      # the sent command's bounds
    urdf: str | None = None             # the robot's URDF, relative to this file: the geometry's source
    Dx: float | None = None             # m: the pan axis P ahead of M, the wheel axis' middle (eq. 2); null: the URDF's
    a: float | None = None              # m: the camera C ahead of P along the pan direction (eq. 2); null: the URDF's
    b: float | None = None              # m: C to the left of P, across the pan direction (eq. 2); null: the URDF's
    camera_height: float | None = None  # m: the optical centre above the floor; null: the URDF's
    body_radius: float | None = None    # m: the body's radius; null: the URDF's
    wheel_radius: float | None = None   # m; null: the URDF's
    wheel_separation: float | None = None   # m: between the wheels' contact points; null: the URDF's

    def validate(self) -> None:
        if self.urdf is None:
            missing = [k for k in GEOMETRY_KEYS if getattr(self, k) is None]
            if missing:
                raise ConfigError(None, missing[0], "required when no urdf is given")
            self.check_geometry()

    def check_geometry(self) -> None:
        """The geometry keys (from this file, or from the URDF when it names one)."""
        for n in ("camera_height", "body_radius", "wheel_radius", "wheel_separation"):
            if getattr(self, n) <= 0:
                raise ConfigError(None, n, "must be > 0")
        try:
            RobotGeometry(self.Dx, self.a, self.b)
        except ParameterError as e:
            raise ConfigError(None, e.name, e.reason) from None


@dataclass(frozen=True)
class TargetCfg:
    """The target board: a square of four points, each at the centre of an ArUco marker."""

    position: tuple[float, float, float]    # m: the board's centre in the world
    yaw: float                              # rad: the direction the board faces
    size: float                             # m: the square's side

    def validate(self) -> None:
        if self.size <= 0:
            raise ConfigError(None, "size", "must be > 0")


@dataclass(frozen=True)
class DesiredCfg:
    """Desired camera pose: ``distance`` in front of the target centre along its
    normal, shifted by ``lateral`` to the viewer's left, facing the target."""

    distance: float         # m: from the target's centre along its normal
    lateral: float = 0.0    # m: to the viewer's left

    def validate(self) -> None:
        if self.distance <= 0:
            raise ConfigError(None, "distance", "must be > 0")


@dataclass(frozen=True)
class StartCfg:
    """The robot's pose at the start."""

    x: float                # m: M in the world
    y: float                # m
    theta: float            # rad: the base's heading θ
    pan: float = 0.0        # rad: the pan angle θ_pl − θ


@dataclass(frozen=True)
class CylinderCfg:
    """An obstacle: an upright cylinder on the floor."""

    x: float                # m: its axis in the world
    y: float                # m
    radius: float           # m
    height: float           # m: a low one blocks the base, not the view

    def validate(self) -> None:
        if self.radius <= 0:
            raise ConfigError(None, "radius", "must be > 0")
        if self.height <= 0:
            raise ConfigError(None, "height", "must be > 0")


SPEED_OF_SOUND = 343.0      # m/s in air at 20 °C


@dataclass(frozen=True)
class BoxCfg:
    """An obstacle: an upright box on the floor (a wall is a thin one)."""

    x: float                # m: its centre in the world, on the floor
    y: float                # m
    yaw: float              # rad: the direction of the box's own x axis
    size_x: float           # m: along its own x axis
    size_y: float           # m: across it
    height: float           # m: a low one blocks the base, not the view

    def validate(self) -> None:
        for k in ("size_x", "size_y", "height"):
            if getattr(self, k) <= 0:
                raise ConfigError(None, k, "must be > 0")


@dataclass(frozen=True)
class SonarCfg:
    """The ultrasonic ring as a Polaroid-class ring behaves (harness.sonar_ring): each
    sensor echoes the nearest surface inside its cone of ``beam_deg`` ×
    ``beam_vertical_deg`` that faces it within ``cutoff_deg``; the sensors fire in
    ``groups`` in turn, each reading stamped with its firing time; range noise grows
    with the range; dropouts, crosstalk and multipath are drawn per reading (seeded).
    ``model: exact`` has no ring: the simulator hands the controller each obstacle's
    exact model (the paper's idealised mission, the control tests)."""

    model: Literal["ring", "exact"] = "ring"    # ring: echoes through the sonar fit and tracker; exact: no sonar
    range_min: float = 0.15         # m: the blanking range, nearer gives no echo (Polaroid 6500 ranging module: 6 in)
    range_max: float = 3.0          # m: farther gives no echo
    beam_deg: float = 25.0          # °: the cone's horizontal opening
    beam_vertical_deg: float = 8.0  # °: its vertical opening (a lower obstacle is heard only inside it)
    cutoff_deg: float = 22.5        # °: a surface seen farther off its normal gives no echo (Webots' sonar model)
    noise_m: float = 0.01           # m: the range noise's standard deviation at zero range (seeded)
    noise_per_m: float = 0.01       # m/m: and its growth with range (Polaroid 6500: ±1 % of the reading)
    groups: int = 4                 # firing groups: sensor k fires in group k mod groups (90° apart for 16)
    fire_interval_s: float = 0.0375     # s between two groups' firings (4 × 37.5 ms: the whole ring each 0.15 s)
    dropout: float = 0.0            # probability a reading gives no echo (no data sheet rate: campaigns draw it)
    crosstalk: float = 0.0          # probability of a spurious short echo, uniform below the true one
    multipath: float = 0.0          # probability of a spurious long echo, uniform beyond the true one

    def validate(self) -> None:
        if not 0 < self.range_min < self.range_max:
            raise ConfigError(None, "range_min", "must satisfy 0 < range_min < range_max")
        if not 0 < self.beam_deg < 180:
            raise ConfigError(None, "beam_deg", "must be in (0, 180)")
        if not 0 <= self.beam_vertical_deg < 90:
            raise ConfigError(None, "beam_vertical_deg", "must be in [0, 90)")
        if not 0 < self.cutoff_deg <= 90:
            raise ConfigError(None, "cutoff_deg", "must be in (0, 90]")
        for k in ("noise_m", "noise_per_m"):
            if getattr(self, k) < 0:
                raise ConfigError(None, k, "must be >= 0")
        if self.groups < 1:
            raise ConfigError(None, "groups", "must be >= 1")
        round_trip = 2.0 * self.range_max / SPEED_OF_SOUND
        if self.fire_interval_s < round_trip:
            raise ConfigError(None, "fire_interval_s", f"{self.fire_interval_s} s is shorter than an echo's round "
                              f"trip at range_max ({round_trip * 1e3:.1f} ms at {SPEED_OF_SOUND:.0f} m/s): the next "
                              "group would fire before the last echo returns")
        for k in ("dropout", "crosstalk", "multipath"):
            if not 0 <= getattr(self, k) < 1:
                raise ConfigError(None, k, "must be a probability in [0, 1)")
        if self.dropout + self.crosstalk + self.multipath >= 1:
            raise ConfigError(None, "dropout", "dropout + crosstalk + multipath must be < 1")

    @property
    def beam(self):
        """The ring's cone (harness.sonar_ring.Beam)."""
        return Beam(math.radians(self.beam_deg) / 2, math.radians(self.cutoff_deg),
                    math.radians(self.beam_vertical_deg) / 2, self.range_min, self.range_max)


@dataclass(frozen=True)
class SensorsCfg:
    """``mode``: ``geometric`` (exact features and obstacle model from the simulator
    state) or ``rendered`` (camera image + depth, ultrasonic ring, and the detectors of
    harness.perception). Left out, each backend takes its default (kinematic:
    geometric, the only mode it has; pybullet: rendered)."""

    mode: Literal["geometric", "rendered"] | None = None    # null: the backend's default
    pixel_noise_px: float = 0.0     # px: geometric sensors' Gaussian pixel noise (seeded)
    sonar: SonarCfg = field(default_factory=SonarCfg)   # the simulated ultrasonic ring

    def validate(self) -> None:
        if self.pixel_noise_px < 0:
            raise ConfigError(None, "pixel_noise_px", "must be >= 0")


MAX_DURATION_S = 86400.0       # a mission of a day; longer is a typo (1.0e+308 would overflow the step count)
MAX_PERIODS = 1e7


def _check_name(name: str) -> None:
    """A scenario's name is a folder under results/: a plain, non-empty name."""
    if not name or name in (".", "..") or not all(c.isalnum() or c in "._-" for c in name):
        raise ConfigError(None, "name", f"must be a plain name of letters, digits, '.', '_' and '-' (it names the "
                          f"results folder), got {name!r}")


@dataclass(frozen=True)
class Scenario:
    """A mission: the robot, its controller, the world it runs in and when it has succeeded."""

    name: str               # names the results folder: letters, digits, '.', '_' and '-'
    seed: int               # every random draw of the run comes from it
    driver: str             # the backend (kinematic, pybullet, hil, robot, or module:Class)
    Ts: float               # s: the sampling period (the paper's 0.15)
    duration: float         # s of simulated time at most
    robot: RobotCfg | str   # the robot, or a file holding it (relative to this one: ../robot.yaml)
    control: ControlParams | str    # the controller, or a file holding it (../controller.yaml)
    camera: Intrinsics      # the camera's intrinsics
    target: TargetCfg       # the target board
    desired: DesiredCfg     # the desired camera pose: s* and z* follow from it
    start: StartCfg         # the robot's pose at the start
    obstacles: list[CylinderCfg] = field(default_factory=list)     # the cylinders on the floor
    boxes: list[BoxCfg] = field(default_factory=list)               # the boxes and walls on the floor
    sensors: SensorsCfg = field(default_factory=SensorsCfg)         # simulated sensors
    success_px: float = 1.5     # px: success: the feature error of the last second's mean points within it
    converged_px: float = 0.25  # px: the run ends once the error is below it and the mission settled (μ = 0)
    impairments: Impairments | None = None      # the robot's imperfections (harness.impairments); null: ideal
    path: str = field(default="<memory>", compare=False)

    def validate(self) -> None:
        _check_name(self.name)
        if self.seed < 0:
            raise ConfigError(None, "seed", f"must be >= 0 (numpy seeds are non-negative), got {self.seed}")
        if self.Ts <= 0:
            raise ConfigError(None, "Ts", "sampling period must be > 0")
        if self.duration < self.Ts:
            raise ConfigError(None, "duration", f"must be at least one period Ts = {self.Ts}")
        if self.duration > MAX_DURATION_S or self.duration / self.Ts > MAX_PERIODS:
            raise ConfigError(None, "duration", f"must be at most {MAX_DURATION_S:.0f} s (a day) and "
                              f"{MAX_PERIODS:.0e} periods, got {self.duration} s at Ts = {self.Ts}")
        if self.success_px <= 0:
            raise ConfigError(None, "success_px", "must be > 0")
        if not 0 < self.converged_px <= self.success_px:
            raise ConfigError(None, "converged_px", "must be in (0, success_px]")
        if self.impairments is not None:
            self.impairments.check_period(self.Ts)

    # -- derived objects ----------------------------------------------------------
    @property
    def geometry(self) -> RobotGeometry:
        return RobotGeometry(self.robot.Dx, self.robot.a, self.robot.b, self.robot.wheel_radius,
                             self.robot.wheel_separation)

    @property
    def cylinders(self) -> list[world.Cylinder]:
        return [world.Cylinder(o.x, o.y, o.radius, o.height) for o in self.obstacles]

    @property
    def board_side(self) -> float:
        """m: the board's side (its markers' square ``target.size`` with the margins
        of harness.board's layout)."""
        return board.layout(board.TEXTURE).board_side * self.target.size

    @property
    def post(self) -> world.Cylinder | None:
        """The post the board stands on (none when the board rests on the floor)."""
        t = self.target
        height = t.position[2] - self.board_side / 2
        if height <= 0:
            return None
        return world.Cylinder(t.position[0] - POST_SETBACK * math.cos(t.yaw),
                              t.position[1] - POST_SETBACK * math.sin(t.yaw), POST_RADIUS, height)

    @property
    def sonar_obstacles(self) -> tuple:
        """What the ultrasonic ring can hear (harness.sonar_ring): the cylinders, the
        boxes, the target board (a 2 cm slab whose lower edge is ``board_side``/2 below
        its centre) and its post. A box is its four faces, which echo specularly, and
        its four vertical edges, which diffract sound back from every direction
        (Leonard and Durrant-Whyte, Directed Sonar Sensing for Mobile Robot Navigation,
        1992: planes and edges are the sonar's targets): each edge a circle of
        ``EDGE_RADIUS``."""
        out = [Circle(c.x, c.y, c.radius, c.height) for c in self.cylinders]
        for b in self.boxes:
            out += _box_echoes(b.x, b.y, b.size_x, b.size_y, b.yaw, b.height)
        if self.post is not None:
            out.append(Circle(self.post.x, self.post.y, self.post.radius, self.post.height))
        t, side = self.target, self.board_side
        n = (math.cos(t.yaw), math.sin(t.yaw))
        out += _box_echoes(t.position[0] - BOARD_SLAB / 2 * n[0], t.position[1] - BOARD_SLAB / 2 * n[1], BOARD_SLAB,
                           side, t.yaw, t.position[2] + side / 2, t.position[2] - side / 2)
        return tuple(out)

    @property
    def boxes_world(self) -> list[world.Box]:
        """The boxes as ``harness.world`` measures them (``cylinders``' counterpart)."""
        return [world.Box(b.x, b.y, b.yaw, b.size_x, b.size_y, b.height) for b in self.boxes]

    @property
    def n_steps(self) -> int:
        """The periods a run of ``duration`` holds: t = 0, Ts, …, up to ``duration``
        (the float division's rounding forgiven)."""
        return int(math.floor(self.duration / self.Ts + 1e-9)) + 1

    @property
    def points(self) -> np.ndarray:
        return world.target_points(self.target.position, self.target.yaw, self.target.size)

    def start_state(self) -> world.RobotState:
        return world.RobotState(self.start.x, self.start.y, self.start.theta, self.start.pan, 0.0)

    def desired_camera(self):
        """(C*, R*) of the desired camera pose."""
        t = self.target
        n, left = world.board_axes(t.yaw)
        C = np.array(t.position, float) + self.desired.distance * n + self.desired.lateral * left
        C[2] = self.robot.camera_height
        return C, world.camera_rotation(t.yaw + math.pi)     # looking back at the board

    def s_star(self):
        """Desired features (X*, Y*) and depths z* from the desired camera pose."""
        C, R = self.desired_camera()
        return world.project(self.points, C, R)


def _include(value, cls, scenario_path: Path, key: str):
    if not isinstance(value, str):
        return value
    inc = (scenario_path.parent / value).resolve()
    return from_dict(cls, load_yaml(inc), inc, "")


def _with_urdf(robot: RobotCfg, base: Path, where: Path, key: str) -> RobotCfg:
    """Fill the geometry from the URDF; a stated value that disagrees is an error."""
    if robot.urdf is None:
        return robot
    urdf = (base.parent / robot.urdf).resolve()
    if not urdf.is_file():
        raise ConfigError(where, f"{key}urdf", f"URDF file not found: {urdf}")
    desc = load_robot_description(urdf)
    vals = {}
    for k in GEOMETRY_KEYS:
        truth = float(getattr(desc, k))
        stated = getattr(robot, k)
        if stated is not None and abs(stated - truth) > 1e-6:
            raise ConfigError(where, f"{key}{k}", f"states {stated} but the URDF {urdf.name} gives {truth:.6g} "
                              "(the URDF is the single source of truth: drop the key or fix one of them)")
        vals[k] = truth
    out = replace(robot, urdf=str(urdf), **vals)
    try:
        out.check_geometry()
    except ConfigError as exc:
        raise ConfigError(urdf, exc.key, exc.reason) from None
    return out


def load_scenario(path: str | Path, check: bool = True) -> Scenario:
    """Load a scenario; ``robot`` and ``control`` may name files relative to it."""
    path = Path(path)
    return scenario_from_dict(load_yaml(path), path, check)


def scenario_to_dict(sc: Scenario) -> dict:
    """A standalone scenario document (what ``load_scenario`` reads back to the same
    scenario): robot limits, geometry and gains inline, the URDF by absolute path."""
    d = to_dict(sc)
    d.pop("path")
    if d["impairments"] is None:
        del d["impairments"]        # the ideal robot's document holds no impairments key, as its file does
    if not d["boxes"]:
        del d["boxes"]              # nor a world of cylinders a boxes key
    return d


def scenario_from_dict(data, path: Path, check: bool = True) -> Scenario:
    """A scenario from its document; ``path`` names it in errors and anchors its
    relative file names."""
    path = Path(path)
    if isinstance(data, dict) and "path" in data:
        raise ConfigError(path, "path", "unknown key")
    sc = from_dict(Scenario, data, path, "")
    if isinstance(sc.robot, str):
        inc = (path.parent / sc.robot).resolve()
        robot = _with_urdf(from_dict(RobotCfg, load_yaml(inc), inc, ""), inc, inc, "")
    else:
        robot = _with_urdf(sc.robot, path, path, "robot.")
    where, prefix = (path, "control.") if not isinstance(data.get("control"), str) else \
        ((path.parent / data["control"]).resolve(), "")
    sc = replace(sc, robot=robot, control=_include(sc.control, ControlParams, path, "control"), path=str(path))
    check_period(sc.control, sc.Ts, where, prefix)
    _check_d_minus(sc, where, f"{prefix}d_minus")
    _check_occluders(sc, where, prefix)
    if check:
        check_scope(sc)
    return sc


def check_period(control: ControlParams, Ts: float, where, prefix: str = "") -> None:
    """The controller.yaml keys that depend on the scenario's period (in ``where``,
    under ``prefix``)."""
    try:
        control.check_period(Ts)
    except ParameterError as e:
        raise ConfigError(where, f"{prefix}{e.name}", e.reason) from None


def with_control(sc: Scenario, control: dict, where, prefix: str = "") -> Scenario:
    """``sc`` with these controller.yaml keys replaced, checked as controller.yaml is
    (errors name ``where`` and the key under ``prefix``)."""
    if not control:
        return sc
    merged = {**to_dict(sc.control), **control}
    sc = replace(sc, control=from_dict(ControlParams, merged, where, prefix.rstrip(".")))
    check_period(sc.control, sc.Ts, where, prefix)
    _check_d_minus(sc, where, f"{prefix}d_minus")     # and d_safe: the footprint's reach
    _check_occluders(sc, where, prefix)
    return sc


def _check_occluders(sc: Scenario, where, prefix: str) -> None:
    """``occluders: sonar`` projects the ring's tracked obstacles: without a ring
    (``sensors.sonar.model: exact``) there would be no occluder, silently."""
    if sc.control.occluders == "sonar" and sc.sensors.sonar.model == "exact":
        raise ConfigError(where, f"{prefix}occluders", "sonar needs the sonar ring, but sensors.sonar.model is exact "
                          f"in {sc.path} (use occluders: depth, or model: ring)")


D_MINUS_MARGIN = 0.05      # m between ξ− and the robot's farthest point from M


def _check_d_minus(sc: Scenario, where: Path, key: str) -> None:
    """d−, d0, d+ are measured from M (the paper's d_av): a ξ− that the footprint
    reaches past would let the robot touch an obstacle before it is inside ξ−."""
    reach = robot_footprint(sc.robot).reach
    if sc.control.d_minus < reach + D_MINUS_MARGIN:
        raise ConfigError(where, key, f"{sc.control.d_minus} m is less than the robot's reach from M, "
                          f"{reach:.3f} m (its collision geometry), plus a margin of {D_MINUS_MARGIN} m: "
                          f"d_minus must be at least {reach + D_MINUS_MARGIN:.3f} m")
    # the clutter barrier's distance: the body must stay clear of every obstacle at it
    for name in ("d_safe", "d_safe_echo"):
        d = getattr(sc.control, name)
        if sc.control.clutter == "barrier" and d < reach + D_MINUS_MARGIN - 1e-9:
            safe_key = key.rsplit("d_minus", 1)[0] + name
            raise ConfigError(where, safe_key, f"{d} m is less than the robot's reach from M, "
                              f"{reach:.3f} m, plus a margin of {D_MINUS_MARGIN} m: the barrier would let the body "
                              f"touch an obstacle ({name} must be at least {reach + D_MINUS_MARGIN:.3f} m)")


def resolve_scenario(name: str | None) -> Path:
    """A path, or a shipped scenario's name (``paper`` → configs/scenarios/paper.yaml)."""
    return resolve_shipped("paper" if name is None else name, SCENARIO_DIR, "scenario")


def check_scope(sc: Scenario) -> None:
    """Reject what lies outside the paper's assumptions before running it."""
    path = sc.path
    intr = sc.camera
    cyl, boxes = sc.cylinders, sc.boxes_world
    st = sc.start_state()
    fp = robot_footprint(sc.robot)
    blind = ring_blind_zone(sc)
    solids = _solids(sc)
    for key, c in solids:
        cyl_c, box_c = _split([c])
        clearance = world.footprint_clearance(st, cyl_c, fp, box_c)
        if clearance <= 0:
            raise ConfigError(path, key, f"overlaps the robot at the start (clearance {clearance:.3f} m "
                              "from its collision geometry)")
        d_av = world.outline_distance(c, st.x, st.y)
        if d_av < fp.reach + D_MINUS_MARGIN:
            raise ConfigError(path, key, f"is {d_av:.3f} m from M at the start, within the robot's "
                              f"reach ({fp.reach:.2f} m) plus {D_MINUS_MARGIN} m: it could not turn on the spot "
                              "without touching it")
        if blind is not None and d_av < blind:
            raise ConfigError(path, key, f"is {d_av:.3f} m from M at the start, inside the sonar ring's blind "
                              f"zone ({blind:.2f} m from M: its sensors' distance, the blanking range and "
                              f"{BLIND_MARGIN} m): the ring cannot hear it")
    pts = sc.points
    Cs, Rs = sc.desired_camera()
    reach = sc.control.d_plus + abs(sc.robot.Dx) + abs(sc.robot.a) + abs(sc.robot.b)
    for key, c in solids:
        gap = world.outline_distance(c, Cs[0], Cs[1])
        if gap < reach:
            raise ConfigError(path, key, f"is {gap:.2f} m from the desired camera pose: the robot "
                              f"could not stand there outside ξ+ (needs {reach:.2f} m; the paper assumes no "
                              "obstacle in a close neighbourhood of the target)")
        for j, p in enumerate(pts):
            if world.outline_distance(c, p[0], p[1]) <= 0:
                raise ConfigError(path, key, f"contains target point {j}")
    # a point is seen only with its whole marker in the image and unhidden, as the
    # detector sees it and every backend's exact sensors count it
    marks = board.markers(sc.target.position, sc.target.yaw, sc.target.size)
    Xs, Ys, zs = world.project(pts, Cs, Rs)
    if np.any(zs <= 0):
        raise ConfigError(path, "desired", "the target is behind the desired camera pose")
    desired = world.observe_target(pts, Cs, Rs, [], intr, marks)
    if not np.all(desired.in_image):
        raise ConfigError(path, "desired", "the target does not fit in the image at the desired pose (the "
                          f"markers of points {_indices(~desired.in_image)} not wholly in it)")
    C, R = world.camera_pose(st, sc.robot.Dx, sc.robot.a, sc.robot.b, sc.robot.camera_height)
    view = world.observe_target(pts, C, R, cyl, intr, marks, boxes)
    if np.any(view.z <= 0):
        raise ConfigError(path, "start", "the target is behind the camera at the start")
    if not np.all(view.in_image):
        raise ConfigError(path, "start", "the target is not entirely in the image at the start (the markers of "
                          f"points {_indices(~view.in_image)} not wholly in it; outside the paper's scope)")
    if np.any(view.occluded):
        raise ConfigError(path, "start", f"the target is occluded at the start (the markers of points "
                          f"{_indices(view.occluded)} partly hidden behind a cylinder or a box; outside the paper's scope: "
                          "only avoidable occlusions are handled)")
    occ = world.select_occluder(view, C, R, cyl, intr, min_target_height(sc), boxes)
    if occ is not None:
        g = occlusion_geometry(view.Y, view.z, Occluder(occ.Y_minus, occ.Y_plus, occ.z_minus, occ.z_plus),
                               intr.Y_min, intr.Y_max)
        if g.d_occ * intr.fx < sc.control.D_minus:
            raise ConfigError(path, f"{'boxes' if occ.kind == 'box' else 'obstacles'}[{occ.index}]",
                              f"is {g.d_occ * intr.fx:.1f} px from the target at the start, within D- = "
                              f"{sc.control.D_minus} px (outside the paper's scope)")


BLIND_MARGIN = 0.05     # m beyond the blanking range: an echo there is heard through the noise


def ring_blind_zone(sc: Scenario) -> float | None:
    """m from M within which the ultrasonic ring hears nothing (its sensors' distance
    from M, the blanking range and ``BLIND_MARGIN``); None without a ring."""
    if sc.sensors.sonar.model != "ring" or not sc.robot.urdf:
        return None
    F = load_robot_description(sc.robot.urdf).sonar_frames
    if not len(F):
        return None
    return float(np.hypot(F[:, 0, 3], F[:, 1, 3]).max()) + sc.sensors.sonar.range_min + BLIND_MARGIN


def _solids(sc: Scenario) -> list[tuple[str, world.Cylinder | world.Box]]:
    """Every obstacle of the world, with the key that names it in the scenario file."""
    return ([(f"obstacles[{i}]", c) for i, c in enumerate(sc.cylinders)]
            + [(f"boxes[{k}]", b) for k, b in enumerate(sc.boxes_world)])


def _split(solids) -> tuple[list[world.Cylinder], list[world.Box]]:
    return [c for c in solids if isinstance(c, world.Cylinder)], [b for b in solids if isinstance(b, world.Box)]


def _indices(mask) -> str:
    return ", ".join(str(i) for i in np.flatnonzero(mask))


def min_target_height(sc: Scenario) -> float:
    """A cylinder must reach this height to be the occluder of section III-B (2-D
    silhouette model). The points' height, not their markers' lowest edge: a lower
    cylinder may cut a marker's lower edge (the point is then hidden and estimated),
    but its silhouette, taken as the image's full height, would make the occlusion
    avoidance fight a cylinder the points are seen over."""
    return float(min(sc.robot.camera_height, np.min(sc.points[:, 2])))


def spacing_warnings(sc: Scenario) -> list[str]:
    """Obstacles closer than 2 d+ break the paper's single-obstacle assumption."""
    out = []
    cyl = sc.cylinders
    for i in range(len(cyl)):
        for j in range(i + 1, len(cyl)):
            gap = math.hypot(cyl[i].x - cyl[j].x, cyl[i].y - cyl[j].y) - cyl[i].radius - cyl[j].radius
            if gap < 2 * sc.control.d_plus:
                out.append(f"obstacles {i} and {j} are {gap:.2f} m apart, less than 2 d+ = "
                           f"{2 * sc.control.d_plus:.2f} m (section III-C assumes more)")
    boxes = sc.boxes_world
    pairs = [(f"boxes[{k}] and obstacles[{i}]", world.outline_distance(b, c.x, c.y) - c.radius)
             for k, b in enumerate(boxes) for i, c in enumerate(cyl)]
    # boxes that touch or overlap are one outline (the walls of a room, a box against one)
    pairs += [(f"boxes[{k}] and boxes[{m}]", gap) for k in range(len(boxes)) for m in range(k + 1, len(boxes))
              if (gap := world.box_gap(boxes[k], boxes[m])) > 0]
    for names, gap in pairs:
        if gap < 2 * sc.control.d_plus:
            out.append(f"{names} are {gap:.2f} m apart, less than 2 d+ = {2 * sc.control.d_plus:.2f} m "
                       "(section III-C assumes more)")
    return out
