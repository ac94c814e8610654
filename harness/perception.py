"""From what the sensors give to what the controller needs (normalized features)."""

from __future__ import annotations

import numpy as np

from drivers.base import Observation
from harness.control import ControlInput, Intrinsics, Occluder


def perceive(obs: Observation, intr: Intrinsics) -> ControlInput:
    """Pixels → the paper's (X, Y): X = (v − cy)/fy (down), Y = (cx − u)/fx (left)."""
    if obs.features is None:
        nan = np.full(4, np.nan)
        X, Y, z = nan, nan, nan
    else:
        px = obs.features.points_px
        X, Y = intr.to_normalized(px[:, 0], px[:, 1])
        z = np.asarray(obs.features.depths, float)
    occ = None
    if obs.occluder is not None:
        o = obs.occluder
        occ = Occluder(Y_minus=(intr.cx - o.u_right) / intr.fx, Y_plus=(intr.cx - o.u_left) / intr.fx,
                       z_minus=o.z_right, z_plus=o.z_left)
    return ControlInput(obs.t, X, Y, z, obs.phi, obs.l, occ, obs.obstacle)
