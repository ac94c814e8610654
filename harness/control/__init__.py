"""Pure-numpy control core of the paper (section III): no I/O, numpy in, numpy out.

Conventions (see ``geometry``): q̇ = (v, ω, ϖ) with ϖ the pan velocity relative to
the base; the camera frame has z_C along the pan direction, y_C horizontal to the
left and x_C pointing down, so the image ordinate Y is the horizontal one.
"""

from harness.control.errors import ParameterError
from harness.control.params import ControlParams, Limits, RobotGeometry, Intrinsics
from harness.control.geometry import J_red, L_red, dY_dq
from harness.control.controller import Controller, ControlInput, ControlOutput, Occluder, ObstacleModel

__all__ = [
    "ParameterError", "ControlParams", "Limits", "RobotGeometry", "Intrinsics",
    "J_red", "L_red", "dY_dq",
    "Controller", "ControlInput", "ControlOutput", "Occluder", "ObstacleModel",
]
