"""Parameters of the control core, validated at construction. ``ControlParams`` is
also controller.yaml's schema: the strict loader (``harness.config``) reads it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from harness.config import ParameterError
from harness.sensors import Intrinsics  # noqa: F401  (re-exported: the control core takes one)


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ParameterError(name, f"must be a finite number > 0, got {value!r}")


def _finite(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise ParameterError(name, f"must be a finite number, got {value!r}")


@dataclass(frozen=True)
class RobotGeometry:
    """Hand-eye geometry of eq. 2: P is D_x ahead of M, C is (a, b) from P in F_P."""

    Dx: float
    a: float
    b: float
    wheel_radius: float = 0.0           # m; 0: not given (the deadband compensation needs it)
    wheel_separation: float = 0.0       # m; likewise

    def __post_init__(self) -> None:
        _finite("Dx", self.Dx)
        _finite("a", self.a)
        _finite("b", self.b)
        for n in ("wheel_radius", "wheel_separation"):
            if not (math.isfinite(getattr(self, n)) and getattr(self, n) >= 0):
                raise ParameterError(n, f"must be >= 0, got {getattr(self, n)}")
        if self.Dx == 0:
            raise ParameterError("Dx", "must be non-zero: det(J_red) = D_x (eq. 2)")


@dataclass(frozen=True)
class Limits:
    """Saturation of the sent command: velocity and acceleration bounds."""

    v_max: float
    omega_max: float
    varpi_max: float
    dv_max: float
    domega_max: float
    dvarpi_max: float

    def __post_init__(self) -> None:
        for n in ("v_max", "omega_max", "varpi_max", "dv_max", "domega_max", "dvarpi_max"):
            _positive(n, getattr(self, n))


INTERACTIONS = ("desired", "current", "mean")
CLUTTER = ("paper", "barrier")
OCCLUSION = ("avoid", "accept", "both")
ESTIMATORS = ("euler", "rk4", "abm", "bdf")      # harness.control.estimation.SCHEMES
DESIRED_FEATURES = ("model", "taught")           # s* (harness.run.desired_features)


@dataclass(frozen=True)
class ControlParams:
    """Gains and thresholds of section III: the keys of controller.yaml, one field each.
    D_* are in pixels, d_* in metres. The period Ts is the scenario's, given to the
    controller beside these (``check_period`` checks the keys that depend on it)."""

    lambda_vs: float                # eq. 7's λ of the visual servoing
    lambda_oa: float                # eq. 8's λ of the occlusion avoidance
    lambda_ob: float                # eq. 16's λ of the obstacle avoidance
    beta_oa: float                  # eq. 13's β: the weight of g_s in the occlusion task's null space
    beta_ob: float                  # eq. 17's β: the weight of g_occ in the avoidance task's null space
    k: float                        # eq. 15's weight of the heading error α beside δ
    v_r: float                      # m/s: the reference speed along the envelope ξ0 (eq. 15)
    D_minus: float                  # px: d_occ where μ_oa reaches 1 (Table I)
    D_0: float                      # px: d_occ where μ_oa starts to rise
    D_plus: float                   # px: d_occ beyond which the occluder is ignored
    d_minus: float                  # m: d_av where μ_ob reaches 1 (Table I)
    d_0: float                      # m: the envelope ξ0 the robot follows
    d_plus: float                   # m: d_av beyond which the obstacle is ignored
    interaction: Literal["desired", "current", "mean"] = "desired"   # eq. 5's interaction matrix
    leave_tolerance: float = 0.02   # rad: the leaving condition's pan tolerance (section III-C)
    d_occ_min_px: float = 1.0       # px: d_occ's saturation in eq. 11 (no division by 0)
    clutter: Literal["paper", "barrier"] = "barrier"   # several obstacles: the paper's law, or a barrier
    d_safe: float = 0.36            # m: the barrier's distance from every obstacle
    barrier_gamma: float = 2.0      # 1/s: the barrier's decay rate
    blocked_after_s: float = 5.0    # s held back by the barrier before the run stops as blocked
    occlusion: Literal["avoid", "accept", "both"] = "both"   # avoid it, estimate hidden points, or both
    estimator: Literal["euler", "rk4", "abm", "bdf"] = "rk4"   # the hidden points' integration scheme
    max_estimate_age_s: float = 10.0    # s: a hidden point's estimate is trusted this long
    reanchor_warn_px: float = 10.0  # px: a re-seen point's jump from its estimate that is warned about
    dead_time_s: float = 0.0        # the sensing-to-actuation delay the controller predicts over (predictor)
    motor_deadband: float = 0.0     # rad/s: a shaft speed asked for below it is sent at it (deadband)
    pan_backlash: float = 0.0       # rad: the pan's play, taken up when its command reverses (backlash)
    vs_damping: float = 0.0         # eq. 5's C as a damped least-squares inverse (laws.combination_matrix)
    desired_features: Literal["model", "taught"] = "model"   # s*: the believed camera's projection, or taught

    def __post_init__(self) -> None:
        for n in ("lambda_vs", "lambda_oa", "lambda_ob", "beta_oa", "beta_ob", "k", "v_r",
                  "leave_tolerance", "d_occ_min_px", "d_safe", "barrier_gamma", "blocked_after_s", "max_estimate_age_s",
                  "reanchor_warn_px"):
            _positive(n, getattr(self, n))
        for n in ("D_minus", "D_0", "D_plus", "d_minus", "d_0", "d_plus"):
            _positive(n, getattr(self, n))
        if not (self.D_minus < self.D_0 < self.D_plus):
            raise ParameterError(
                "D_minus/D_0/D_plus",
                f"need D- < D0 < D+, got {self.D_minus}, {self.D_0}, {self.D_plus}")
        if not (self.d_minus < self.d_0 < self.d_plus):
            raise ParameterError(
                "d_minus/d_0/d_plus",
                f"need d- < d0 < d+, got {self.d_minus}, {self.d_0}, {self.d_plus}")
        if self.d_occ_min_px >= self.D_minus:
            raise ParameterError("d_occ_min_px", "saturation distance must be below D-")
        if self.interaction not in INTERACTIONS:
            raise ParameterError("interaction", f"must be one of {INTERACTIONS}, got {self.interaction!r}")
        if self.d_safe >= self.d_minus:
            raise ParameterError("d_safe", f"the barrier's distance must lie inside ξ− (below d- = {self.d_minus}), "
                                 f"got {self.d_safe}")
        if self.clutter not in CLUTTER:
            raise ParameterError("clutter", f"must be one of {CLUTTER}, got {self.clutter!r}")
        if self.occlusion not in OCCLUSION:
            raise ParameterError("occlusion", f"must be one of {OCCLUSION}, got {self.occlusion!r}")
        if self.estimator not in ESTIMATORS:
            raise ParameterError("estimator", f"must be one of {ESTIMATORS}, got {self.estimator!r}")
        for n in ("dead_time_s", "motor_deadband", "pan_backlash", "vs_damping"):
            if not (math.isfinite(getattr(self, n)) and getattr(self, n) >= 0):
                raise ParameterError(n, f"must be >= 0, got {getattr(self, n)}")
        if self.desired_features not in DESIRED_FEATURES:
            raise ParameterError("desired_features", f"must be one of {DESIRED_FEATURES}, got {self.desired_features!r}")

    def check_period(self, Ts: float) -> None:
        """The keys that depend on the sampling period ``Ts`` (s)."""
        _positive("Ts", Ts)
        if self.max_estimate_age_s < Ts:
            raise ParameterError("max_estimate_age_s", f"must be at least one period (Ts = {Ts} s), got "
                                 f"{self.max_estimate_age_s}")
        if self.barrier_gamma * Ts >= 1.0:
            raise ParameterError("barrier_gamma", f"γ·Ts must be < 1 (a period's step would cross d_safe), got "
                                 f"{self.barrier_gamma}·{Ts}")
