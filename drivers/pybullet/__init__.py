"""PyBullet backend: the URDF robot on a floor with the scenario's cylinders, boxes
and a fiducial target board, driven by velocity motors, sensed by a rendered camera
(RGB + depth) — or, with ``sensors: geometric``, by the exact camera sensors
computed from the simulator's state — and in both by the ultrasonic ring of
harness.sonar_ring on the world's shapes (``sensors.sonar.model: exact``: each
obstacle's exact model instead).

Every PyBullet call passes this client's ``physicsClientId``. The control period
must be a whole number of physics steps. The robot's geometry (Dx, a, b, wheel
radius and separation, camera and sonar frames) is read from the URDF.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import time

import numpy as np

from drivers.base import SENSORS_OPTION, Command, Driver, GroundTruth, Observation, Option
from drivers.errors import DriverConfigurationError, DriverOperationError
from drivers.geometric import exact_obstacles, exact_sensors, ring_info, simulated_ring
from drivers.pybullet import shadow
from drivers.pybullet.camera import quiet_stdout
from drivers.pybullet.client import PyBulletClient, cylinder_mesh
from harness import board, resources, world
from harness.control import ObstacleModel
from harness.world import wrap
from harness.urdf import load_robot_description
from harness.scenario import BOARD_SLAB, min_target_height

ASSETS = resources.path("urdf")
BOARD_MESH = ASSETS / "target_board.obj"
# the texture (four markers, one centred on each target point) is the layout's one
# source: the board's side and its markers come from harness.board.layout()
BOARD_TEXTURE = board.TEXTURE
OPTIONS = {"gui", "physics_hz", "renderer", "shadow_pass", "sensors", "solver_iterations", "client"}
# the flags of a PyBullet world, shared with the backends that run one inside (hil)
SIM_OPTIONS = (
    SENSORS_OPTION,
    Option("--gui", "gui", "open the GUI instead of DIRECT", store=True),
    Option("--renderer", "renderer", "camera renderer", choices=("auto", "egl", "tiny")),
    Option("--shadow-pass", "shadow_pass", "the EGL renderer's shadow-map pass (default auto: off where "
           "it can be switched, about half of a frame's cost)", choices=shadow.MODES),
    Option("--physics-hz", "physics_hz", "physics rate (default 240; must divide the period)", type=int,
           minimum=0),
)
# motor drives' integral action on the encoders, per period: gain, and the largest
# correction it may add (rad/s)
MOTOR_KI = 0.5
MOTOR_I_MAX = 0.05
# ground truth: a point is occluded (or out of view) when any of a PROBES × PROBES
# grid over its marker is hidden from the camera (or outside the image)
PROBES = 7


def _bullet_errors(method):
    """PyBullet's own failures inside a period (``pybullet.error``: the connection
    lost, the GUI window closed, a render or ray cast refused) as driver errors, exit
    3 naming the step (read, advance, ground_truth) and PyBullet's message, not as
    faults of the harness (exit 4)."""
    @functools.wraps(method)
    def wrapped(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except self.p.error as exc:
            raise DriverOperationError(f"pybullet: {method.__name__.strip('_')} failed: {exc}") from exc
    return wrapped


class PyBulletDriver(Driver):
    name = "pybullet"
    known_options = frozenset(OPTIONS)
    cli_options = SIM_OPTIONS
    simulated = True
    sensor_modes = ("rendered", "geometric")
    _worker_client: PyBulletClient | None = None      # one connection for a worker's many runs

    @classmethod
    def worker_options(cls, options: dict) -> dict:
        """The worker's one PyBullet connection for every run (a GUI run keeps its own)."""
        if options.get("gui"):
            return options
        if PyBulletDriver._worker_client is None:
            PyBulletDriver._worker_client = PyBulletClient()
        return {**options, "client": PyBulletDriver._worker_client}

    @classmethod
    def close_worker(cls) -> None:
        if PyBulletDriver._worker_client is not None:
            PyBulletDriver._worker_client.close()
            PyBulletDriver._worker_client = None

    def __init__(self, scenario, **options):
        super().__init__(scenario, **options)
        self.cid = None
        self.renderer = None
        self.client = options.get("client")

    # -- lifecycle ---------------------------------------------------------------
    def _on_configure(self) -> None:
        with quiet_stdout():
            import pybullet as p


        self.p = p
        sc = self.scenario
        if not sc.robot.urdf:
            raise DriverConfigurationError(f"{sc.path}: robot.urdf: the pybullet backend needs the robot's URDF")
        self.desc = load_robot_description(sc.robot.urdf)
        self.hz = int(self.options.get("physics_hz", 240))
        n = sc.Ts * self.hz
        if self.hz <= 0 or abs(n - round(n)) > 1e-6:
            raise DriverConfigurationError(
                f"pybullet: Ts = {sc.Ts} s is not a whole number of physics steps at {self.hz} Hz ({n:g}); "
                "choose physics_hz so that Ts·physics_hz is an integer (e.g. 240 for Ts = 0.15)")
        self.substeps = int(round(n))
        self.time_step = 1.0 / self.hz          # advance() takes whole steps of it (drivers.impaired splits on it)
        mode = self.options.get("sensors") or sc.sensors.mode or "rendered"
        if mode not in ("rendered", "geometric"):
            raise DriverConfigurationError(f"pybullet: sensors must be rendered or geometric, not {mode!r}")
        self.mode = mode
        self.intr = sc.camera
        self.cyl = sc.cylinders
        self.boxes = sc.boxes_world
        self.points = sc.points
        t = sc.target
        lay = board.layout(BOARD_TEXTURE)
        self.board_side = lay.board_side * t.size
        # per target point, what must be in sight for its marker to be found: a 7 × 7
        # grid over the marker, one probe a cell's width apart (the corners, the
        # centre, i.e. the point itself, among them), in the world
        g = np.linspace(0.0, 1.0, PROBES)
        a, b = (x.reshape(1, -1, 1) for x in np.meshgrid(g, g))
        tl, tr, bl = lay.corners[:, :1], lay.corners[:, 1:2], lay.corners[:, 3:4]
        self._marker_probes = lay.to_world(tl + a * (tr - tl) + b * (bl - tl), t.position, t.yaw, t.size)
        self._truth_points = np.vstack([np.asarray(self.points, float), self._marker_probes.reshape(-1, 3)])
        self.min_height = min_target_height(sc)
        gui = bool(self.options.get("gui", False))
        if self.client is not None and gui:
            raise DriverConfigurationError("pybullet: a shared client is DIRECT; it cannot open the GUI")
        if gui and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                              or os.environ.get("WAYLAND_DISPLAY")):
            # PyBullet's GUI ends the process with exit 1 ("mission failed") without a display
            raise DriverConfigurationError("pybullet: --gui needs a display and DISPLAY is not set: run without "
                                           "--gui, or under xvfb-run")
        self.cid = self.client.connect() if self.client is not None else p.connect(p.GUI if gui else p.DIRECT)
        if self.cid < 0:
            raise DriverConfigurationError("pybullet: could not connect (GUI needs a display; use DIRECT)")
        # the EGL plugin only draws shapes created after it is loaded
        self.renderer = None
        shadow_mode = self.options.get("shadow_pass", "auto")
        if shadow_mode not in shadow.MODES:
            raise DriverConfigurationError(f"pybullet: shadow_pass must be auto, on or off, not {shadow_mode!r}")
        if mode == "rendered":
            from drivers.pybullet.camera import Renderer, projection_matrix
            want = self.options.get("renderer", "auto")
            if want not in ("auto", "egl", "tiny"):
                raise DriverConfigurationError(f"pybullet: renderer must be auto, egl or tiny, not {want!r}")
            self.renderer = (self.client.renderer(want) if self.client is not None
                             else Renderer(p, self.cid, prefer_egl=want != "tiny" and not gui, gui=gui))
            if want == "egl" and self.renderer.name != "egl":
                raise DriverConfigurationError(f"pybullet: renderer egl requested but {self.renderer.reason}")
            try:
                self._shadow_info = self.renderer.set_shadow_pass(shadow_mode)
            except shadow.ShadowPassUnavailable as exc:
                raise DriverConfigurationError(f"pybullet: shadow_pass off requested but {exc}") from exc
            self.proj = projection_matrix(self.intr)
        self._build_world(int(self.options.get("solver_iterations", 10)))
        self._sonar_setup()

    def _build_world(self, solver_iterations: int) -> None:
        p, cid, sc = self.p, self.cid, self.scenario
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        # Dantzig LCP: Bullet's iterative PGS solver lets slowly rolling wheels creep
        # (at low speed the base moves much slower than the encoders turn), which leaves
        # a steady-state feature error; the exact LCP solve costs about the same here.
        with quiet_stdout():
            p.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.hz, numSolverIterations=solver_iterations,
                                        constraintSolverType=p.CONSTRAINT_SOLVER_LCP_DANTZIG, physicsClientId=cid)
        p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=cid)
        floor_c = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        floor_v = p.createVisualShape(p.GEOM_BOX, halfExtents=[40, 40, 0.001], rgbaColor=[0.62, 0.62, 0.6, 1],
                                      visualFramePosition=[0, 0, -0.001], physicsClientId=cid)
        self.floor = p.createMultiBody(0, floor_c, floor_v, physicsClientId=cid)
        self.obstacle_ids = []
        for c in self.cyl:
            cs = p.createCollisionShape(p.GEOM_CYLINDER, radius=c.radius, height=c.height, physicsClientId=cid)
            # the camera sees a fine mesh of the true cylinder (128 sides, vertices on the
            # circle): PyBullet's own cylinder visual is a coarse polygon whose silhouette,
            # near the camera, falls short of the collision cylinder's tangents by pixels,
            # and the occluder with it
            drawn = self.renderer is not None or self.options.get("gui")      # else geometric sensors only
            with cylinder_mesh(c.radius, c.height) if drawn else contextlib.nullcontext() as mesh:
                vs = (p.createVisualShape(p.GEOM_MESH, fileName=str(mesh), rgbaColor=[0.75, 0.45, 0.2, 1],
                                          physicsClientId=cid) if mesh is not None else
                      p.createVisualShape(p.GEOM_CYLINDER, radius=c.radius, length=c.height, physicsClientId=cid))
                # made while the mesh file exists: the renderer reads it with the body
                self.obstacle_ids.append(p.createMultiBody(0, cs, vs, [c.x, c.y, 0.5 * c.height],
                                                           physicsClientId=cid))
        for b in self.boxes:
            half = [0.5 * b.size_x, 0.5 * b.size_y, 0.5 * b.height]
            cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            # Bullet's box visual is the exact box (its 8 corners): the rendered silhouette is the true one
            vs = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.35, 0.5, 0.7, 1], physicsClientId=cid)
            body = p.createMultiBody(0, cs, vs, [b.x, b.y, half[2]], p.getQuaternionFromEuler([0, 0, b.yaw]),
                                     physicsClientId=cid)
            # with its default 4 cm collision margin, Bullet's closest points on a box come
            # out up to 0.4 mm long (its GJK's tolerance on the margin-shrunk shapes);
            # without, they are exact to microns (tests/test_boxes.py), and the ground
            # truth's clearance with them
            p.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=cid)
            self.obstacle_ids.append(body)
        t = sc.target
        side = self.board_side
        q = p.getQuaternionFromEuler([0, 0, t.yaw])
        cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=[BOARD_SLAB / 2, side / 2, side / 2],
                                    collisionFramePosition=[-BOARD_SLAB / 2, 0, 0], physicsClientId=cid)
        vs = p.createVisualShape(p.GEOM_MESH, fileName=str(BOARD_MESH), meshScale=[1, side, side],
                                 rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
        self.board = p.createMultiBody(0, cs, vs, list(t.position), q, physicsClientId=cid)
        self.texture = p.loadTexture(str(BOARD_TEXTURE), physicsClientId=cid)
        p.changeVisualShape(self.board, -1, textureUniqueId=self.texture, physicsClientId=cid)
        post = sc.post
        if post is not None:
            cs = p.createCollisionShape(p.GEOM_CYLINDER, radius=post.radius, height=post.height, physicsClientId=cid)
            vs = p.createVisualShape(p.GEOM_CYLINDER, radius=post.radius, length=post.height,
                                     rgbaColor=[0.3, 0.3, 0.3, 1], physicsClientId=cid)
            self.post = p.createMultiBody(0, cs, vs, [post.x, post.y, post.height / 2], physicsClientId=cid)
        # the implicit cylinder is the URDF's body; by default Bullet loads a convex
        # hull inscribed in it and grown by a 1 mm margin, so the ground truth's
        # clearance would depend on the heading by up to 1 mm
        with quiet_stdout():
            self.robot = p.loadURDF(self.desc.path, [0, 0, self.desc.base_height],
                                    flags=p.URDF_MERGE_FIXED_LINKS | p.URDF_USE_IMPLICIT_CYLINDER,
                                    physicsClientId=cid)
        joints = {p.getJointInfo(self.robot, j, physicsClientId=cid)[1].decode(): j
                  for j in range(p.getNumJoints(self.robot, physicsClientId=cid))}
        links = {p.getJointInfo(self.robot, j, physicsClientId=cid)[12].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=cid))}
        try:
            self.j_left, self.j_right = joints["wheel_left_joint"], joints["wheel_right_joint"]
            self.j_pan = joints["pan_joint"]
            self.l_pan = links["pan_link"]
        except KeyError as exc:
            raise DriverConfigurationError(f"pybullet: {self.desc.path}: missing {exc}") from None
        for j in range(-1, p.getNumJoints(self.robot, physicsClientId=cid)):
            p.changeDynamics(self.robot, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)

        # base pose is reported at the COM: keep the link-frame (M) offset
        dyn = p.getDynamicsInfo(self.robot, -1, physicsClientId=cid)
        self._com_to_link = p.invertTransform(dyn[3], dyn[4])
        self._joints = [self.j_left, self.j_right, self.j_pan]
        wl, pl = self.desc.wheel_limits, self.desc.pan_limits
        self._effort = [wl.effort, wl.effort, pl.effort]
        self._vmax = np.array([wl.velocity, wl.velocity, pl.velocity])


    def _sonar_setup(self) -> None:
        self.ring = self.sonar_layout = None
        if self.scenario.sensors.sonar.model == "exact":
            return
        if len(self.desc.sonar_frames) == 0:
            raise DriverConfigurationError(f"{self.scenario.path}: sensors.sonar.model: the ring needs sonar frames "
                                           f"in {self.desc.path} (or model: exact)")
        # the ring's exact cone test on the world's own shapes (the scenario builds both)
        self.ring, self.sonar_layout = simulated_ring(self.scenario, self.desc)

    def _on_activate(self) -> None:
        sc = self.scenario
        st = sc.start_state()
        self._place(st)
        self.rng = np.random.default_rng(sc.seed)
        self._integral = np.zeros(3)
        self.t = 0.0
        self._write(Command.zero())
        if self.ring is not None:
            self.ring.start(*self._base_pose())         # the pose PyBullet holds, as each firing reads it
        if self.renderer is not None:           # the first frame sets up the renderer: not in the loop's time
            st, C, R, _, _ = self._state()
            self.renderer.render(self.intr, C, R, self.proj)

    def _place(self, st: world.RobotState) -> None:
        p, cid = self.p, self.cid
        q = p.getQuaternionFromEuler([0, 0, st.theta])
        com_pos, com_orn = p.multiplyTransforms([st.x, st.y, self.desc.base_height], q,
                                                *p.invertTransform(*self._com_to_link))
        p.resetBasePositionAndOrientation(self.robot, com_pos, com_orn, physicsClientId=cid)
        p.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j, v in ((self.j_left, 0.0), (self.j_right, 0.0), (self.j_pan, st.phi)):
            p.resetJointState(self.robot, j, v, 0.0, physicsClientId=cid)
        self._theta = st.theta
        self._state_cache = None
        self._marker_cache = None

    def sonar_at(self, st: world.RobotState) -> np.ndarray:
        """The whole ring's readings with the robot put at ``st`` (a sweep over
        recorded poses, as ``harness bench`` does; the wheel encoders restart at
        zero). Active only."""
        self._require_active("sonar_at")
        self._place(st)
        x, y, yaw = self._base_pose()
        self.ring.fire_all([(g, x, y, yaw) for g in range(self.ring.n_groups)])
        return self.ring.reading()[0]

    def render_at(self, st: world.RobotState) -> np.ndarray:
        """The camera's RGB image with the robot put at ``st`` (the robot backend's
        closed-loop fake camera, ``drivers.robot.fakes.RenderedCamera``). Active only."""
        self._require_active("render_at")
        self._place(st)
        _, C, R, _, _ = self._state()
        rgb, _ = self.renderer.render(self.intr, C, R, self.proj)
        return rgb

    def _on_close(self) -> None:
        if self.client is not None:             # the shared connection outlives the run
            self.cid = None
            return
        if self.cid is not None:
            if self.renderer is not None:
                self.renderer.close()
            try:
                self.p.disconnect(physicsClientId=self.cid)
            except Exception:      # already disconnected (GUI closed by the user)
                pass
            self.cid = None

    # -- state --------------------------------------------------------------------
    def _state(self):
        """(RobotState, camera C, camera R, base position, base rotation), once per physics state."""
        if self._state_cache is not None:
            return self._state_cache
        p, cid = self.p, self.cid
        t0 = time.perf_counter()
        com = p.getBasePositionAndOrientation(self.robot, physicsClientId=cid)
        pos, orn = p.multiplyTransforms(com[0], com[1], *self._com_to_link)
        js = p.getJointStates(self.robot, self._joints, physicsClientId=cid)
        pan = p.getLinkState(self.robot, self.l_pan, computeForwardKinematics=1, physicsClientId=cid)
        self.stages.add("pb_state", time.perf_counter() - t0)
        yaw = p.getEulerFromQuaternion(orn)[2]
        self._theta += wrap(yaw - self._theta)     # unwrapped heading
        l, self._odo_heading = world.body_velocity(js[0][0], js[1][0], self.desc.wheel_radius,
                                                   self.desc.wheel_separation)       # odometry: angles turned
        st = world.RobotState(pos[0], pos[1], self._theta, js[2][0], l)
        Rp = np.reshape(p.getMatrixFromQuaternion(pan[5]), (3, 3))
        T = self.desc.pan_to_camera
        C = np.asarray(pan[4]) + Rp @ T[:3, 3]
        R = (Rp @ T[:3, :3]).T          # rows: x_C, y_C, z_C in the world
        self._state_cache = (st, C, R, np.asarray(pos), np.reshape(p.getMatrixFromQuaternion(orn), (3, 3)))
        return self._state_cache

    def _base_pose(self) -> tuple[float, float, float]:
        """M's (x, y) and the base's heading, without the joints' and the pan's queries."""
        p, cid = self.p, self.cid
        com = p.getBasePositionAndOrientation(self.robot, physicsClientId=cid)
        pos, orn = p.multiplyTransforms(com[0], com[1], *self._com_to_link)
        return pos[0], pos[1], p.getEulerFromQuaternion(orn)[2]

    def _obstacle_fields(self, st: world.RobotState) -> dict:
        """The observation's obstacle fields: the ring's readings, or each obstacle's
        exact model (``sensors.sonar.model: exact``)."""
        if self.ring is not None:
            ranges, stamps = self.ring.reading()
            return {"sonar": ranges, "sonar_t": stamps}
        near = world.nearest_obstacle(st, self.cyl, self.boxes)
        return {"obstacle": None if near is None else ObstacleModel(*near[:3]),
                "obstacles": exact_obstacles(st, self.cyl, self.scenario.control.d_plus, self.boxes)}

    # -- I/O --------------------------------------------------------------------------
    @_bullet_errors
    def _read(self) -> Observation:
        st, C, R, _, _ = self._state()
        if self.mode == "geometric":
            view = self._marker_view()
            t0 = time.perf_counter()
            # each point seen as the rendered camera's detector sees it: with its whole
            # marker in view and unhidden (harness.world.observe_target, as on kinematic)
            feats, occ, _ = exact_sensors(self.intr, self.cyl, st, C, R, view, self.rng,
                                          float(self.scenario.sensors.pixel_noise_px), self.min_height, self.boxes)
            self.stages.add("geometric_sensors", time.perf_counter() - t0)
            return Observation(self.t, st.phi, st.l, feats, occ, heading=self._odo_heading,
                               **self._obstacle_fields(st))
        from drivers.pybullet.camera import LinearDepth
        t0 = time.perf_counter()
        rgb, dbuf = self.renderer.render(self.intr, C, R, self.proj)
        t1 = time.perf_counter()
        depth = LinearDepth(dbuf)           # linearised where perception reads it
        t2 = time.perf_counter()
        self.stages.add("pb_render", t1 - t0)
        self.stages.add("depth_linearise", t2 - t1)
        return Observation(self.t, st.phi, st.l, image=rgb, depth_image=depth, heading=self._odo_heading,
                           **self._obstacle_fields(st))

    def _write(self, cmd: Command) -> None:
        left, right = world.wheel_speeds(cmd.v, cmd.omega, self.desc.wheel_radius, self.desc.wheel_separation)
        target = np.array([left, right, cmd.varpi])
        if not np.all(np.isfinite(target)):
            raise DriverOperationError(f"pybullet: non-finite command {cmd}")
        self._target = np.clip(target, -self._vmax, self._vmax).tolist()

    @_bullet_errors
    def _advance(self, dt: float) -> None:
        """``dt`` of physics under Bullet's velocity motors (implicit, so stiff at any
        wheel inertia). Bullet's solver leaves their targets a little short and stalls
        at the lowest speeds, which would show as pixels of steady-state error; each
        motor drive therefore adds an integral term on its encoder, updated once per
        period from the measured mean velocity, as a real drive's PI loop would."""
        n = int(round(dt * self.hz))
        if abs(n - dt * self.hz) > 1e-6:
            raise DriverOperationError(f"pybullet: advance({dt}) is not a whole number of {self.hz} Hz steps")
        p, cid = self.p, self.cid
        perf = time.perf_counter
        t0 = perf()
        q0 = [s[0] for s in p.getJointStates(self.robot, self._joints, physicsClientId=cid)]
        target = np.clip(np.asarray(self._target) + self._integral, -self._vmax, self._vmax)
        p.setJointMotorControlArray(self.robot, self._joints, p.VELOCITY_CONTROL, targetVelocities=target.tolist(),
                                    forces=self._effort, velocityGains=[1.0, 1.0, 1.0], physicsClientId=cid)
        due = self.ring.due(self.t + dt) if self.ring is not None else []
        firings, fired = [], 0.0
        for j in range(n):
            p.stepSimulation(physicsClientId=cid)
            # each group fires from the pose of the first physics step at or after its time
            while due and due[0][1] <= self.t + (j + 1) * self.time_step + 1e-9:
                f0 = perf()
                firings.append((due.pop(0)[0], *self._base_pose()))
                fired += perf() - f0
        if firings:
            f0 = perf()
            self.ring.fire_all(firings)
            fired += perf() - f0
        q1 = [s[0] for s in p.getJointStates(self.robot, self._joints, physicsClientId=cid)]
        t1 = perf()
        measured = (np.asarray(q1) - q0) / dt
        # the gain per period, whatever part of one this advance is (drivers.impaired steps in parts)
        ki = MOTOR_KI if dt == self.scenario.Ts else MOTOR_KI * dt / self.scenario.Ts
        self._integral = np.clip(self._integral + ki * (np.asarray(self._target) - measured),
                                 -MOTOR_I_MAX, MOTOR_I_MAX)
        self.stages.add("pb_physics", t1 - t0 - fired)
        if self.ring is not None:
            self.stages.add("sonar_model", fired)
        self.stages.add("motor_pi", perf() - t1)
        self._state_cache = None
        self._marker_cache = None
        self.t += dt

    # -- truth ----------------------------------------------------------------------------
    def _markers(self):
        """(occluded, in view, u, v of the points) per target point, once per physics
        state: the ground truth, and what the geometric sensors see."""
        return self._marker_view_cached()[:4]

    def _marker_view(self) -> world.View:
        return self._marker_view_cached()[4]

    def _marker_view_cached(self):
        """A point is hidden when a cylinder or a box stands between the camera and any probe
        of its marker, and in view only with its whole marker: the detector needs the
        marker whole, and the point is lost with it. The one definition every
        backend's exact sensors use (``harness.world.observe_target`` with the board's
        markers, exact segments against the scenario's cylinders and boxes), from the camera
        pose the simulator gives."""
        if self._marker_cache is not None:
            return self._marker_cache
        _, C, R, _, _ = self._state()
        if getattr(self, "_sight", None) is None:          # built once per configuration
            t = self.scenario.target
            self._sight = (board.markers(t.position, t.yaw, t.size, BOARD_TEXTURE), world.cylinder_table(self.cyl),
                           world.box_table(self.boxes))
        t0 = time.perf_counter()
        view = world.observe_target(self.points, C, R, self._sight[1], self.intr, self._sight[0], self._sight[2])
        self.stages.add("pb_ground_truth", time.perf_counter() - t0)
        self._marker_cache = (view.occluded, view.in_image, view.u, view.v, view)
        return self._marker_cache

    @_bullet_errors
    def plant_state(self) -> world.RobotState:
        """The plant's true pose (x, y, θ, φ) now: ground truth's pose without its
        contact and clearance queries (cached per physics state, as ``_state``)."""
        return self._state()[0]

    @_bullet_errors
    def ground_truth(self) -> GroundTruth:
        p, cid = self.p, self.cid
        st, C, R, _, _ = self._state()
        occluded, in_image, u, v = self._markers()
        t0 = time.perf_counter()
        collision = False
        clearance = math.inf
        for ob in self.obstacle_ids:
            # a contact manifold also holds points a few millimetres apart (the wheels'
            # at 2 mm): only touching ones are a collision
            if any(cp[8] <= 0 for cp in p.getContactPoints(self.robot, ob, physicsClientId=cid)):
                collision = True
            # every link, as contacts are: the wheels stand 6 cm beyond the body's side
            gaps = [cp[8] for cp in p.getClosestPoints(self.robot, ob, 5.0, physicsClientId=cid)]
            if gaps:
                clearance = min(clearance, min(gaps))
        self.stages.add("pb_ground_truth", time.perf_counter() - t0)
        return GroundTruth(st.x, st.y, st.theta, st.theta_pl, clearance, collision or clearance < 0,
                           int(np.count_nonzero(occluded & in_image)), int(np.count_nonzero(~in_image)),
                           np.column_stack([u, v]))

    def info(self) -> dict:
        out = {"plant": f"PyBullet rigid bodies, {self.hz} Hz ({self.substeps} steps per period), "
                        "velocity-controlled wheels and pan joint",
               "urdf": self.desc.path, "physics_hz": self.hz, "sensors": self.mode}
        if self.renderer is not None:
            out["renderer"] = self.renderer.name
            out["renderer_reason"] = self.renderer.reason
            out["shadow_pass"] = self._shadow_info
        if self.ring is not None:
            out["sonar"] = ring_info(self.scenario.sensors.sonar, len(self.sonar_layout.x))
        return out
