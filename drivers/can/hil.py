"""HIL backend: the controller's commands leave as CAN frames; the simulated world
(kinematic, or PyBullet with its rendered sensors) moves only as the motor node's
feedback frames say.

Each period: the wheel and pan encoder positions reported since the last period
give the mean (v, ω, ϖ) the motors really produced; the world is driven by those
for one period; its sensors are read; l and θ_pl − θ come from the same encoders.
The commands reach the world only through the bus and the motor node. Every frame
on the bus is recorded to ``can.log`` (candump ``-L``), flushed as it goes.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import drivers
from drivers.base import Command, Driver, GroundTruth, Observation, Option
from drivers.can.codec import body_velocity
from drivers.can.diagnostics import bus_findings
from drivers.can.link import CanLink, open_bus
from drivers.errors import DriverConfigurationError

from drivers.can.link import CAN_OPTIONS
from drivers.pybullet import SIM_OPTIONS

OPTIONS = {"channel", "interface", "world", "sensors", "log", "motor_node", "bitrate", "feedback_timeout_s",
           "renderer", "shadow_pass", "physics_hz", "gui", "lead_ms"}


DEFAULT_WORLD = "pybullet"     # one default, for the command line and for library calls alike


class HilDriver(Driver):
    name = "hil"
    known_options = frozenset(OPTIONS)
    cli_options = CAN_OPTIONS + SIM_OPTIONS + (
        Option("--world", "world", f"the simulated world the motor node's feedback drives (default {DEFAULT_WORLD})",
               default=DEFAULT_WORLD, choices=("kinematic", "pybullet")),
        Option("--motor-node-thread", "motor_node", "run the motor node in this process (for the virtual "
               "interface)", store="thread"),
    )
    output_files = {"log": "can.log"}
    findings = staticmethod(bus_findings)       # the bus's troubles, from the summary's can section
    simulated = False

    def __init__(self, scenario, **options):
        super().__init__(scenario, **options)
        self.link = None
        self.inner = None
        self.node_thread = None

    # -- lifecycle ---------------------------------------------------------------
    def _on_configure(self) -> None:
        o, sc = self.options, self.scenario
        world = o.get("world", DEFAULT_WORLD)
        if world not in ("kinematic", "pybullet"):
            raise DriverConfigurationError(f"hil: world must be kinematic or pybullet, not {world!r}")
        inner_opts = {}
        if world == "pybullet":
            for k in ("sensors", "renderer", "shadow_pass", "physics_hz", "gui"):
                if o.get(k) is not None:
                    inner_opts[k] = o[k]
        elif o.get("sensors") not in (None, "geometric"):
            raise DriverConfigurationError("hil: the kinematic world has geometric sensors only (use world pybullet)")
        self.world = world
        self.r, self.s = sc.robot.wheel_radius, sc.robot.wheel_separation
        self.link = CanLink("hil", sc, o.get("channel"), o.get("interface"), o.get("bitrate"), o.get("log"),
                            float(o.get("lead_ms", 30.0)), float(o.get("feedback_timeout_s", 0.6)))
        self.inner = drivers.create(world, sc, **inner_opts)
        self.inner.stages = self.stages        # one breakdown for the run: the world's stages and the bus's
        self.inner.configure()
        # the bus opens once the world is built (loading PyBullet's world can take
        # seconds): from here on its receiving thread must keep up with the feedback
        self.link.open()
        if o.get("motor_node") == "thread":
            self._start_node_thread()

    def _start_node_thread(self) -> None:
        """An in-process motor node on a second handle of the same bus (virtual
        interface: same process; SocketCAN: any)."""
        from drivers.can.motor_node import MotorNode
        self.node_bus = open_bus(self.link.channel, self.link.interface, self.link.bitrate)
        self.node = MotorNode(self.node_bus)
        self.node_stop = threading.Event()
        self.node_thread = threading.Thread(target=self.node.run, args=(self.node_stop,), daemon=True,
                                            name="motor-node")
        self.node_thread.start()

    def _on_activate(self) -> None:
        self.inner.activate()
        self.pos0 = self.link.start()
        self.prev = self.pos0
        self.pan0 = self.scenario.start.pan
        self.first = True

    def _on_deactivate(self) -> None:
        self.link.stop_motors()
        self.inner.deactivate()

    def _on_close(self) -> None:
        if self.node_thread is not None:
            self.node_stop.set()
            self.node_thread.join(timeout=1.0)
            self.node_bus.shutdown()
        if self.link is not None:
            self.link.close()
        if self.inner is not None:
            self.inner.close()

    # -- I/O ----------------------------------------------------------------------
    def _read(self) -> Observation:
        now = time.monotonic()
        pos = self.link.positions()
        Ts = self.scenario.Ts
        if not self.first:
            dl, dr, dp = (pos[i] - self.prev[i] for i in range(3))
            # what the motors did during the period drives the world for one period
            ds, dth = body_velocity(dl, dr, self.r, self.s)
            self.inner.write(Command(ds / Ts, dth / Ts, dp / Ts))
            self.inner.advance(Ts)
        self.first = False
        self.prev = pos
        obs = self.inner.read()
        l, heading = body_velocity(pos[0] - self.pos0[0], pos[1] - self.pos0[1], self.r, self.s)
        return replace(obs, t=now - self.link.t0, phi=self.pan0 + pos[2] - self.pos0[2], l=l, heading=heading)

    def _write(self, cmd: Command) -> Command:
        return self.link.command(cmd)

    def ground_truth(self) -> GroundTruth | None:
        return self.inner.ground_truth() if self.inner is not None else None

    @property
    def sonar_layout(self):
        return getattr(self.inner, "sonar_layout", None)

    def info(self) -> dict:
        out = {"plant": f"{self.world} world driven by the motor node's feedback over CAN", **self.link.info(),
               "world": self.inner.info() if self.inner is not None else {}}
        if "renderer" in out["world"]:
            out["renderer"] = out["world"]["renderer"]
            out["sensors"] = out["world"]["sensors"]
            out["shadow_pass"] = out["world"].get("shadow_pass")
        return out

    def report(self) -> dict:
        return self.link.summary_sections() if self.link is not None else {}
