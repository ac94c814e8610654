"""For any finite input the core returns finite, bounded commands."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from harness.control import ControlInput, ObstacleModel, Occluder
from harness.run import make_controller
from harness.scenario import SCENARIO_DIR, load_scenario

SC = load_scenario(SCENARIO_DIR / "nominal.yaml")
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
small = st.floats(-3, 3, allow_nan=False)
depth = st.floats(1e-6, 1e4, allow_nan=False)


@st.composite
def inputs(draw):
    X = np.array([draw(small) for _ in range(4)])
    Y = np.array([draw(small) for _ in range(4)])
    z = np.array([draw(depth) for _ in range(4)])
    occ = None
    if draw(st.booleans()):
        a, b = sorted([draw(small), draw(small)])
        occ = Occluder(a, b, draw(st.floats(-1, 1e4)), draw(st.floats(-1, 1e4)))
    obs = None
    if draw(st.booleans()):
        obs = ObstacleModel(draw(st.floats(-1, 2)), draw(finite), draw(st.floats(-1, 1e6)))
    return ControlInput(draw(st.floats(0, 1e5)), X, Y, z, draw(finite), draw(finite), occ, obs)


@settings(max_examples=300, deadline=None)
@given(st.lists(inputs(), min_size=1, max_size=6))
def test_commands_are_finite_and_within_limits(seq):
    ctrl = make_controller(SC)
    lim = SC.robot.limits
    for inp in seq:
        out = ctrl.step(inp)
        assert np.all(np.isfinite(out.command))
        assert abs(out.command[0]) <= lim.v_max + 1e-12
        assert abs(out.command[1]) <= lim.omega_max + 1e-12
        assert abs(out.command[2]) <= lim.varpi_max + 1e-12
        assert 0.0 <= out.mu_oa <= 1.0 and 0.0 <= out.mu_ob <= 1.0
