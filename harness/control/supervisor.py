"""The global controller of section III-D: μ_oa, μ_ob with their flags, eq. 18."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class SupervisorState:
    OCCLU: bool = False
    AVOID: bool = False
    LEAVE: bool = False
    D_leave: float | None = None
    d_s: float | None = None


class Supervisor:
    """μ_oa and μ_ob as the two piecewise definitions of section III-D.

    Distances are in one unit per family (normalized image units for d_occ, D±,
    metres for d_av, d±). The leaving ramp's foot d_s is the paper's d_av at LEAVE,
    kept within [d−, d0 − LEAVE_FOOT (d0 − d−)] (``mu_ob``): a latch beyond that
    bound (between 0.53 m and d+) steps μ_ob down at once instead of starting the
    ramp at 1. Two further readings the paper leaves implicit:
    - OCCLU is cleared (and D_leave forgotten) once μ_oa has vanished on Ξ+
      (d_occ ≥ D+ under the leaving condition), else "otherwise μ_oa = 1" would
      hold forever; likewise AVOID and LEAVE are cleared once d_av ≥ d+ after LEAVE.
    - The obstacle model only exists inside ξ+ (section III-C), so when no
      obstacle is detected within d+ the flags are cleared and μ_ob = 0.
    """

    #: the leaving ramp's foot d_s lies at least this fraction of (d0 − d−) below ξ0
    LEAVE_FOOT = 0.2

    def __init__(self, D_minus: float, D_0: float, D_plus: float,
                 d_minus: float, d_0: float, d_plus: float):
        self.D_minus, self.D_0, self.D_plus = D_minus, D_0, D_plus
        self.d_minus, self.d_0, self.d_plus = d_minus, d_0, d_plus
        self.state = SupervisorState()

    def reset(self) -> None:
        self.state = SupervisorState()

    def mu_oa(self, d_occ: float, d_bord: float, occluder_in_image: bool) -> float:
        st = self.state
        D_m, D_0, D_p = self.D_minus, self.D_0, self.D_plus
        if not st.OCCLU:
            if not occluder_in_image or d_occ > D_0:
                return 0.0
            if d_occ >= D_m:
                return (d_occ - D_0) / (D_m - D_0)
            st.OCCLU = True
            return 1.0
        leaving = d_bord == 0.0 or d_occ >= D_0
        if not leaving:
            st.D_leave = None
            return 1.0
        if st.D_leave is None:
            st.D_leave = d_occ
        if d_occ >= D_p:
            st.OCCLU = False
            st.D_leave = None
            return 0.0
        if d_occ >= st.D_leave:
            return (d_occ - D_p) / (st.D_leave - D_p)
        return 1.0

    def mu_ob(self, d_av: float, leave_condition: bool) -> float:
        st = self.state
        d_m, d_0, d_p = self.d_minus, self.d_0, self.d_plus
        if not math.isfinite(d_av) or d_av > d_p:
            st.AVOID = st.LEAVE = False
            st.d_s = None
            return 0.0
        if not st.AVOID:
            if d_av > d_0:
                return 0.0
            if d_av >= d_m:
                return (d_av - d_0) / (d_m - d_0)
            st.AVOID = True
        if not st.LEAVE:
            if leave_condition:
                st.LEAVE = True
                # leaving starts at d_s; one reading inside ξ− (a sonar outlier, even
                # a negative one) would otherwise set the ramp's foot below d− and hold
                # μ_ob < 1 at distances where only obstacle avoidance is safe. And the
                # foot stays below ξ0: latched on ξ0 itself (d_s = d0), μ_ob = 1 there,
                # and q̇_ob, which holds the base on ξ0, would never let it vanish on ξ+
                st.d_s = min(max(d_av, d_m), d_0 - self.LEAVE_FOOT * (d_0 - d_m))
            return 1.0
        if d_av >= d_p:
            st.AVOID = st.LEAVE = False
            st.d_s = None
            return 0.0
        if d_av >= st.d_s:     # d_s ≥ d−: inside ξ− this never holds, and μ_ob stays 1
            return (d_av - d_p) / (st.d_s - d_p)
        return 1.0


def blend(mu_oa: float, mu_ob: float, qdot_vs: np.ndarray, qdot_oa: np.ndarray, qdot_ob: np.ndarray) -> np.ndarray:
    """q̇ = (1−μ_oa)(1−μ_ob) q̇_vs + (1−μ_ob) μ_oa q̇_oa + μ_ob q̇_ob, eq. 18 (Table I)."""
    return (1.0 - mu_oa) * (1.0 - mu_ob) * qdot_vs + (1.0 - mu_ob) * mu_oa * qdot_oa + mu_ob * qdot_ob
