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


def _transform(origin) -> np.ndarray:
    T = np.eye(4)
    if origin is None:
        return T
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
    T[:3, :3] = rpy_matrix(*rpy)
    T[:3, 3] = xyz
    return T


# columns: x_C, y_C, z_C of the paper's camera frame in pan_link coordinates
_OPTICAL = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class JointLimits:
    effort: float
    velocity: float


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

    @property
    def footprint_reach(self) -> float:
        """The farthest point of the robot's collision geometry from M (any pan angle)."""
        return self.footprint.reach

    @property
    def n_sonar(self) -> int:
        return int(self.sonar_frames.shape[0])


def _radius(link, path, what) -> float:
    for col in link.findall("collision"):
        g = col.find("geometry")
        for tag in ("sphere", "cylinder"):
            e = g.find(tag) if g is not None else None
            if e is not None:
                return float(e.get("radius"))
    raise ConfigError(path, what, "needs a sphere or cylinder collision geometry")


def _footprint_part(path, link: str, col, T: np.ndarray, z0: float, on_pan: bool) -> FootprintPart:
    """One collision element whose pose in its carrier's frame is T (z0: that frame's
    height above the floor). Only shapes whose floor section does not change with height
    (vertical prisms) or that the distance handles exactly (spheres) are accepted, so
    that the kinematic clearance is PyBullet's and not an approximation of it."""
    name = f"{link}/{col.get('name') or 'collision'}"
    g = col.find("geometry")
    shape = g[0] if g is not None and len(g) else None
    c = T[:3, 3]
    z = float(z0 + c[2])
    centre = ((float(c[0]), float(c[1])),)
    if shape is not None and shape.tag == "sphere":
        r = float(shape.get("radius"))
        return FootprintPart(name, centre, r, z - r, z + r, sphere=True, on_pan=on_pan)
    if shape is not None and shape.tag == "cylinder":
        if abs(abs(T[2, 2]) - 1.0) > 1e-9:
            raise ConfigError(path, f"link {link}", f"collision {name}: a cylinder whose axis is not vertical is not "
                              "supported for the ground truth's footprint (use a sphere, as the wheels do, a vertical "
                              "cylinder or a box)")
        h = 0.5 * float(shape.get("length"))
        return FootprintPart(name, centre, float(shape.get("radius")), z - h, z + h, on_pan=on_pan)
    if shape is not None and shape.tag == "box":
        half = [0.5 * float(v) for v in shape.get("size").split()]
        up = [k for k in range(3) if abs(abs(T[2, k]) - 1.0) < 1e-9]
        if not up:
            raise ConfigError(path, f"link {link}", f"collision {name}: a box with no vertical edge is not supported "
                              "for the ground truth's footprint")
        i, j = [k for k in range(3) if k != up[0]]
        ai, aj = T[:2, i] * half[i], T[:2, j] * half[j]
        corners = tuple(tuple(float(v) for v in c[:2] + si * ai + sj * aj)
                        for si, sj in ((1, 1), (-1, 1), (-1, -1), (1, -1)))
        return FootprintPart(name, corners, 0.0, z - half[up[0]], z + half[up[0]], on_pan=on_pan)
    what = shape.tag if shape is not None else "no geometry"
    raise ConfigError(path, f"link {link}", f"collision {name}: {what} is not supported for the ground truth's "
                      "footprint (use sphere, cylinder or box)")


def _axis(joint) -> np.ndarray:
    e = joint.find("axis")
    return np.array([float(v) for v in (e.get("xyz") if e is not None else "1 0 0").split()])


def _footprint(path, links, parent_of, chain, base_height: float) -> Footprint:
    """Every collision element of the URDF, placed at zero joint angles. A part carried
    by pan_joint turns with φ about the pan axis; one carried by any other moving joint
    (a wheel) must not move when it turns (a sphere centred on its axis), or its place
    would depend on an angle the ground truth does not follow."""
    base_to_pan = chain("base_link", "pan_link")
    Rp = base_to_pan[:3, :3]
    parts = []
    for name, link in links.items():
        for col in link.findall("collision"):
            on_pan, child = False, name
            below = _transform(col.find("origin"))      # the element in child's frame
            while child != "base_link":
                j = parent_of.get(child)
                if j is None:
                    raise ConfigError(path, f"link {name}", "is not below base_link")
                kind = j.get("type")
                if j.get("name") == "pan_joint":
                    on_pan = True
                    if not np.allclose(Rp @ _axis(j), [0, 0, 1], atol=1e-9):
                        raise ConfigError(path, f"link {name}", "a collision element on the pan link needs the pan "
                                          "axis along base_link's +z")
                elif kind in ("continuous", "revolute"):
                    u = _axis(j)
                    if col.find("geometry/sphere") is None or np.linalg.norm(np.cross(below[:3, 3], u)) > 1e-9:
                        raise ConfigError(path, f"link {name}", f"moves with joint {j.get('name')}: its collision "
                                          "element must be a sphere centred on the joint's axis (as a wheel is)")
                elif kind != "fixed":
                    raise ConfigError(path, f"link {name}", f"joint {j.get('name')} of type {kind} is not supported "
                                      "for the ground truth's footprint")
                below = _transform(j.find("origin")) @ below
                child = j.find("parent").get("link")
            T = chain("base_link", name) @ _transform(col.find("origin"))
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
    the same file for every scenario)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "URDF file not found")
    st = path.stat()
    return _load(path.resolve(), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _load(path: Path, mtime_ns: int, size: int) -> RobotDescription:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(path, "", f"not valid XML: {exc}") from None
    links = {l.get("name"): l for l in root.findall("link")}
    joints = {j.get("name"): j for j in root.findall("joint")}
    parent_of = {j.find("child").get("link"): j for j in joints.values()}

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
            T = _transform(j.find("origin")) @ T
            link = j.find("parent").get("link")
        return T

    for name in ("base_link", "camera_optical"):
        if name not in links:
            raise ConfigError(path, f"link {name}", "missing")
    wl, wr, pan = need_joint("wheel_left_joint"), need_joint("wheel_right_joint"), need_joint("pan_joint")
    for j in (wl, wr, pan):
        if j.get("type") != "continuous":
            raise ConfigError(path, f"joint {j.get('name')}", "must be continuous")
    base_to_pan = chain("base_link", "pan_link")
    pan_to_cam = chain("pan_link", "camera_optical")
    if abs(base_to_pan[1, 3]) > 1e-9:
        raise ConfigError(path, "joint pan_joint", "the pan axis must lie on the robot's x axis (y = 0), as in fig. 1")
    if not np.allclose(pan_to_cam[:3, :3], _OPTICAL, atol=1e-6):
        raise ConfigError(path, "link camera_optical", "must have x down, y left, z along the pan direction "
                          "(rpy 0 pi/2 0 from a pan-aligned link)")
    base_to_cam = base_to_pan @ pan_to_cam
    r_left = _radius(links[wl.find("child").get("link")], path, "link wheel_left")
    r_right = _radius(links[wr.find("child").get("link")], path, "link wheel_right")
    if abs(r_left - r_right) > 1e-9:
        raise ConfigError(path, "wheel radius", f"left {r_left} and right {r_right} differ")
    y_l = _transform(wl.find("origin"))[1, 3]
    y_r = _transform(wr.find("origin"))[1, 3]
    body = None
    for col in links["base_link"].findall("collision"):
        cyl = col.find("geometry/cylinder")
        if cyl is not None:
            body = float(cyl.get("radius"))
    if body is None:
        raise ConfigError(path, "link base_link", "needs a cylinder collision geometry (the round body)")

    def limits(j):
        lim = j.find("limit")
        if lim is None:
            raise ConfigError(path, f"joint {j.get('name')}", "needs <limit effort=... velocity=...>")
        return JointLimits(float(lim.get("effort")), float(lim.get("velocity")))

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
