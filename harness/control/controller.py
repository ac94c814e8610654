"""One control period of the paper's global controller: perception in, q̇ out."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from harness.control import laws
from harness.control.barrier import apply_barrier, point_bounds, v_bounds
from harness.control.backlash import BacklashCompensator
from harness.control.deadband import DeadbandCompensator
from harness.control.estimation import FeatureEstimate, FeatureEstimator, board_model
from harness.control.geometry import J_red, L_red, stack_features
from harness.control.errors import ParameterError
from harness.control.params import ControlParams, Intrinsics, Limits, RobotGeometry
from harness.control.predictor import DeadTimePredictor
from harness.control.supervisor import Supervisor, blend


@dataclass(frozen=True)
class Occluder:
    """Borders of the occluding object in the image (normalized ordinates, Y_minus <
    Y_plus) and the depths in F_C of the points they are the image of."""

    Y_minus: float
    Y_plus: float
    z_minus: float
    z_plus: float


@dataclass(frozen=True)
class ObstacleModel:
    """Local model of the closest obstacle (section III-C, fig. 4).

    d_av: distance from M to the closest point Q; normal_angle: direction of Q→M
    in the robot frame (rad); radius: curvature radius at Q (inf for a flat wall);
    sigma: +1 for a convex obstacle, −1 for a concave one.
    """

    d_av: float
    normal_angle: float
    radius: float
    sigma: int = 1


@dataclass(frozen=True)
class ControlInput:
    t: float
    X: np.ndarray          # (4,) paper convention, nan where the point is not seen
    Y: np.ndarray
    z: np.ndarray
    phi: float             # θ_pl − θ from the pan encoder
    l: float               # curvilinear abscissa from odometry
    occluder: Occluder | None = None
    obstacle: ObstacleModel | None = None      # the closest: the paper's local model
    obstacles: tuple = ()                      # every obstacle perceived (ObstacleModel), closest first
    heading: float = math.nan                  # odometry: the base's heading turned since the start (rad)
    fault: str | None = None                   # perception failed this period: the robot stops
    echoes: np.ndarray | None = None           # (N, 2) the sonar's echoes as points, robot frame: the barrier's too


@dataclass
class ControlOutput:
    command: np.ndarray
    qdot_vs: np.ndarray | None
    qdot_oa: np.ndarray | None
    qdot_ob: np.ndarray | None
    mu_oa: float
    mu_ob: float
    occlu: bool
    avoid: bool
    leave: bool
    d_occ_px: float
    d_bord_px: float
    d_av: float
    alpha: float
    visible: int
    lost: bool
    e_vs: np.ndarray | None = field(default=None)
    fault: str | None = None
    n_obstacles: int = 0       # obstacles within d+
    d_av2: float = math.nan    # the second-closest one's d_av (m)
    barrier: bool = False      # the clutter barrier changed v this period
    blocked: bool = False      # the barrier has held the base still for blocked_after_s: stop
    estimated: np.ndarray | None = None   # (4,) the point was estimated, not measured (occlusion accept/both)
    age_s: np.ndarray | None = None       # (4,) seconds since each point was last measured
    X_used: np.ndarray | None = None      # the features the control law ran on (measured or estimated)
    Y_used: np.ndarray | None = None
    reanchor_px: float = math.nan         # the largest estimate-to-measurement jump of a point seen again
    target_lost: bool = False             # an estimate passed max_estimate_age_s: the run stops
    target_unseen: bool = False           # a point never seen and not placeable from the board: the run stops
    command_platform: np.ndarray | None = None   # pan backlash compensation: the command less the play's take-up


BLOCKED_V = 0.01      # m/s: below it a barrier-held base counts as held still


class Controller:
    """The paper's controller with its hysteresis state; ``step`` once per period.

    s* (``X_star``, ``Y_star``) and the desired depths ``z_star`` follow from the
    desired camera pose. Commands are saturated in velocity (uniform scaling),
    then in acceleration per axis.
    """

    def __init__(self, params: ControlParams, geom: RobotGeometry, intr: Intrinsics, limits: Limits,
                 X_star, Y_star, z_star, Ts: float):
        params.check_period(Ts)
        self.p, self.geom, self.intr, self.limits, self.Ts = params, geom, intr, limits, Ts
        self.X_star = np.asarray(X_star, float)
        self.Y_star = np.asarray(Y_star, float)
        self.z_star = np.asarray(z_star, float)
        self.s_star = stack_features(self.X_star, self.Y_star)
        f = intr.fx  # Y is the horizontal ordinate: pixel distances along u scale with f_x
        self.f = f
        self.D_plus = params.D_plus / f
        self.d_min = params.d_occ_min_px / f
        self.supervisor = Supervisor(params.D_minus / f, params.D_0 / f, params.D_plus / f,
                                     params.d_minus, params.d_0, params.d_plus)
        self._C_desired = laws.combination_matrix("desired", None, None, None,
                                                  self.X_star, self.Y_star, self.z_star, params.vs_damping)
        self._vmax = np.array([limits.v_max, limits.omega_max, limits.varpi_max])
        self._amax = np.array([limits.dv_max, limits.domega_max, limits.dvarpi_max]) * Ts
        self.estimator = (FeatureEstimator(params.estimator, geom, Ts, self.X_star.size)
                          if params.occlusion != "avoid" else None)
        self.predictor = DeadTimePredictor(params.dead_time_s, Ts, geom) if params.dead_time_s > 0 else None
        if params.motor_deadband > 0 and not (geom.wheel_radius > 0 and geom.wheel_separation > 0):
            raise ParameterError("motor_deadband", "the compensation needs the wheels' radius and separation "
                                 "(RobotGeometry.wheel_radius, wheel_separation)")
        self.deadband = (DeadbandCompensator(params.motor_deadband, geom.wheel_radius, geom.wheel_separation,
                                             Ts) if params.motor_deadband > 0 else None)
        self.backlash = (BacklashCompensator(params.pan_backlash, Ts, limits.varpi_max)
                         if params.pan_backlash > 0 else None)
        self.reset()

    def reset(self) -> None:
        self.supervisor.reset()
        self.prev_command = np.zeros(3)
        self._prev_mu_ob = 0.0
        self._sense = 1
        self._l_ref0 = 0.0
        self._t0 = 0.0
        self._held_s = 0.0       # the barrier has held v at 0 this long (s)
        self._turned = 0.0       # the base's turn since obstacles came within d+ (rad)
        self._odo: tuple | None = None    # (t, l, heading, φ) of the last period: the motion applied since
        self._seen_ever: np.ndarray | None = None    # occlusion avoid: each point seen at least once
        if self.estimator is not None:
            self.estimator.reset()
        if self.predictor is not None:
            self.predictor.reset()
        if self.deadband is not None:
            self.deadband.reset()
        if self.backlash is not None:
            self.backlash.reset()

    # -- helpers ---------------------------------------------------------------

    def saturate(self, q: np.ndarray) -> np.ndarray:
        """Velocity bounds by uniform scaling (keeps the direction eq. 18 asks for,
        which is what keeps the target in view), then acceleration bounds per axis."""
        ratio = float((np.abs(q) / self._vmax).max())
        if ratio > 1.0:
            q = q / ratio
        # np.clip's value, without its wrapper (whose dispatch costs more than the clip of
        # three values): q is finite and the bounds non-zero, so min(max(·)) picks the same values
        return self.prev_command + np.minimum(np.maximum(q - self.prev_command, -self._amax), self._amax)

    def _leave_condition(self, phi: float) -> bool:
        """θ = θ_pl reached or passed in the sense of the avoidance motion.

        Following ξ0 clockwise (sense +1) turns the base right, so φ = θ_pl − θ goes
        from negative to positive as θ passes θ_pl; counter-clockwise the other way.
        Testing sense·φ ≥ −tolerance catches the crossing between two samples and a
        base that already heads past the camera when AVOID is raised; a point test
        of θ = θ_pl misses both, and the robot then circles the obstacle for ever.
        The supervisor uses it only while AVOID."""
        return self._sense * laws.wrap(phi) >= -self.p.leave_tolerance

    def stop_output(self, visible: int, fault: str | None = None) -> ControlOutput:
        self.prev_command = np.zeros(3)
        st = self.supervisor.state
        return ControlOutput(np.zeros(3), None, None, None, 0.0, 0.0, st.OCCLU, st.AVOID, st.LEAVE,
                             math.nan, math.nan, math.nan, math.nan, visible, True, None, fault)

    # -- one period --------------------------------------------------------------

    def step(self, inp: ControlInput) -> ControlOutput:
        """One period: on the input as read, or, with a dead time to compensate
        (``dead_time_s``, harness.control.predictor), on its prediction at t + d."""
        if self.predictor is None:
            return self._period(inp)
        out = self._period(self.predictor.predict(inp))
        # the platform's motion, without the play's take-up (harness.control.backlash)
        self.predictor.record(inp.t, out.command if out.command_platform is None else out.command_platform)
        return out

    def _period(self, inp: ControlInput) -> ControlOutput:
        """One period's law. Numerical breakdowns (degenerate inputs such as a depth near 0
        or M inside an obstacle) give a zero command and a ``fault``, never inf/NaN; so
        does a period whose perception failed (``inp.fault``)."""
        if inp.fault is not None:
            out = self.stop_output(0, inp.fault)
            out.lost = False
            return out
        try:
            with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
                return self._step(inp)
        except (ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:
            X = np.asarray(inp.X, float)
            visible = int(np.count_nonzero(np.isfinite(X)))
            out = self.stop_output(visible, f"numerical fault: {type(exc).__name__}: {exc}")
            out.lost = False
            return out

    @functools.cached_property
    def board(self) -> np.ndarray:
        """(N, 3) the target points in the desired camera frame F_C*, from s* and z*:
        the board's known geometry, which places a point never seen (estimation.place_from_board)."""
        return board_model(self.X_star, self.Y_star, self.z_star)

    def _estimate(self, inp: ControlInput, X, Y, z) -> tuple[FeatureEstimate | None, ControlOutput | None]:
        """The features with the hidden ones estimated (occlusion accept/both), a point
        never seen placed from the board's geometry and the seen points, or the output
        that stops the robot: a point never seen that the seen points cannot place
        (fewer than 2, or on one vertical line: target_unseen), or an estimate older
        than max_estimate_age_s (target_lost)."""
        est = self.estimator.update(inp.t, X, Y, z, float(inp.phi), self._applied(inp), self.board)
        visible = int(np.count_nonzero(~est.estimated & np.isfinite(est.X)))
        if not np.isfinite(est.X).all() and not est.dropped.any():
            out = self.stop_output(visible)          # nothing to estimate it from: waiting would not help
            out.target_unseen, out.estimated, out.age_s = True, est.estimated, est.age
            return est, out
        if est.dropped.any() or float(est.age.max()) > self.p.max_estimate_age_s + 1e-9:
            # too old, or an estimate that left the model's domain (the point behind the camera)
            out = self.stop_output(visible)
            out.target_lost, out.estimated, out.age_s = True, est.estimated, est.age
            return est, out
        return est, None

    def _hidden_stop(self, visible: int, ok: np.ndarray) -> ControlOutput:
        """The paper's stop on a hidden point (occlusion avoid): a point never seen
        since the start ends the run at once (target_unseen; standing still will not
        show it), one lost later stops the robot as the paper's controller does."""
        out = self.stop_output(visible)
        if self.estimator is None:
            self._seen_ever = ok if self._seen_ever is None else self._seen_ever | ok
            out.target_unseen = not bool(self._seen_ever.all())
        return out

    def _applied(self, inp: ControlInput) -> np.ndarray:
        """q̇ as applied over the last period: the odometry's increments of l, θ and φ
        over the period's length where the backend gives them (latency, the wheels'
        dynamics and the acceleration limits included), else the last command sent."""
        odo = (float(inp.t), float(inp.l), float(inp.heading), float(inp.phi))
        last, self._odo = self._odo, odo
        if last is None or not all(map(math.isfinite, odo + last)) or odo[0] <= last[0]:
            return self.prev_command
        dt = odo[0] - last[0]
        return np.array([odo[1] - last[1], laws.wrap(odo[2] - last[2]), laws.wrap(odo[3] - last[3])]) / dt

    def _reanchor_px(self, est: FeatureEstimate, X, Y) -> float:
        """The largest jump (px) between a re-appearing point's estimate and its measurement."""
        if not np.isfinite(est.prior[:, 0]).any():
            return math.nan
        d = np.hypot(self.intr.fy * (est.prior[:, 0] - X), self.intr.fx * (est.prior[:, 1] - Y))
        return float(np.fmax.reduce(d))          # np.nanmax's own reduction, without its wrapper

    def _step(self, inp: ControlInput) -> ControlOutput:
        p, geom = self.p, self.geom
        X = np.asarray(inp.X, float)
        Y = np.asarray(inp.Y, float)
        z = np.asarray(inp.z, float)
        if X.size != self.X_star.size:
            return self.stop_output(int(np.count_nonzero(np.isfinite(X))))
        est = None
        if self.estimator is not None:
            est, stop = self._estimate(inp, X, Y, z)
            if stop is not None:
                return stop
            jump = self._reanchor_px(est, X, Y)
            X, Y, z = est.X, est.Y, est.z
        ok = np.isfinite(X) & np.isfinite(Y) & np.isfinite(z) & (z > 0)
        visible = int(np.count_nonzero(ok)) if est is None else int(np.count_nonzero(~est.estimated))
        if not ok.all():
            return self._hidden_stop(visible, ok)
        self._seen_ever = ok         # every point seen: a later stop on a hidden one is the paper's
        # occlusion: accept, or both while a point is hidden (the avoidance failed): no
        # occlusion avoidance; the law runs on the estimates
        estimating = est is not None and bool(est.estimated.any())
        avoid_occ = p.occlusion == "avoid" or (p.occlusion == "both" and not estimating)
        phi = float(inp.phi)
        J = J_red(phi, geom)
        s = stack_features(X, Y)

        # A. visual servoing
        if p.interaction == "desired":
            C = self._C_desired
        else:
            C = laws.combination_matrix(p.interaction, X, Y, z, self.X_star, self.Y_star, self.z_star,
                                        p.vs_damping)
        e_vs = laws.e_vs(C, s, self.s_star)
        q_vs = laws.qdot_vs(e_vs, phi, geom, p.lambda_vs)

        # B. occlusion avoidance
        occ = inp.occluder
        if occ is not None and not all(map(math.isfinite, (occ.Y_minus, occ.Y_plus, occ.z_minus, occ.z_plus))):
            occ = None
        if occ is not None and (occ.z_minus <= 0 or occ.z_plus <= 0):
            occ = None
        if estimating:
            # the occlusion is accepted: h_occ keeps the estimated points off the image
            # sides only (points inside the occluder's silhouette sit at d_occ = 0, where
            # its gradient, saturated, swings the pan from one border to the other)
            occ = None
        # an estimate may lie beyond an image side: there it counts as half a pixel inside
        # it, so that h_occ's gradient (signed by which side of it the point lies) brings it back
        inset = 0.5 / self.f
        Y_img = np.clip(Y, self.intr.Y_min + inset, self.intr.Y_max - inset) if estimating else Y
        og = laws.occlusion_geometry(Y_img, z, occ, self.intr.Y_min, self.intr.Y_max)
        st = self.supervisor.state
        q_oa = None
        if avoid_occ and (og.occluder or st.OCCLU):
            L = L_red(X, Y, z)
            W = laws.W_occ(og, J, self.D_plus, self.d_min)
            q_oa = laws.qdot_oa(W, laws.e_occ(og, self.D_plus, self.d_min),
                                laws.g_s(s, self.s_star, L, J), p.beta_oa, p.lambda_oa)

        # C. obstacle avoidance
        near = self._near(inp)
        obs = self._followed(near) if p.clutter == "barrier" and near else inp.obstacle
        q_ob, d_av, alpha, ag, e_ob = None, math.inf, math.nan, None, None
        if obs is not None and math.isfinite(obs.d_av) and obs.d_av <= p.d_plus and math.isfinite(obs.normal_angle):
            d_av = float(obs.d_av)
            if self._prev_mu_ob == 0.0:   # not yet acting: keep sense and e_av in steady state
                self._sense = laws.choose_sense(obs.normal_angle, phi)
                self._t0 = inp.t
                self._l_ref0 = inp.l + p.v_r / p.lambda_ob
            radius = obs.radius if obs.radius > 0 else math.inf
            ag = laws.avoidance_geometry(d_av, obs.normal_angle, radius, self._sense, p.d_0, obs.sigma)
            alpha = ag.alpha
            l_ref = self._l_ref0 + p.v_r * (inp.t - self._t0)
            # e_av's reference waits for l (anti-windup)
            l_ref = min(l_ref, inp.l + p.v_r / p.lambda_ob)
            self._l_ref0 = l_ref - p.v_r * (inp.t - self._t0)
            e_ob = laws.e_av(inp.l, l_ref, ag, p.k)
            # h_occ keeps the target off both the occluder and the image side (target
            # loss): the paper's 1/d_occ when only one exists; with both, a p-norm of the
            # two barriers. Their max (p = ∞) switches the gradient's sign where they
            # cross and the pan then bangs the target between them, near enough to the
            # side to lose it under a latency; p = 8 stays smooth and keeps nearly the
            # max's value
            g = laws.g_occ(og, J, self.d_min)
            if og.occluder:
                og_b = laws.occlusion_geometry(Y_img, z, None, self.intr.Y_min, self.intr.Y_max)
                g = laws.barrier_pnorm_gradient([og.d_occ, og_b.d_occ],
                                                [g, laws.g_occ(og_b, J, self.d_min)], self.d_min)
            q_ob = laws.qdot_ob(laws.W_av(ag, p.k), e_ob, g, p.beta_ob, p.lambda_ob)

        # D. supervisor and eq. 18
        leave = self._leave_condition(phi)
        if p.clutter == "barrier" and near:
            d_av = near[0].d_av      # μ_ob and the trace from the closest, whichever obstacle eq. 16 follows
        mu_ob = self.supervisor.mu_ob(d_av, leave)
        if not avoid_occ:
            mu_oa = 0.0
            st.OCCLU, st.D_leave = False, None       # seen again, the supervisor starts afresh
        elif og.occluder:
            mu_oa = self.supervisor.mu_oa(og.d_occ, og.d_bord, True)
        else:
            mu_oa = self.supervisor.mu_oa(og.d_occ, 0.0, False)
        self._prev_mu_ob = mu_ob
        zero = np.zeros(3)
        q = blend(mu_oa, mu_ob, q_vs, q_oa if q_oa is not None else zero, q_ob if q_ob is not None else zero)
        fault = None
        if not np.isfinite(q).all():
            q, fault = zero, "non-finite command replaced by zero"
        echoes = inp.echoes if inp.echoes is not None and len(inp.echoes) else None
        if p.clutter == "barrier" and (near or echoes is not None):
            q = self._barrier_law(q, near, echoes, mu_ob, ag, q_ob, e_ob)
        cmd = self.saturate(q)
        if self.deadband is not None:
            cmd = self.deadband(cmd)
        barrier = blocked = False
        if p.clutter == "barrier":
            if near or echoes is not None:
                cmd, barrier, blocked = self._barrier(cmd, near, echoes, mu_ob)
            else:
                self._held_s = self._turned = 0.0       # nothing within d+: the episode is over
        self.prev_command = cmd
        platform = None
        if self.backlash is not None:
            platform, cmd = cmd, np.array([cmd[0], cmd[1], self.backlash(float(cmd[2]))])
        st = self.supervisor.state
        out = ControlOutput(cmd, q_vs, q_oa, q_ob, mu_oa, mu_ob, st.OCCLU, st.AVOID, st.LEAVE,
                            og.d_occ * self.f if og.occluder else math.nan,
                            og.d_bord * self.f if og.occluder else math.nan,
                            d_av, alpha, visible, False, e_vs, fault, len(near),
                            near[1].d_av if len(near) > 1 else math.nan, barrier, blocked)
        out.command_platform = platform
        if est is not None:
            out.estimated, out.age_s, out.X_used, out.Y_used, out.reanchor_px = est.estimated, est.age, X, Y, jump
        return out

    # -- the clutter extension (harness.control.barrier) -------------------------

    def _near(self, inp: ControlInput) -> list:
        """The obstacles within d+ with a usable model, closest first."""
        obs = inp.obstacles or ((inp.obstacle,) if inp.obstacle is not None else ())
        near = [o for o in obs if math.isfinite(o.d_av) and math.isfinite(o.normal_angle) and o.d_av <= self.p.d_plus]
        return sorted(near, key=lambda o: o.d_av)

    def _followed(self, near: list):
        """The obstacle eq. 14-17 act on: the closest (the paper's), unless the
        barrier would hold the last command's v back for another one; then the one
        that binds hardest. Following
        ξ0 of A into B's envelope, B's barrier stops the base while A's law, already
        tangent to A, asks for no turn: a deadlock. Handing the law to B keeps the
        sense of motion (latched for the episode) and turns the base along B, around
        the group on the same side."""
        v = float(self.prev_command[0])
        if v <= 0.0 or len(near) == 1:
            return near[0]
        hi, i = min((v_bounds([o], self.p.d_safe, self.p.barrier_gamma)[1], i) for i, o in enumerate(near))
        return near[i] if hi < v else near[0]

    def _barrier_law(self, q: np.ndarray, near: list, echoes, mu_ob: float, ag, q_ob, e_ob) -> np.ndarray:
        """Eq. 18's q with v clipped by the barrier, and the avoidance law re-solved
        for ω at that v. Eq. 16 turns the base through v as much as through ω
        (ė_av,2 = (sin α + kχ cos α) v + sense·k·ω, W_av's second row): with v
        clipped, the law's own ω no longer brings the base tangent to ξ0 and the base
        stalls facing the obstacle. So the avoidance law's share (μ_ob) of ω becomes
        the ω that gives ė_av,2 = −λ_ob e_av,2 at the clipped v, and ϖ changes by the
        opposite, which keeps the camera's direction θ_pl (θ̇_pl = ω + ϖ) and with it
        the target in view. Only a base slowed down (0 ≤ v < eq. 18's) is re-solved:
        one the barrier leaves backing away keeps eq. 18's ω."""
        p = self.p
        res = apply_barrier(float(q[0]), near, p.d_safe, p.barrier_gamma, echoes, p.d_safe_echo)
        if not res.active:
            return q
        slowed = 0.0 <= res.v < q[0]          # held back, not driven backwards out of d_safe
        q = q.copy()
        q[0] = res.v
        if slowed and ag is not None and q_ob is not None and mu_ob > 0.0:
            gain = math.sin(ag.alpha) + p.k * ag.chi * math.cos(ag.alpha)
            omega = (-p.lambda_ob * e_ob[1] - gain * res.v) / (ag.sense * p.k)
            dw = mu_ob * (omega - q_ob[1])
            q[1] += dw
            q[2] -= dw
        return q

    def _barrier(self, cmd: np.ndarray, near: list, echoes, mu_ob: float) -> tuple[np.ndarray, bool, bool]:
        """The saturated command's v clipped by the barrier once more (the
        acceleration bound may have kept it above: safety before comfort), and
        whether the robot is blocked: the desired pose cannot be reached without
        entering d_safe. Blocked is the barrier holding v at 0 for
        ``blocked_after_s``, or the base having turned a full circle while avoiding
        (μ_ob > 0 or the barrier acting; the paper's avoidance of one obstacle turns
        it by less than π): circling an obstacle or a ring of them. A blocked robot
        is commanded to zero."""
        p = self.p
        res = apply_barrier(float(cmd[0]), near, p.d_safe, p.barrier_gamma, echoes, p.d_safe_echo)
        held_back = res.active or self._pre_clipped(cmd, near, echoes)
        if res.active:
            cmd = cmd.copy()
            cmd[0] = min(max(res.v, -self._vmax[0]), self._vmax[0])     # the wheels' limit wins
        held = held_back and abs(cmd[0]) < BLOCKED_V
        self._held_s = self._held_s + self.Ts if held else 0.0
        # the turn of one avoidance episode: it ends when neither the barrier nor eq. 16 acts
        self._turned = self._turned + float(cmd[1]) * self.Ts if (held_back or mu_ob > 0.0) else 0.0
        if self._held_s >= p.blocked_after_s - 1e-9 or abs(self._turned) >= 2.0 * math.pi:
            return np.zeros(3), True, True
        return cmd, held_back, False

    def _pre_clipped(self, cmd: np.ndarray, near: list, echoes) -> bool:
        """The barrier binds at the command's v (it clipped eq. 18's q before the
        saturation, which then met it exactly)."""
        lo, hi = v_bounds(near, self.p.d_safe, self.p.barrier_gamma)
        if echoes is not None:
            plo, phi = point_bounds(echoes, self.p.d_safe_echo, self.p.barrier_gamma)
            lo, hi = max(lo, plo), min(hi, phi)
        return cmd[0] >= hi - 1e-9 or cmd[0] <= lo + 1e-9
