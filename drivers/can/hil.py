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

import math
import threading
import time
from dataclasses import replace
from pathlib import Path

import can

import drivers
from drivers.base import Command, Driver, GroundTruth, Observation
from drivers.can.codec import (COMMAND_IDS, MODE_STOP, PAN_FEEDBACK, WHEEL_POSITION, WHEEL_SPEED, Codec,
                               CommandEncoder, FrameError, MotorLimits, counter_step)
from drivers.can.sender import FlushingLogger, PeriodicSender
from drivers.errors import DriverConfigurationError, DriverOperationError, DriverTimeoutError

OPTIONS = {"channel", "interface", "world", "sensors", "log", "motor_node", "bitrate", "feedback_timeout_s",
           "renderer", "physics_hz", "gui", "lead_ms"}


class FeedbackListener(can.Listener):
    """The motor node's latest feedback, CRC-checked, with counter continuity counted."""

    def __init__(self, codec: Codec):
        self.codec = codec
        self.lock = threading.Lock()
        self.values: dict[str, float] = {}
        self.last_time: float | None = None
        self.frames = 0
        self.bad = 0
        self.counter_gaps = 0
        self._counters: dict[int, int] = {}
        self.watchdog_seen = False
        self.tx_counter: dict[int, int] = {}
        self.error: Exception | None = None

    def on_error(self, exc: Exception) -> bool:
        """A receive error (interface down): kept for the driver to report; the
        Notifier's thread carries on instead of dying with a traceback."""
        self.error = exc
        time.sleep(0.01)
        return True

    def next_counters(self) -> dict[int, int]:
        """One past the counter last seen on the bus per command identifier: an update
        that replaces a payload not yet sent reuses its counter (no jump)."""
        with self.lock:
            return {fid: (self.tx_counter[fid] + 1) % 16 if fid in self.tx_counter else 0 for fid in COMMAND_IDS}

    def on_message_received(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if fid in COMMAND_IDS and not msg.is_extended_id and len(msg.data) == 8:
            with self.lock:                       # our own frames as they went out
                self.tx_counter[fid] = msg.data[6] & 0x0F
            return
        if fid not in (WHEEL_SPEED, PAN_FEEDBACK, WHEEL_POSITION) or msg.is_extended_id:
            return
        try:
            sig = self.codec.decode(fid, bytes(msg.data), msg.dlc)
        except FrameError:
            self.bad += 1
            return
        c = int(sig["AliveCounter"])
        if fid in self._counters and counter_step(self._counters[fid], c) != 1:
            self.counter_gaps += 1
        self._counters[fid] = c
        with self.lock:
            self.values.update(sig)
            self.last_time = time.monotonic()
            self.frames += 1
            if "Status" in sig and int(sig["Status"]) & 0x01:
                self.watchdog_seen = True

    def snapshot(self) -> tuple[dict, float | None]:
        with self.lock:
            return dict(self.values), self.last_time


def open_bus(channel: str | None, interface: str | None, bitrate: int | None = None, **kw):
    """A python-can bus from explicit options, else python-can's own configuration
    (environment, ~/.canrc)."""
    args = dict(kw)
    if channel is not None:
        args["channel"] = channel
    if interface is not None:
        args["interface"] = interface
    if bitrate is not None:
        args["bitrate"] = bitrate
    try:
        return can.Bus(**args)
    except (can.CanError, OSError, ValueError, NotImplementedError, ImportError) as exc:
        raise DriverConfigurationError(f"cannot open CAN bus {args or '(python-can configuration)'}: {exc}") from None


class HilDriver(Driver):
    name = "hil"
    known_options = frozenset(OPTIONS)
    simulated = False

    def __init__(self, scenario, **options):
        super().__init__(scenario, **options)
        self.bus = None
        self.inner = None
        self.notifier = None
        self.logger = None
        self.sender = None
        self.node_thread = None
        self.stages = None
        self.stop_frames_error = None

    # -- lifecycle ---------------------------------------------------------------
    def _on_configure(self) -> None:
        o, sc = self.options, self.scenario
        world = o.get("world", "kinematic")
        if world not in ("kinematic", "pybullet"):
            raise DriverConfigurationError(f"hil: world must be kinematic or pybullet, not {world!r}")
        inner_opts = {}
        if world == "pybullet":
            for k in ("sensors", "renderer", "physics_hz", "gui"):
                if o.get(k) is not None:
                    inner_opts[k] = o[k]
        elif o.get("sensors") not in (None, "geometric"):
            raise DriverConfigurationError("hil: the kinematic world has geometric sensors only (use world pybullet)")
        self.world = world
        self.codec = Codec()
        self.r, self.s = sc.robot.wheel_radius, sc.robot.wheel_separation
        limits = MotorLimits(wheel=12.0, pan=3.0)
        if sc.robot.urdf:
            from harness.urdf import load_robot_description
            d = load_robot_description(sc.robot.urdf)
            limits = MotorLimits(d.wheel_limits.velocity, d.pan_limits.velocity)
        self.encoder = CommandEncoder(self.codec, self.r, self.s, limits)
        self.channel = o.get("channel")
        self.interface = o.get("interface")
        self.bus = open_bus(self.channel, self.interface, o.get("bitrate"), receive_own_messages=True)
        self.channel_name = str(getattr(self.bus, "channel", None) or self.channel or "can0")
        self.inner = drivers.create(world, sc, **inner_opts)
        if self.stages is not None and hasattr(self.inner, "stages"):
            self.inner.stages = self.stages
        self.inner.configure()
        self.feedback = FeedbackListener(self.codec)
        listeners = [self.feedback]
        log = o.get("log")
        if log:
            Path(log).parent.mkdir(parents=True, exist_ok=True)
            self.logger = FlushingLogger(log, self.channel_name)
            listeners.append(self.logger)
        self.notifier = can.Notifier(self.bus, listeners, timeout=0.05)
        if o.get("motor_node") == "thread":
            self._start_node_thread()
        self.fb_timeout = float(o.get("feedback_timeout_s", 0.6))

    def _start_node_thread(self) -> None:
        """An in-process motor node on a second handle of the same bus (virtual
        interface: same process; SocketCAN: any)."""
        from drivers.can.motor_node import MotorNode
        self.node_bus = open_bus(self.channel, self.interface, self.options.get("bitrate"))
        self.node = MotorNode(self.node_bus)
        self.node_stop = threading.Event()
        self.node_thread = threading.Thread(target=self.node.run, args=(self.node_stop,), daemon=True,
                                            name="motor-node")
        self.node_thread.start()

    def _on_activate(self) -> None:
        self.inner.activate()
        self.t0 = time.monotonic()
        deadline = self.t0 + 2.0
        fb, _ = self.feedback.snapshot()
        while "LeftWheelPosition" not in fb or "PanAngle" not in fb:
            if time.monotonic() > deadline:
                raise DriverTimeoutError(f"hil: no feedback from a motor node on {self.channel_name} within 2 s "
                                         "(start `harness motor-node`)")
            time.sleep(0.01)
            fb, _ = self.feedback.snapshot()
        self.pos0 = (fb["LeftWheelPosition"], fb["RightWheelPosition"], fb["PanAngle"])
        self.prev = self.pos0
        self.pan0 = self.scenario.start.pan
        self.sender = PeriodicSender(self.bus, self.scenario.Ts, COMMAND_IDS,
                                     lead_s=float(self.options.get("lead_ms", 30.0)) / 1e3)
        self.reads = 0
        self.first = True

    def _on_deactivate(self) -> None:
        # explicit stop frames (mode 0), outside the schedule, then end the schedule
        if self.sender is not None:
            self.sender.stop()
            try:
                for _ in range(2):
                    # one past the last encoded: never a repeat (at most +2, inside the E2E window)
                    wheel, pan, _ = self.encoder.encode(0.0, 0.0, 0.0, mode=MODE_STOP)
                    self.sender.send_now({COMMAND_IDS[0]: wheel, COMMAND_IDS[1]: pan})
                    time.sleep(0.005)
            except (can.CanError, OSError) as exc:
                # keep the run's own error as the reported one; the node's watchdog stops the motors
                self.stop_frames_error = str(exc)
                import sys
                print(f"hil: warning: stop frames not sent on {self.channel_name} ({exc}); the motor node's "
                      "watchdog stops the motors 450 ms after the last valid command", file=sys.stderr)
        self.inner.deactivate()

    def _on_close(self) -> None:
        if self.sender is not None:
            self.sender.stop()
        if self.node_thread is not None:
            self.node_stop.set()
            self.node_thread.join(timeout=1.0)
            self.node_bus.shutdown()
        if self.notifier is not None:
            time.sleep(0.1)                       # the stop frames' echoes: into can.log before it closes
            self.notifier.stop()
        if self.logger is not None:
            self.logger.stop()
        if self.bus is not None:
            self.bus.shutdown()
        if self.inner is not None:
            self.inner.close()

    # -- I/O ----------------------------------------------------------------------
    def _read(self) -> Observation:
        now = time.monotonic()
        if self.feedback.error is not None:
            err, self.feedback.error = self.feedback.error, None
            raise DriverOperationError(f"hil: CAN receive failed on {self.channel_name}: {err}")
        fb, t_fb = self.feedback.snapshot()
        if t_fb is None or now - t_fb > self.fb_timeout:
            raise DriverTimeoutError(f"hil: no feedback from the motor node on {self.channel_name} for "
                                     f"{now - (t_fb or self.t0):.2f} s")
        pos = (fb["LeftWheelPosition"], fb["RightWheelPosition"], fb["PanAngle"])
        Ts = self.scenario.Ts
        if not self.first:
            dl, dr, dp = (pos[i] - self.prev[i] for i in range(3))
            # what the motors did during the period drives the world for one period
            self.inner.write(Command(0.5 * self.r * (dl + dr) / Ts, self.r * (dr - dl) / self.s / Ts, dp / Ts))
            self.inner.advance(Ts)
        self.first = False
        self.prev = pos
        obs = self.inner.read()
        l_enc = 0.5 * self.r * ((pos[0] - self.pos0[0]) + (pos[1] - self.pos0[1]))
        return replace(obs, t=now - self.t0, phi=self.pan0 + pos[2] - self.pos0[2], l=l_enc)

    def _write(self, cmd: Command) -> Command:
        try:
            wheel, pan, sent = self.encoder.encode(cmd.v, cmd.omega, cmd.varpi, counters=self.feedback.next_counters())
        except FrameError as exc:
            raise DriverOperationError(f"hil: {exc}") from None
        if self.sender is None:
            return Command(*sent)
        if self.sender.error is not None and self.sender.errors > 0:
            err, self.sender.error = self.sender.error, None
            raise DriverOperationError(f"hil: CAN send failed on {self.channel_name}: {err}")
        self.sender.update({COMMAND_IDS[0]: wheel, COMMAND_IDS[1]: pan})
        return Command(*sent)

    def ground_truth(self) -> GroundTruth | None:
        return self.inner.ground_truth() if self.inner is not None else None

    @property
    def sonar_layout(self):
        return getattr(self.inner, "sonar_layout", None)

    def info(self) -> dict:
        out = {"plant": f"{self.world} world driven by the motor node's feedback over CAN",
               "channel": self.channel_name, "interface": type(self.bus).__name__,
               "schedule": "kernel broadcast manager" if self.sender and self.sender.use_bcm else "absolute deadlines",
               "world": self.inner.info() if self.inner is not None else {}}
        if "renderer" in out["world"]:
            out["renderer"] = out["world"]["renderer"]
            out["sensors"] = out["world"]["sensors"]
        if self.logger is not None:
            out["can_log"] = str(self.options.get("log"))
        return out

    def can_report(self) -> dict:
        s = self.sender
        return {"tx_periods": s.sent_periods if s else 0, "tx_updates": s.updates if s else 0,
                "tx_errors": s.errors if s else 0, "feedback_frames": self.feedback.frames,
                "feedback_bad": self.feedback.bad, "feedback_counter_gaps": self.feedback.counter_gaps,
                "watchdog_seen": self.feedback.watchdog_seen, "stop_frames_error": self.stop_frames_error,
                "tx_lead_ms": 1e3 * s.lead if s else None,
                "logged_frames": self.logger.frames if self.logger else 0}
