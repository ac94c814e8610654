"""Kinematic jacobian (eq. 2) and interaction matrix (eq. 3-4)."""

from __future__ import annotations

import numpy as np

from harness.control.params import RobotGeometry


def J_red(phi: float, geom: RobotGeometry) -> np.ndarray:
    """Reduced jacobian of eq. 2: T_red = (V_yc, V_zc, Ω_xc) = J_red(φ) q̇.

    φ = θ_pl − θ is the pan angle relative to the base; det J_red = D_x.
    """
    s, c = np.sin(phi), np.cos(phi)
    return np.array([
        [-s, geom.Dx * c + geom.a, geom.a],
        [c, geom.Dx * s - geom.b, -geom.b],
        [0.0, -1.0, -1.0],
    ])


def J_red_inv(phi: float, geom: RobotGeometry) -> np.ndarray:
    """Closed-form inverse of eq. 2's J_red (adjugate over det = D_x)."""
    s, c = np.sin(phi), np.cos(phi)
    Dx, a, b = geom.Dx, geom.a, geom.b
    return np.array([
        [-Dx * s, Dx * c, -Dx * (b * c + a * s)],
        [c, s, a * c - b * s],
        [-c, -s, -Dx + b * s - a * c],
    ]) / Dx


def L_red(X: np.ndarray, Y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Stacked interaction matrix of eq. 4 for N points, shape (2N, 3), rows X0, Y0, X1, ..."""
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    z = np.asarray(z, float)
    L = np.empty((2 * X.size, 3))
    L[0::2, 0] = 0.0
    L[0::2, 1] = X / z
    L[0::2, 2] = X * Y
    L[1::2, 0] = -1.0 / z
    L[1::2, 1] = Y / z
    L[1::2, 2] = 1.0 + Y * Y
    return L


def dY_dq(Y: float, z: float, J: np.ndarray) -> np.ndarray:
    """∂Y/∂q of eq. 12 for a point (or silhouette border) of ordinate Y and depth z."""
    return np.array([-1.0 / z, Y / z, 1.0 + Y * Y]) @ J


def stack_features(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """s in the paper's order X0, Y0, X1, Y1, ..."""
    s = np.empty(2 * len(X))
    s[0::2] = X
    s[1::2] = Y
    return s
