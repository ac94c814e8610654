"""The robot's imperfections around any simulated backend (harness.impairments).

``ImpairedDriver`` wraps a backend as Gymnasium wraps an environment: the loop and
the controller see the same protocol, and the backend sees a plant command and a
time step. What it adds, each only where its keys ask for it:

- **dead time and jitter**: each command takes effect ``dead_time_s`` (plus
  U[0, jitter_s]) after the sensing instant it was computed from; a period of the
  plant is split where a queued command lands, on the backend's own time grid
  (PyBullet: whole physics steps);
- **the motors**: harness.motor's velocity loop per wheel and pan (the HIL motor
  node's model), stepped on sub-steps of about 10 ms;
- **the wheels against the odometry**: the plant moves on the true wheel radii,
  track and slip; the odometry counts encoder angles on the URDF's values;
- **the pan**: backlash between the motor (whose encoder the controller reads) and
  the platform, and the URDF's end stops;
- **stale data**: camera frames dropped (the previous one again) and sonar
  readings a whole number of periods old;
- **the camera**: drivers.impaired_camera's image and pixel models, and the
  calibration error (the backend renders with the true camera, the detector and the
  controller use the scenario's).

Draws come from the wrapper's own generator (the scenario's seed, its own stream):
the backend's noise draws are those of the unimpaired run.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np

from drivers.base import Command, Driver, Observation
from drivers.errors import DriverConfigurationError
from harness import world
from harness.motor import velocity_step

MOTOR_STEP_S = 0.01        # the motors' sub-step at most: the HIL node's feedback period, as long as its τ
SETTLED = 1e-9             # rad/s: a motor this close to its target runs at it
STREAM = 29                # the wrapper's generator: SeedSequence(seed, spawn_key=(STREAM,))


def split(h: float, grid: float | None, longest: float = MOTOR_STEP_S) -> list[float]:
    """``h`` in sub-steps of at most ``longest``, each a whole number of the backend's
    ``grid`` steps (as even as whole steps allow)."""
    if grid is None:
        n = max(1, math.ceil(h / longest - 1e-9))
        return [h / n] * n
    steps = int(round(h / grid))
    n = max(1, math.ceil(steps / max(1, int(longest / grid + 1e-9))))
    k, extra = divmod(steps, n)
    return [(k + (i < extra)) * grid for i in range(n) if k + (i < extra)]


class ImpairedDriver(Driver):
    """A simulated backend with the scenario's ``impairments`` applied."""

    simulated = True

    def __init__(self, inner_cls, scenario, **options):
        if not inner_cls.simulated:
            raise DriverConfigurationError(
                f"{scenario.path}: impairments: the {inner_cls.name} backend runs on the wall clock against real "
                "motors or a bus; impairments model the robot in simulated backends (kinematic, pybullet)")
        super().__init__(scenario)
        self.imp = scenario.impairments
        self.name = inner_cls.name
        self.camera_model = None
        cam = self.imp.camera
        if cam != type(cam)():
            from drivers.impaired_camera import CameraModel
            self.camera_model = CameraModel(cam, scenario)
        true_sc = replace(scenario, impairments=None)
        if self.camera_model is not None:
            true_sc = replace(true_sc, camera=self.camera_model.true_camera)
        self.inner = inner_cls(true_sc, **options)
        self.stages = self.inner.stages
        self.output_files = inner_cls.output_files          # the backend's files (harness.run stages them)

    # -- what perception asks of the backend ------------------------------------------
    @property
    def sonar_layout(self):
        return getattr(self.inner, "sonar_layout", None)

    @property
    def distortion(self):
        """What the detector undistorts with: the calibration's belief, not the lens."""
        if self.camera_model is not None:
            return self.camera_model.believed_distortion
        return getattr(self.inner, "distortion", None)

    # -- lifecycle -------------------------------------------------------------------
    def _on_configure(self) -> None:
        self.inner.configure()
        sc = self.scenario
        a = self.imp.actuators
        r = sc.robot
        self.r, self.s = r.wheel_radius, r.wheel_separation
        self.r_true = (r.wheel_radius * (1 + a.wheel_radius_error[0]), r.wheel_radius * (1 + a.wheel_radius_error[1]))
        self.s_true = r.wheel_separation * (1 + a.wheel_separation_error)
        self.stops = None
        if a.pan_end_stops:
            from harness.urdf import load_robot_description
            lim = load_robot_description(r.urdf).pan_limits if r.urdf else None
            if lim is None or lim.stops is None:
                raise DriverConfigurationError(f"{sc.path}: impairments.actuators.pan_end_stops: the URDF's pan "
                                               "joint is continuous (it has no end stops to apply)")
            self.stops = lim.stops
        self.grid = getattr(self.inner, "time_step", None)
        self.direct = a.motor is None and a.ideal_odometry and a.pan_backlash == 0 and self.stops is None
        self.sonar_periods = int(round(self.imp.timing.sonar_age_s / sc.Ts))

    def _on_activate(self) -> None:
        self.inner.activate()
        sc = self.scenario
        self.rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(STREAM,)))
        self.t = 0.0
        self.queue: list[tuple[float, Command]] = []     # (time it takes effect, command), in order
        self.active = Command.zero()
        self.last_effect = -math.inf
        self.vel = [0.0, 0.0, 0.0]                        # motor shafts: left, right (rad/s), pan
        self.wheel_angle = [0.0, 0.0]
        self.pan_motor = self.pan_load = float(sc.start.pan)
        self._applied = Command.zero()                    # the plant's (v, ω, ϖ) over the last step
        self.prev_obs: Observation | None = None
        self.sonar_past: deque = deque(maxlen=self.sonar_periods + 1)

    def _on_deactivate(self) -> None:
        self.inner.deactivate()

    def _on_close(self) -> None:
        self.inner.close()

    # -- I/O -------------------------------------------------------------------------
    def _read(self) -> Observation:
        obs = self.inner.read()
        changes = self._odometry()
        obs = replace(obs, **changes) if changes else obs
        obs = self._camera(obs)
        return self._stale_sonar(obs)

    def _write(self, cmd: Command) -> Command:
        tm = self.imp.timing
        effect = self.t + tm.dead_time_s
        if tm.jitter_s > 0:
            effect += float(self.rng.uniform(0.0, tm.jitter_s))
        effect = max(self._on_grid(effect), self.last_effect)       # commands never overtake
        self.last_effect = effect
        if self.queue and self.queue[-1][0] == effect:
            self.queue[-1] = (effect, cmd)                           # the later of two landing together wins
        else:
            self.queue.append((effect, cmd))
        if effect <= self.t:
            self._land(self.t)
        return cmd

    def _on_grid(self, t: float) -> float:
        return t if self.grid is None else round(t / self.grid) * self.grid

    def _land(self, t: float) -> None:
        """Make active the last command that has taken effect by ``t``."""
        while self.queue and self.queue[0][0] <= t + 1e-12:
            self.active = self.queue.pop(0)[1]

    def _advance(self, dt: float) -> None:
        t_end = self.t + dt
        cuts = [t for t, _ in self.queue if self.t + 1e-12 < t < t_end - 1e-12] + [t_end]
        for seg_end in cuts:
            self._land(self.t)
            h = dt if len(cuts) == 1 else seg_end - self.t     # one segment: the period itself, to the bit
            if self.imp.actuators.motor is None:
                self._plant_step(h)
            else:
                self._motor_steps(split(h, self.grid))
            self.t = seg_end
        self._land(t_end)

    # -- the plant ---------------------------------------------------------------------
    def _motor_steps(self, steps: list[float]) -> None:
        """The segment's sub-steps; once every motor runs at its reference (the loop
        reaches it exactly), the rest of the segment is one step at that speed."""
        for i, h in enumerate(steps):
            if i and self._settled():
                self._plant_step(sum(steps[i:]))
                return
            self._plant_step(h)

    def _settled(self) -> bool:
        """Every motor within 1e-9 rad/s of its target (the loop's τ/dt division leaves
        the last bits): then it runs at the target exactly."""
        c, m = self.active, self.imp.actuators.motor
        refs = (*world.wheel_speeds(c.v, c.omega, self.r, self.s), c.varpi)
        targets = [0.0 if abs(r) < m.deadband else r for r in refs]
        if all(abs(v - r) <= SETTLED for v, r in zip(self.vel, targets)):
            self.vel = targets
            return True
        return False

    def _plant_step(self, h: float) -> None:
        """``h`` of the plant under the active command: through the velocity loops, the
        wheels on the ground and the pan's play where the block models them."""
        c = self.active
        if self.direct:
            self.inner.write(c)
            self.inner.advance(h)
            self._applied = c
            return
        a = self.imp.actuators
        refs = (*world.wheel_speeds(c.v, c.omega, self.r, self.s), c.varpi)
        m = a.motor
        if m is None:
            wl, wr, wp = refs                     # the shafts follow the command at once
        else:
            old = self.vel
            amax = (m.wheel_accel_max, m.wheel_accel_max, m.pan_accel_max)
            self.vel = [velocity_step(v, ref, h, m.time_constant_s, am, m.deadband)
                        for v, ref, am in zip(self.vel, refs, amax)]
            wl, wr, wp = (0.5 * (o + n) for o, n in zip(old, self.vel))   # the sub-step's mean shaft speeds
        self.wheel_angle[0] += wl * h
        self.wheel_angle[1] += wr * h
        grip = 1.0 - a.slip
        v_l, v_r = wl * self.r_true[0] * grip, wr * self.r_true[1] * grip
        v, omega = 0.5 * (v_l + v_r), (v_r - v_l) / self.s_true
        self._applied = Command(float(v), float(omega), float(self._pan(wp * h) / h))
        # the backend's own hooks: the wrapper holds its lifecycle (checked at read and write)
        self.inner._write(self._applied)
        self.inner._advance(h)

    def _pan(self, motor_turn: float) -> float:
        """The platform's turn relative to the base (rad) for the pan motor's ``motor_turn``:
        the motor's encoder angle and the platform's differ by at most half the backlash,
        and the platform stops at the end stops (the motor with it)."""
        half = 0.5 * self.imp.actuators.pan_backlash
        motor = self.pan_motor + motor_turn
        load = min(max(self.pan_load, motor - half), motor + half)
        if self.stops is not None:
            lo, hi = self.stops
            load = min(max(load, lo), hi)
            motor = min(max(motor, lo - half), hi + half)
        turn = load - self.pan_load
        self.pan_motor, self.pan_load = motor, load
        return turn

    @property
    def applied(self) -> np.ndarray:
        """The plant's (v, ω, ϖ) over its last step: the motion during the exposure that ends at a read."""
        return self._applied.as_array()

    # -- what the sensors report ---------------------------------------------------------
    def _odometry(self) -> dict:
        """The encoders' l, heading and pan angle where the wheel or pan model differs
        from the backend's exact ones."""
        a = self.imp.actuators
        out = {}
        if not self.direct:
            q = (2 * math.pi / a.encoder_counts) if a.encoder_counts else 0.0
            left, right = (math.floor(x / q) * q if q else x for x in self.wheel_angle)
            l, heading = world.body_velocity(left, right, self.r, self.s)
            if not a.ideal_odometry:
                out.update(l=l, heading=heading)
            if a.pan_backlash or self.stops is not None or q:
                pan0 = float(self.scenario.start.pan)
                out["phi"] = pan0 + (math.floor((self.pan_motor - pan0) / q) * q if q else self.pan_motor - pan0)
        return out

    def _camera(self, obs: Observation) -> Observation:
        """The camera's frame: the previous one again, as delivered (same bytes), when
        it is dropped; else the backend's through the camera model."""
        tm = self.imp.timing
        if tm.frame_drop > 0 and self.prev_obs is not None and self.rng.random() < tm.frame_drop:
            p = self.prev_obs
            obs = replace(obs, image=p.image, depth_image=p.depth_image, features=p.features, occluder=p.occluder)
        elif self.camera_model is not None:
            obs = self.camera_model.apply(obs, self, self.rng)
        self.prev_obs = obs
        return obs

    def _stale_sonar(self, obs: Observation) -> Observation:
        """The obstacle readings ``sonar_age_s`` old. Their firing times are shifted by
        the age: the receiver cannot know how long they took to reach it."""
        if self.sonar_periods:
            self.sonar_past.append((obs.sonar, obs.sonar_t, obs.obstacle, obs.obstacles))
            sonar, sonar_t, obstacle, obstacles = self.sonar_past[0]
            if sonar_t is not None:         # by whole periods: a firing's stamp stays one number
                sonar_t = sonar_t + (len(self.sonar_past) - 1) * self.scenario.Ts
            obs = replace(obs, sonar=sonar, sonar_t=sonar_t, obstacle=obstacle, obstacles=obstacles)
        return obs

    # -- truth and reports -----------------------------------------------------------------
    def ground_truth(self):
        return self.inner.ground_truth()

    def info(self) -> dict:
        from harness.config import to_dict
        out = dict(self.inner.info())
        out["impairments"] = to_dict(self.imp)
        return out

    def report(self) -> dict:
        return self.inner.report()
