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
    """The sent command's saturation: velocity and acceleration bounds of the base
    (v forward, ω turning) and of the pan platform relative to it (ϖ)."""

    v_max: float            # m/s: |v|
    omega_max: float        # rad/s: |ω|
    varpi_max: float        # rad/s: |ϖ|
    dv_max: float           # m/s²: v's change per second
    domega_max: float       # rad/s²: ω's change per second
    dvarpi_max: float       # rad/s²: ϖ's change per second

    def __post_init__(self) -> None:
        for n in ("v_max", "omega_max", "varpi_max", "dv_max", "domega_max", "dvarpi_max"):
            _positive(n, getattr(self, n))


INTERACTIONS = ("desired", "current", "mean")
CLUTTER = ("paper", "barrier")
OCCLUSION = ("avoid", "accept", "both")
ESTIMATORS = ("euler", "rk4", "abm", "bdf")      # harness.control.estimation.SCHEMES
DESIRED_FEATURES = ("model", "taught")           # s* (harness.run.desired_features)
OCCLUDERS = ("depth", "sonar")                   # the occluder's source (harness.perception.Perception)


@dataclass(frozen=True)
class ControlParams:
    """The controller's gains and thresholds (section III of the paper), the keys of
    controller.yaml: D± in pixels of the image, d± in metres from M. The period Ts is
    the scenario's, given to the controller beside them (``check_period`` checks the
    keys that depend on it)."""

    lambda_vs: float        # 1/s: the visual servoing gain λ_vs (eq. 7)
    lambda_oa: float        # 1/s: the occlusion avoidance gain λ_oa (eq. 8, 13)
    lambda_ob: float        # 1/s: the obstacle avoidance gain λ_ob (eq. 16-17)
    beta_oa: float          # β_oa: the weight of the occlusion avoidance's secondary task, the servoing (eq. 13)
    beta_ob: float          # β_ob: the weight of the obstacle avoidance's secondary task, the occlusion (eq. 16-17)
    k: float                # the gain on α in the obstacle avoidance's task e_av = (l − v_r t, δ + kα) (eq. 15)
    v_r: float              # m/s: the reference speed along the obstacle, l_ref = v_r t (eq. 15)
    D_minus: float          # px: D−, the target-to-occluder distance d_occ (eq. 10) below which μ_oa is 1
    D_0: float              # px: D0, the d_occ below which μ_oa rises from 0; D− < D0 < D+
    D_plus: float           # px: D+, the d_occ at which μ_oa is back to 0 after an avoidance
    d_minus: float          # m: d−, the distance from M to an obstacle below which μ_ob is 1 (ξ−)
    d_0: float              # m: d0, the distance below which μ_ob rises from 0 (ξ0); d− < d0 < d+
    d_plus: float           # m: d+, beyond which an obstacle is not modelled (ξ+)
    interaction: Literal["desired", "current", "mean"] = "desired"  # C = L_red⁺ (eq. 5) at s*, at s, or the mean
    leave_tolerance: float = 0.02   # rad: θ = θ_pl, the obstacle avoidance's leaving condition, within it
    d_occ_min_px: float = 1.0       # px: e_occ's saturation distance, below D−
    clutter: Literal["paper", "barrier"] = "barrier"    # the paper's law alone, or a barrier on every
                                                        # obstacle within d+ (docs/clutter.md)
    d_safe: float = 0.36            # m from M: the barrier's distance, inside ξ− and clear of the footprint
    d_safe_echo: float = 0.335      # m from M: the barrier's distance from the sonar's echoes (a surface heard,
                                    # not a fitted circle: the footprint's reach and the margin alone)
    barrier_gamma: float = 2.0      # 1/s: the barrier's rate γ (ḋ ≥ −γ (d − d_safe)); γ·Ts < 1
    blocked_after_s: float = 5.0    # s the barrier may hold the base still before the run ends blocked
    occlusion: Literal["avoid", "accept", "both"] = "both"  # avoid occlusions (the paper), accept them and
                                                            # estimate the hidden points, or both
                                                            # (docs/occlusions.md)
    estimator: Literal["euler", "rk4", "abm", "bdf"] = "rk4"   # the scheme integrating the hidden points
    max_estimate_age_s: float = 10.0    # s: an older estimate stops the robot (stopped_by: target_lost)
    reanchor_warn_px: float = 10.0      # px: a larger estimate-to-measurement jump is listed in summary.json
    dead_time_s: float = 0.0        # s: the controller acts on the state predicted this far ahead; 0: none
    motor_deadband: float = 0.0     # rad/s: a shaft speed asked for below it is sent in whole periods at
                                    # it, its mean the request; 0: none
    pan_backlash: float = 0.0       # rad: the pan's play, taken up when its command reverses; 0: none
    vs_damping: float = 0.0         # μ: eq. 5's C as the damped least-squares inverse of L_red; 0: L_red⁺
    desired_features: Literal["model", "taught"] = "model"  # s*: the target projected at the desired pose
                                                            # (model), or as the camera measures it there
                                                            # (taught; simulated backends only)
    occluders: Literal["depth", "sonar"] = "depth"  # the occluder's borders and depths (eq. 8-13) from the
                                                    # depth image, or from the sonar's tracked obstacles
                                                    # projected into the image (a camera without depth)

    def __post_init__(self) -> None:
        for n in ("lambda_vs", "lambda_oa", "lambda_ob", "beta_oa", "beta_ob", "k", "v_r",
                  "leave_tolerance", "d_occ_min_px", "d_safe", "d_safe_echo", "barrier_gamma", "blocked_after_s", "max_estimate_age_s",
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
        if self.d_safe_echo > self.d_safe:
            raise ParameterError("d_safe_echo", f"the echoes' distance must not exceed d_safe = {self.d_safe}, "
                                 f"got {self.d_safe_echo}")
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
        if self.occluders not in OCCLUDERS:
            raise ParameterError("occluders", f"must be one of {OCCLUDERS}, got {self.occluders!r}")

    def check_period(self, Ts: float) -> None:
        """The keys that depend on the sampling period ``Ts`` (s)."""
        _positive("Ts", Ts)
        if self.max_estimate_age_s < Ts:
            raise ParameterError("max_estimate_age_s", f"must be at least one period (Ts = {Ts} s), got "
                                 f"{self.max_estimate_age_s}")
        if self.barrier_gamma * Ts >= 1.0:
            raise ParameterError("barrier_gamma", f"γ·Ts must be < 1 (a period's step would cross d_safe), got "
                                 f"{self.barrier_gamma}·{Ts}")
