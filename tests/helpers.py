"""Shared scene for the finite-difference tests: everything computed through the
kinematic world model (harness.world), never through the control laws; and the
check of a written figure."""

from __future__ import annotations

import math

import numpy as np

from harness import world
from harness.control import Intrinsics, Occluder, RobotGeometry

GEOM = RobotGeometry(Dx=0.10, a=0.05, b=0.02)
INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
CAM_H = 0.6
POINTS = world.target_points([3.5, 0.2, 0.7], math.pi, 0.3)
STATE = world.RobotState(0.0, 0.0, 0.1, -0.05, 0.0)
UNIT = np.eye(3)


def moved(st: world.RobotState, qdot, h: float) -> world.RobotState:
    return world.integrate(st, qdot[0], qdot[1], qdot[2], h)


def fd_jacobian(fun, st=STATE, h=1e-6) -> np.ndarray:
    """Central differences of fun(state) along the three inputs (v, ω, ϖ) of eq. 1."""
    cols = []
    for k in range(3):
        fp = np.atleast_1d(fun(moved(st, UNIT[k], h)))
        fm = np.atleast_1d(fun(moved(st, UNIT[k], -h)))
        cols.append((fp - fm) / (2 * h))
    return np.column_stack(cols)


def camera(st):
    return world.camera_pose(st, GEOM.Dx, GEOM.a, GEOM.b, CAM_H)


def view(st):
    C, R = camera(st)
    return world.observe_target(POINTS, C, R, [], INTR)


def occluder_of(st, cyl: world.Cylinder) -> Occluder | None:
    C, R = camera(st)
    sil = world.silhouette(C, R, cyl, 0, INTR.Y_min, INTR.Y_max)
    if sil is None:
        return None
    return Occluder(sil.Y_minus, sil.Y_plus, sil.z_minus, sil.z_plus)


def assert_figure(path) -> None:
    """A figure a user can open: the PNG decodes to a colour image of a figure's size
    (savefig's tight box makes the exact size depend on the labels and the data: each
    side 200 to 2000 px), and it is not blank (2 % to 90 % of its pixels drawn, i.e.
    darker than the white background)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path}: OpenCV cannot decode it"
    assert 200 <= min(img.shape[:2]) and max(img.shape[:2]) <= 2000, (str(path), img.shape)
    drawn = float((img.min(axis=2) < 250).mean())
    assert 0.02 < drawn < 0.9, (str(path), drawn)
