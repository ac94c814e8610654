"""The robot's geometry read from its URDF, the single source of truth.

Pure XML parsing (no PyBullet): the scenario loader fills and checks the robot
config from it, and the PyBullet backend places its sensors with it. The
conventions are those of ``urdf/scout.urdf``: ``base_link`` is at M (the middle of
the wheel axis), ``pan_joint`` is continuous about z, ``camera_optical`` follows the
paper (x_C down, y_C left, z_C along the pan direction) and ``sonar_<i>`` frames
look along their x axis.
"""

from __future__ import annotations

import functools

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.config import ConfigError
from harness.world import Footprint, FootprintPart


def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


# columns: x_C, y_C, z_C of the paper's camera frame in pan_link coordinates
_OPTICAL = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class JointLimits:
    effort: float
    velocity: float
    stops: tuple[float, float] | None = None     # a revolute joint's (lower, upper); None: continuous


@dataclass(frozen=True)
class RobotDescription:
    path: str
    Dx: float
    a: float
    b: float
    camera_height: float            # optical centre above the floor, robot at rest
    body_radius: float
    wheel_radius: float
    wheel_separation: float
    pan_to_camera: np.ndarray       # 4×4, pan_link frame → camera_optical frame
    base_to_pan: np.ndarray         # 4×4 at φ = 0, base_link (M) → pan_link
    sonar_frames: np.ndarray        # (N, 4, 4) base_link → sonar_i
    wheel_limits: JointLimits
    pan_limits: JointLimits
    base_height: float              # base_link origin above the floor at rest (= wheel radius)
    footprint: Footprint            # every collision element, base frame at M (harness.world)


# -- parsing: every value is checked once, here, so that what follows never meets a bad one

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")      # what a URDF reader accepts: no nan, inf, hex
_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
_DRIVEN = ("wheel_left_joint", "wheel_right_joint", "pan_joint")      # the joints the harness commands
_SHAPES = {"sphere": ("radius",), "cylinder": ("radius", "length"), "capsule": ("radius", "length"),
           "box": ("size",), "mesh": ()}


def _floats(path, where: str, e, attr: str, n: int = 1, default: str | None = None,
            sign: str = "") -> tuple[float, ...]:
    """The ``n`` numbers of attribute ``attr`` of element ``e`` (its text ``default`` when
    it is absent; required without one), each a plain finite decimal; ``sign`` ">0" or
    ">=0" bounds them. Anything else is a ConfigError naming ``where <tag attr>``."""
    key = f"{where} <{e.tag} {attr}>"
    want = "a finite number" if n == 1 else f"{n} finite numbers"
    text = e.get(attr, default)
    if text is None:
        raise ConfigError(path, key, f"missing (must be {want})")
    words = text.split()
    values = tuple(float(w) for w in words if _NUMBER.fullmatch(w))
    if len(words) != n or len(values) != n or not all(map(math.isfinite, values)):
        raise ConfigError(path, key, f"must be {want}, got {text!r}")
    if (sign == ">0" and min(values) <= 0) or (sign == ">=0" and min(values) < 0):
        every = "" if n == 1 else "each "
        raise ConfigError(path, key, f"{every}must be {'positive' if sign == '>0' else 'non-negative'}, got {text!r}")
    return values


def _origin(path, where: str, e) -> np.ndarray:
    """The 4×4 pose of ``e``'s <origin> child (identity without one)."""
    T = np.eye(4)
    o = e.find("origin")
    if o is None:
        return T
    xyz = _floats(path, where, o, "xyz", 3, "0 0 0")
    rpy = _floats(path, where, o, "rpy", 3, "0 0 0")
    T[:3, :3] = rpy_matrix(*rpy)
    T[:3, 3] = xyz
    return T


@dataclass(frozen=True)
class _Collision:
    label: str              # its name, "collision" when it has none
    where: str              # "link base_link <collision body>", for messages
    T: np.ndarray           # its pose in the link's frame
    shape: str              # sphere, cylinder, capsule, box or mesh
    dims: dict              # radius, length (floats), size (3 floats)


@dataclass(frozen=True)
class _Link:
    name: str
    collisions: tuple[_Collision, ...]


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    T: np.ndarray           # parent frame → child frame at zero position
    axis: np.ndarray        # unit, in the child's frame
    limits: JointLimits | None


def _geometry(path, where: str, e, files: Path | None) -> tuple[str, dict]:
    """The one shape of ``e``'s <geometry>, its dimensions checked; a mesh file is looked
    up relative to ``files`` (not at all when None)."""
    g = e.find("geometry")
    if g is None:
        raise ConfigError(path, where, "needs a <geometry>")
    if len(g) != 1 or g[0].tag not in _SHAPES:
        got = ", ".join(f"<{c.tag}>" for c in g) or "nothing"
        shapes = ", ".join(f"<{s}>" for s in _SHAPES)
        raise ConfigError(path, f"{where} <geometry>", f"must hold exactly one of {shapes}, got {got}")
    s = g[0]
    if s.tag == "box":
        return s.tag, {"size": _floats(path, where, s, "size", 3, sign=">0")}
    if s.tag == "mesh":
        if s.get("scale") is not None:
            _floats(path, where, s, "scale", 3)
        name = (s.get("filename") or "").strip()
        if not name:
            raise ConfigError(path, f"{where} <mesh filename>", "missing (the mesh file, relative to the URDF)")
        if files is not None and (name.startswith("file://") or "://" not in name):
            f = files / name.removeprefix("file://")
            if not f.is_file():
                raise ConfigError(path, f"{where} <mesh filename>", f"file not found: {f}")
        return s.tag, {"filename": name}
    return s.tag, {a: _floats(path, where, s, a, sign=">0")[0] for a in _SHAPES[s.tag]}


def _link(path, e, name: str) -> _Link:
    where = f"link {name}"
    for inertial in e.findall("inertial"):
        w = f"{where} <inertial>"
        _origin(path, w, inertial)
        for m in inertial.findall("mass"):
            _floats(path, w, m, "value", sign=">=0")
        for i in inertial.findall("inertia"):
            for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                _floats(path, w, i, a, default="0")
    collisions = []
    for tag in ("visual", "collision"):
        found = e.findall(tag)
        for k, v in enumerate(found, 1):
            label = v.get("name") or ""
            w = f"{where} <{tag} {label}>" if label else f"{where} <{tag}>" if len(found) == 1 else \
                f"{where} <{tag} #{k}>"
            T = _origin(path, w, v)
            shape, dims = _geometry(path, w, v, path.parent if tag == "visual" else None)
            if tag == "collision":
                collisions.append(_Collision(label or "collision", w, T, shape, dims))
    return _Link(name, tuple(collisions))


def _joint(path, e, name: str, links) -> _Joint:
    where = f"joint {name}"
    kind = e.get("type")
    if kind not in _JOINT_TYPES:
        raise ConfigError(path, f"{where} type", f"must be one of {', '.join(_JOINT_TYPES)}, got {kind!r}")
    ends = []
    for tag in ("parent", "child"):
        found = e.findall(tag)
        if len(found) != 1:
            raise ConfigError(path, f"{where} <{tag}>", "missing" if not found else f"given {len(found)} times")
        link = found[0].get("link")
        if link not in links:
            raise ConfigError(path, f"{where} <{tag} link>", "missing" if link is None else f"names no link: {link!r}")
        ends.append(link)
    axis = np.array([1.0, 0.0, 0.0])
    a = e.find("axis")
    if a is not None:
        axis = np.array(_floats(path, where, a, "xyz", 3, "1 0 0"))
        norm = float(np.linalg.norm(axis))
        if norm < 1e-12:
            if kind != "fixed":         # a fixed joint's axis is ignored (exporters write 0 0 0)
                raise ConfigError(path, f"{where} <axis xyz>", f"must have a non-zero length, got {a.get('xyz')!r}")
        else:
            axis = axis / norm
    limits = None
    lim = e.find("limit")
    if lim is not None:
        sign = ">0" if name in _DRIVEN else ">=0"
        effort = _floats(path, where, lim, "effort", sign=sign)[0]
        velocity = _floats(path, where, lim, "velocity", sign=sign)[0]
        lower = _floats(path, where, lim, "lower", default="0")[0]
        upper = _floats(path, where, lim, "upper", default="0")[0]
        if lower > upper:
            raise ConfigError(path, f"{where} <limit>", f"lower {lower:g} is above upper {upper:g}")
        limits = JointLimits(effort, velocity, (lower, upper) if kind == "revolute" else None)
    return _Joint(name, kind, ends[0], ends[1], _origin(path, where, e), axis, limits)


def _name(path, e, i: int) -> str:
    name = (e.get("name") or "").strip()
    if not name:
        raise ConfigError(path, f"<{e.tag}> #{i}", "needs a name")
    return name


def _read(path: Path):
    """The <robot> element of the file, or a ConfigError saying why there is none."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(path, "", f"cannot be read: {exc.strerror or exc}") from None
    if not data.strip():
        raise ConfigError(path, "", "is empty (a URDF is an XML file whose root element is <robot>)")
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ConfigError(path, "", f"is not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line})") from None
    try:
        root = ET.fromstring(data)
    except (ET.ParseError, LookupError, ValueError) as exc:
        raise ConfigError(path, "", f"not valid XML: {exc}") from None
    if root.tag != "robot":
        raise ConfigError(path, "root element", f"must be <robot>, got <{root.tag}>")
    return root


def _parse(path: Path, root) -> tuple[dict[str, _Link], dict[str, _Joint]]:
    links: dict[str, _Link] = {}
    for i, e in enumerate(root.findall("link"), 1):
        name = _name(path, e, i)
        if name in links:
            raise ConfigError(path, f"link {name}", "defined twice (link names must be unique)")
        links[name] = _link(path, e, name)
    joints: dict[str, _Joint] = {}
    for i, e in enumerate(root.findall("joint"), 1):
        name = _name(path, e, i)
        if name in joints:
            raise ConfigError(path, f"joint {name}", "defined twice (joint names must be unique)")
        joints[name] = _joint(path, e, name, links)
    return links, joints


def _tree(path, links: dict[str, _Link], joints: dict[str, _Joint]) -> dict[str, _Joint]:
    """Each link's joint to its parent, once the joints are known to form one tree
    rooted at base_link: every link but base_link the child of exactly one joint, and
    no loop (what walks up the tree then always ends)."""
    parent_of: dict[str, _Joint] = {}
    for j in joints.values():
        if j.child in parent_of:
            raise ConfigError(path, f"link {j.child}", f"has two parents, joints {parent_of[j.child].name} and "
                              f"{j.name} (the joints must form a tree)")
        parent_of[j.child] = j
    done: set[str] = set()
    for start in links:
        seen: dict[str, int] = {}       # link on the way up from start → its joint's place in up
        up: list[_Joint] = []
        link = start
        while link not in done:
            if link in seen:
                loop = up[seen[link]:][::-1]                # parent to child
                names = " -> ".join(j.name for j in loop)
                chain = " -> ".join([loop[0].parent] + [j.child for j in loop])
                raise ConfigError(path, f"joints {names}", f"form a loop ({chain}): the joints must form a tree "
                                  "rooted at base_link")
            seen[link] = len(up)
            j = parent_of.get(link)
            if j is None:
                break
            up.append(j)
            link = j.parent
        done.update(seen)
    if "base_link" in parent_of:
        raise ConfigError(path, "link base_link", f"must be the root of the tree, but it is the child of joint "
                          f"{parent_of['base_link'].name}")
    for name in links:
        if name != "base_link" and name not in parent_of:
            raise ConfigError(path, f"link {name}", "is not connected to base_link (no joint has it as its child)")
    return parent_of


# -- the description ----------------------------------------------------------------------------

def _radius(link: _Link, path, what) -> float:
    for col in link.collisions:
        if col.shape in ("sphere", "cylinder"):
            return col.dims["radius"]
    raise ConfigError(path, what, "needs a sphere or cylinder collision geometry")


def _footprint_part(path, link: str, col: _Collision, T: np.ndarray, z0: float, on_pan: bool) -> FootprintPart:
    """One collision element whose pose in its carrier's frame is T (z0: that frame's
    height above the floor). Only shapes whose floor section does not change with height
    (vertical prisms) or that the distance handles exactly (spheres) are accepted, so
    that the kinematic clearance is PyBullet's and not an approximation of it."""
    name = f"{link}/{col.label}"
    c = T[:3, 3]
    z = float(z0 + c[2])
    centre = ((float(c[0]), float(c[1])),)
    if col.shape == "sphere":
        r = col.dims["radius"]
        return FootprintPart(name, centre, r, z - r, z + r, sphere=True, on_pan=on_pan)
    if col.shape == "cylinder":
        if abs(abs(T[2, 2]) - 1.0) > 1e-9:
            raise ConfigError(path, f"link {link}", f"collision {name}: a cylinder whose axis is not vertical is not "
                              "supported for the ground truth's footprint (use a sphere, as the wheels do, a vertical "
                              "cylinder or a box)")
        h = 0.5 * col.dims["length"]
        return FootprintPart(name, centre, col.dims["radius"], z - h, z + h, on_pan=on_pan)
    if col.shape == "box":
        half = [0.5 * v for v in col.dims["size"]]
        up = [k for k in range(3) if abs(abs(T[2, k]) - 1.0) < 1e-9]
        if not up:
            raise ConfigError(path, f"link {link}", f"collision {name}: a box with no vertical edge is not supported "
                              "for the ground truth's footprint")
        i, j = [k for k in range(3) if k != up[0]]
        ai, aj = T[:2, i] * half[i], T[:2, j] * half[j]
        corners = tuple(tuple(float(v) for v in c[:2] + si * ai + sj * aj)
                        for si, sj in ((1, 1), (-1, 1), (-1, -1), (1, -1)))
        return FootprintPart(name, corners, 0.0, z - half[up[0]], z + half[up[0]], on_pan=on_pan)
    raise ConfigError(path, f"link {link}", f"collision {name}: {col.shape} is not supported for the ground truth's "
                      "footprint (use sphere, cylinder or box)")


def _footprint(path, links: dict[str, _Link], parent_of: dict[str, _Joint], chain, base_height: float) -> Footprint:
    """Every collision element of the URDF, placed at zero joint angles. A part carried
    by pan_joint turns with φ about the pan axis; one carried by any other moving joint
    (a wheel) must not move when it turns (a sphere centred on its axis), or its place
    would depend on an angle the ground truth does not follow."""
    base_to_pan = chain("base_link", "pan_link")
    Rp = base_to_pan[:3, :3]
    parts = []
    for name, link in links.items():
        for col in link.collisions:
            on_pan, child = False, name
            below = col.T                                   # the element in child's frame
            while child != "base_link":
                j = parent_of.get(child)
                if j is None:
                    raise ConfigError(path, f"link {name}", "is not below base_link")
                if j.name == "pan_joint":
                    on_pan = True
                    if not np.allclose(Rp @ j.axis, [0, 0, 1], atol=1e-9):
                        raise ConfigError(path, f"link {name}", "a collision element on the pan link needs the pan "
                                          "axis along base_link's +z")
                elif j.type in ("continuous", "revolute"):
                    if col.shape != "sphere" or np.linalg.norm(np.cross(below[:3, 3], j.axis)) > 1e-9:
                        raise ConfigError(path, f"link {name}", f"moves with joint {j.name}: its collision "
                                          "element must be a sphere centred on the joint's axis (as a wheel is)")
                elif j.type != "fixed":
                    raise ConfigError(path, f"link {name}", f"joint {j.name} of type {j.type} is not supported "
                                      "for the ground truth's footprint")
                below = j.T @ below
                child = j.parent
            T = chain("base_link", name) @ col.T
            z0 = base_height
            if on_pan:      # about the pan axis, axes parallel to base_link's at φ = 0
                T = np.linalg.inv(base_to_pan) @ T
                T[:3, :3], T[:3, 3] = Rp @ T[:3, :3], Rp @ T[:3, 3]
                z0 += base_to_pan[2, 3]
            parts.append(_footprint_part(path, name, col, T, z0, on_pan))
    if not parts:
        raise ConfigError(path, "link base_link", "needs collision geometry (the ground truth measures from it)")
    return Footprint(tuple(parts), (float(base_to_pan[0, 3]), float(base_to_pan[1, 3])))


def robot_footprint(robot) -> Footprint:
    """The footprint of a scenario's robot config: its URDF's collision geometry, or a
    round body of ``body_radius`` when it is described without one."""
    if robot.urdf:
        return load_robot_description(robot.urdf).footprint
    return Footprint.disc(robot.body_radius)


def load_robot_description(path: str | Path) -> RobotDescription:
    """The URDF's description, parsed once per file version (a campaign worker reads
    the same file for every scenario). A malformed file is a ConfigError naming it, the
    element and the reason."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "URDF file not found")
    st = path.stat()
    return _load(path.resolve(), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _load(path: Path, mtime_ns: int, size: int) -> RobotDescription:
    links, joints = _parse(path, _read(path))
    for name in ("base_link", "camera_optical"):
        if name not in links:
            raise ConfigError(path, f"link {name}", "missing")
    parent_of = _tree(path, links, joints)          # before anything walks it

    def need_joint(name):
        if name not in joints:
            raise ConfigError(path, f"joint {name}", "missing (see urdf/scout.urdf for the expected structure)")
        return joints[name]

    def chain(frm: str, to: str) -> np.ndarray:
        """Transform frm → to through fixed or zero-position joints (to below frm)."""
        T = np.eye(4)
        link = to
        while link != frm:
            j = parent_of.get(link)
            if j is None:
                raise ConfigError(path, f"link {to}", f"is not below {frm}")
            T = j.T @ T
            link = j.parent
        return T

    wl, wr, pan = need_joint("wheel_left_joint"), need_joint("wheel_right_joint"), need_joint("pan_joint")
    for j in (wl, wr, pan):
        if j.type != "continuous":
            raise ConfigError(path, f"joint {j.name}", "must be continuous")
    base_to_pan = chain("base_link", "pan_link")
    pan_to_cam = chain("pan_link", "camera_optical")
    if abs(base_to_pan[1, 3]) > 1e-9:
        raise ConfigError(path, "joint pan_joint", "the pan axis must lie on the robot's x axis (y = 0), as in fig. 1")
    if not np.allclose(pan_to_cam[:3, :3], _OPTICAL, atol=1e-6):
        raise ConfigError(path, "link camera_optical", "must have x down, y left, z along the pan direction "
                          "(rpy 0 pi/2 0 from a pan-aligned link)")
    base_to_cam = base_to_pan @ pan_to_cam
    r_left = _radius(links[wl.child], path, "link wheel_left")
    r_right = _radius(links[wr.child], path, "link wheel_right")
    if abs(r_left - r_right) > 1e-9:
        raise ConfigError(path, "wheel radius", f"left {r_left} and right {r_right} differ")
    y_l = wl.T[1, 3]
    y_r = wr.T[1, 3]
    body = None
    for col in links["base_link"].collisions:
        if col.shape == "cylinder":
            body = col.dims["radius"]
    if body is None:
        raise ConfigError(path, "link base_link", "needs a cylinder collision geometry (the round body)")

    def limits(j: _Joint) -> JointLimits:
        if j.limits is None:
            raise ConfigError(path, f"joint {j.name}", "needs <limit effort=... velocity=...>")
        return j.limits

    sonar_names = sorted((n for n in links if re.fullmatch(r"sonar_\d+", n)), key=lambda n: int(n[6:]))
    sonar = np.array([chain("base_link", n) for n in sonar_names]) if sonar_names else np.zeros((0, 4, 4))
    return RobotDescription(
        path=str(path),
        Dx=float(base_to_pan[0, 3]),
        a=float(pan_to_cam[0, 3]),
        b=float(pan_to_cam[1, 3]),
        camera_height=float(r_left + base_to_cam[2, 3]),
        body_radius=body,
        wheel_radius=r_left,
        wheel_separation=float(abs(y_l - y_r)),
        pan_to_camera=pan_to_cam,
        base_to_pan=base_to_pan,
        sonar_frames=sonar,
        wheel_limits=limits(wl),
        pan_limits=limits(pan),
        base_height=r_left,
        footprint=_footprint(path, links, parent_of, chain, r_left),
    )
