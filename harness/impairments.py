"""The robot's imperfections, as a scenario's ``impairments:`` block.

A scenario without the block runs the ideal robot on the backend alone: no
wrapper, so its traces are the backend's own, byte for byte. With it, every
simulated backend (kinematic, PyBullet geometric, PyBullet rendered) runs behind
``drivers.impaired.ImpairedDriver``, which applies the block between the loop and
the backend: the loop and the controller are unchanged. Every key defaults to the
ideal value (no impairment); the values that model the shipped robot are in
``configs/campaigns/*_robot_like.yaml``, each with its source.

Units are SI (s, rad, m) unless the key says otherwise (``_px``, ``_dn``: 8-bit
digital numbers of the camera image).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from harness.config import ConfigError


def _nonneg(obj, *names: str) -> None:
    for n in names:
        if getattr(obj, n) < 0:
            raise ConfigError(None, n, f"must be >= 0, got {getattr(obj, n)}")


def _fraction(obj, *names: str, upper: float = 1.0) -> None:
    for n in names:
        v = getattr(obj, n)
        if not 0.0 <= v < upper:
            raise ConfigError(None, n, f"must be in [0, {upper:g}), got {v}")


@dataclass(frozen=True)
class TimingImp:
    """When things happen."""

    dead_time_s: float = 0.0    # s from the sensors' reading to the command computed from it reaching the
                                # motors (camera capture, compute, the CAN lead); above Ts, commands queue
    jitter_s: float = 0.0       # s: each command lands a further U[0, jitter_s] later, never before the last
    frame_drop: float = 0.0     # the probability that a period's camera frame is the previous one again
    sonar_age_s: float = 0.0    # s: the obstacle readings' age, a whole number of periods

    def validate(self) -> None:
        _nonneg(self, "dead_time_s", "jitter_s", "sonar_age_s")
        _fraction(self, "frame_drop")


@dataclass(frozen=True)
class MotorImp:
    """The velocity loop of each motor (left wheel, right wheel, pan), the model of
    ``harness.motor.VelocityLoop`` that the HIL motor node runs too. Defaults: the HIL
    motor node's (drivers/can/motor_node.py)."""

    time_constant_s: float = 0.01       # s: the first-order response to the reference
    wheel_accel_max: float = 25.0       # rad/s²: a wheel's acceleration bound
    pan_accel_max: float = 12.0         # rad/s²: the pan's
    deadband: float = 0.0               # rad/s: a shaft's reference below it does not overcome stiction

    def validate(self) -> None:
        for n in ("time_constant_s", "wheel_accel_max", "pan_accel_max"):
            if not getattr(self, n) > 0:
                raise ConfigError(None, n, f"must be > 0, got {getattr(self, n)}")
        _nonneg(self, "deadband")


@dataclass(frozen=True)
class ActuatorsImp:
    """The plant against the controller's model of it: the plant moves on the true
    values, the odometry counts on the URDF's."""

    motor: MotorImp | None = None       # the motors' velocity loop; null: the wheels follow the command at once
    wheel_radius_error: tuple[float, float] = (0.0, 0.0)    # each wheel's (left, right) true radius over the
                                                            # URDF's, minus 1 (0.01: 1 % larger)
    wheel_separation_error: float = 0.0     # the true track over the URDF's, minus 1
    slip: float = 0.0                   # the fraction of the wheels' travel lost to slip, unseen by the odometry
    encoder_counts: int = 0             # counts per wheel and pan revolution of the encoders read; 0: exact
    pan_backlash: float = 0.0           # rad: the play between the pan motor (its encoder) and the platform
    pan_end_stops: bool = False         # the pan joint stops at the URDF's limits

    def validate(self) -> None:
        for side, e in zip(("left", "right"), self.wheel_radius_error):
            if not -0.5 < e < 0.5:
                raise ConfigError(None, "wheel_radius_error", f"{side}: must be in (-0.5, 0.5), got {e}")
        if not -0.5 < self.wheel_separation_error < 0.5:
            raise ConfigError(None, "wheel_separation_error", f"must be in (-0.5, 0.5), got "
                              f"{self.wheel_separation_error}")
        _fraction(self, "slip", upper=0.5)
        _nonneg(self, "encoder_counts", "pan_backlash")

    @property
    def ideal_odometry(self) -> bool:
        return (self.wheel_radius_error == (0.0, 0.0) and self.wheel_separation_error == 0.0 and self.slip == 0.0
                and self.encoder_counts == 0)


@dataclass(frozen=True)
class CalibrationErrorImp:
    """How far the calibration the detector uses is from the camera that forms the
    image."""

    fx: float = 0.0         # the believed focal length fx over the true one, minus 1
    fy: float = 0.0         # the same for fy
    cx_px: float = 0.0      # px: the believed principal point's cx minus the true one
    cy_px: float = 0.0      # px: the same for cy
    k1: float = 0.0         # added to the believed radial distortion k1

    def validate(self) -> None:
        for n in ("fx", "fy"):
            if not -0.5 < getattr(self, n) < 0.5:
                raise ConfigError(None, n, f"must be in (-0.5, 0.5), got {getattr(self, n)}")

    @property
    def zero(self) -> bool:
        return not any((self.fx, self.fy, self.cx_px, self.cy_px, self.k1))


@dataclass(frozen=True)
class CameraImp:
    """The camera's image. Geometric sensors get the matching pixel-level model."""

    read_noise_dn: float = 0.0      # DN: Gaussian read noise's standard deviation
    shot_noise_gain: float = 0.0    # DN per DN: photon noise, its variance gain × signal
    exposure_s: float = 0.0         # s: the exposure during which the image moves (motion blur)
    gain_drift: float = 0.0         # 1/√s: the std of the brightness's relative change per second (a random
                                    # walk: exposure and gain control)
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)   # the lens's OpenCV
                                    # coefficients (k1, k2, p1, p2, k3), applied to the rendered image; the
                                    # detector undistorts with what it believes them to be
    calibration_error: CalibrationErrorImp = field(default_factory=CalibrationErrorImp)    # the believed
                                    # calibration against the true camera

    def validate(self) -> None:
        _nonneg(self, "read_noise_dn", "shot_noise_gain", "exposure_s", "gain_drift")


@dataclass(frozen=True)
class Impairments:
    """The robot's imperfections in a simulated run (kinematic, PyBullet geometric or
    rendered); a wall-clock backend (hil, robot) has the real thing and refuses the
    block. Every key defaults to the ideal robot; units are SI unless the key says
    otherwise (``_px``: pixels, ``_dn``: 8-bit digital numbers). In depth:
    docs/impairments.md."""

    timing: TimingImp = field(default_factory=TimingImp)            # dead time, jitter, stale data
    actuators: ActuatorsImp = field(default_factory=ActuatorsImp)   # motors, wheels, odometry, pan
    camera: CameraImp = field(default_factory=CameraImp)            # noise, blur, lens, calibration

    def check_period(self, Ts: float, path=None) -> None:
        """What depends on the period: a sonar age of a whole number of periods. The
        error's key is the scenario's dotted key (``impairments.timing.sonar_age_s``)."""
        k = self.timing.sonar_age_s / Ts
        if abs(k - round(k)) > 1e-6:
            raise ConfigError(path, "impairments.timing.sonar_age_s", f"must be a whole number of periods "
                              f"(Ts = {Ts} s), got {self.timing.sonar_age_s} s")
