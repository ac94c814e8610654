"""Dead-time compensation: the controller's inputs predicted over the known dead time.

A command computed from the sensors read at t reaches the motors at t + d (camera
capture, compute, the CAN lead: controller.yaml ``dead_time_s``). Computed from the
state at t, it acts on a state the robot has already left; with d near two periods
the loop of eq. 18 loses its margin. As a Smith predictor does,
the controller therefore acts on the state at t + d, predicted from the reading at t
and the commands already sent that take effect over [t, t + d]:

- the target points (X, Y, z) and the occluder's borders by the interaction model
  of eq. 3-4 and its depth row (harness.control.estimation.rates), RK4 per segment;
- φ, l and the heading by eq. 1 (φ̇ = ϖ, l̇ = v, θ̇ = ω);
- each obstacle's local model (d_av, normal angle) by moving its centre of
  curvature (a wall: its line) into the robot frame at t + d (unicycle motion, eq. 1).

A command sent at t_j takes effect at t_j + d, so over [t, t + d] the active command
is the one of the latest t_j ≤ τ − d: the commands of (t − d − Ts, t). With d = 0
nothing is predicted (the input is returned as it is).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np

from harness.control.laws import wrap
from harness.control.params import RobotGeometry

RK4_STEP_S = 0.15       # s: the longest RK4 step of the feature prediction (1e-8 of the exact features)


def _screw(phi: float, q: np.ndarray, geom: RobotGeometry) -> tuple[float, float, float]:
    """T_red = J_red(φ) q̇ (eq. 2), in scalars: the prediction's inner loop."""
    s, c = math.sin(phi), math.cos(phi)
    v, w, p = float(q[0]), float(q[1]), float(q[2])
    return (-s * v + (geom.Dx * c + geom.a) * w + geom.a * p,
            c * v + (geom.Dx * s - geom.b) * w - geom.b * p,
            -w - p)


def _point_rates(P: np.ndarray, T: tuple[float, float, float]) -> np.ndarray:
    """(Ẋ, Ẏ, ż) of the rows of P under the camera screw T (estimation.rates' model)."""
    Vy, Vz, Wx = T
    X, Y, z = P[:, 0], P[:, 1], P[:, 2]
    return np.column_stack([X * Vz / z + X * Y * Wx, -Vy / z + Y * Vz / z + (1.0 + Y * Y) * Wx, -Vz - z * Y * Wx])


def _rk4(P: np.ndarray, phi: float, q: np.ndarray, h: float, geom: RobotGeometry) -> np.ndarray:
    """(X, Y, z) rows after ``h`` under the constant q̇ (φ advances with ϖ): classical
    RK4 on estimation.rates' model, the screw evaluated once per stage time."""
    T0, Th, T1 = (_screw(phi + f * h * float(q[2]), q, geom) for f in (0.0, 0.5, 1.0))
    k1 = _point_rates(P, T0)
    k2 = _point_rates(P + 0.5 * h * k1, Th)
    k3 = _point_rates(P + 0.5 * h * k2, Th)
    k4 = _point_rates(P + h * k3, T1)
    return P + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def base_motion(v: float, omega: float, h: float) -> tuple[float, float, float]:
    """(dx, dy, dθ) of M in the robot frame at the segment's start (exact arc, eq. 1)."""
    dth = omega * h
    if abs(dth) < 1e-9:
        return v * h, 0.0, dth
    rho = v / omega
    return rho * math.sin(dth), rho * (1.0 - math.cos(dth)), dth


def move_obstacle(ob, dx: float, dy: float, dth: float):
    """The ObstacleModel seen from M moved by (dx, dy, dθ) in its own frame.
    ``normal_angle`` is the direction Q→M; a cylinder's centre lies (d_av + R) beyond
    Q along its opposite, a wall's line is fixed by Q and that normal."""
    n = ob.normal_angle
    c, s = math.cos(n), math.sin(n)
    if not math.isfinite(ob.radius):
        return replace(ob, d_av=ob.d_av + dx * c + dy * s, normal_angle=wrap(n - dth))
    reach = ob.d_av + ob.radius
    cx, cy = -reach * c - dx, -reach * s - dy                  # the centre from the moved M, old axes
    ct, st = math.cos(dth), math.sin(dth)
    cx, cy = ct * cx + st * cy, -st * cx + ct * cy             # into the moved frame
    return replace(ob, d_av=math.hypot(cx, cy) - ob.radius, normal_angle=math.atan2(-cy, -cx))


class DeadTimePredictor:
    """Keeps the commands sent and predicts a ControlInput ``dead_time`` ahead."""

    def __init__(self, dead_time: float, Ts: float, geom: RobotGeometry):
        self.d, self.Ts, self.geom = float(dead_time), float(Ts), geom
        self.sent: deque = deque()          # (t computed, command), oldest first

    def reset(self) -> None:
        self.sent.clear()

    def record(self, t: float, command: np.ndarray) -> None:
        self.sent.append((float(t), np.array(command, float)))
        while len(self.sent) > 1 and self.sent[1][0] <= t - self.d - 1e-9:
            self.sent.popleft()             # the oldest is needed only while it is the active one

    def segments(self, t: float) -> list[tuple[float, np.ndarray]]:
        """(duration, command) over [t, t + d]: each sent command from when it lands."""
        active = np.zeros(3)
        lands = []
        for tj, q in self.sent:
            if tj + self.d <= t + 1e-9:
                active = q
            else:
                lands.append((tj + self.d, q))
        out, tau = [], t
        for when, q in lands:
            end = min(when, t + self.d)
            if end > tau:
                out.append((end - tau, active))
                tau = end
            active = q
        if t + self.d > tau + 1e-12:
            out.append((t + self.d - tau, active))
        return out

    def predict(self, inp):
        """``inp`` as the sensors would read it at t + d."""
        if self.d <= 0.0 or inp.fault is not None:
            return inp
        P = np.column_stack([inp.X, inp.Y, inp.z]).astype(float)
        occ = inp.occluder
        if occ is not None:
            P = np.vstack([P, [[0.0, occ.Y_minus, occ.z_minus], [0.0, occ.Y_plus, occ.z_plus]]])
        phi, l, heading = float(inp.phi), float(inp.l), float(inp.heading)
        obstacles = list(inp.obstacles)
        closest = inp.obstacle
        for h, q in self.segments(float(inp.t)):
            n = max(1, math.ceil(h / RK4_STEP_S - 1e-9))
            with np.errstate(invalid="ignore"):      # a hidden point (nan) stays hidden
                for _ in range(n):
                    P = _rk4(P, phi, q, h / n, self.geom)
                    phi += q[2] * h / n
            l += q[0] * h
            heading += q[1] * h
            dx, dy, dth = base_motion(float(q[0]), float(q[1]), h)
            obstacles = [move_obstacle(o, dx, dy, dth) for o in obstacles]
            if closest is not None:
                closest = move_obstacle(closest, dx, dy, dth)
        if inp.obstacles:
            obstacles.sort(key=lambda o: o.d_av)
        k = len(inp.X)
        if occ is not None:
            occ = replace(occ, Y_minus=float(P[k, 1]), z_minus=float(P[k, 2]),
                          Y_plus=float(P[k + 1, 1]), z_plus=float(P[k + 1, 2]))
        return replace(inp, t=inp.t + self.d, X=P[:k, 0], Y=P[:k, 1], z=P[:k, 2], phi=phi, l=l, heading=heading,
                       occluder=occ, obstacle=closest, obstacles=tuple(obstacles))
