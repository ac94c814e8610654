"""The driver protocol: an explicit lifecycle around read/write.

    unconfigured --configure--> inactive --activate--> active
    active --deactivate--> inactive;  any --close--> finalized (idempotent)

``read`` returns an ``Observation`` (what the robot's sensors give), ``write``
takes (v, ω, ϖ). Simulated backends also ``advance`` their world by one period;
real-time backends run on the wall clock and do not implement it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any


from drivers.errors import DriverConfigurationError, DriverStateError
from harness.messages import Command, GroundTruth, Observation, OccluderPx, TargetFeatures
from harness.timing import Stages

__all__ = ["Command", "Driver", "GroundTruth", "Observation", "OccluderPx", "Option", "TargetFeatures"]


@dataclass(frozen=True)
class Option:
    """A command-line option a backend declares for itself: ``harness run`` offers the
    union of every registered backend's options and hands each backend only its
    own. ``to_options`` turns the flag's value into the driver's option keys
    (default: ``{key: value}``); ``default`` applies when the backend is chosen and
    the flag was not given."""

    flag: str
    key: str
    help: str
    type: Any = str
    choices: tuple | None = None
    store: Any = None                 # a flag without a value: stores this
    default: Any = None
    to_options: Any = None
    minimum: float | None = None      # a number must be above it (at or above it with ``inclusive``)
    inclusive: bool = False

    def options(self, value) -> dict:
        return self.to_options(value) if self.to_options is not None else {self.key: value}

    def problem(self, value) -> str | None:
        """Why ``value`` is not acceptable for this flag, or None."""
        if self.minimum is None or value is None or self.store is not None:
            return None
        if not math.isfinite(value) or value < self.minimum or (value == self.minimum and not self.inclusive):
            return f"{self.flag}: must be {'>=' if self.inclusive else '>'} {self.minimum:g}, got {value:g}"
        return None


SENSORS_OPTION = Option("--sensors", "sensors", "simulator sensors (default: the scenario's, else the backend's)",
                        choices=("rendered", "geometric"))


def staged_path(path) -> Path:
    """Where a backend writes the output file ``path`` while its run goes (a hidden
    name beside it; see ``Driver.output_files``)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.partial{path.suffix}")     # the suffix kept: readers go by it


class Driver(ABC):
    """Base of every backend. Subclasses implement the ``_on_*`` hooks and
    ``_read``/``_write``; the lifecycle is enforced here."""

    name: str = "abstract"
    simulated: bool = True
    known_options: frozenset | None = None      # None: the backend takes no option check
    cli_options: tuple[Option, ...] = ()        # its flags on ``harness run``
    # option → file name the run puts in its folder (can.log). The backend writes each
    # to ``staged_path`` of the path it is given; the runner renames it into place once
    # the run's outputs are written, or deletes it when the run never started, so a
    # failed start neither leaves an empty file nor truncates an earlier run's.
    output_files: dict[str, str] = {}
    # the simulator sensors it offers (``--sensors``; a scenario's sensors.mode), its
    # default first; () for a backend whose sensors are real
    sensor_modes: tuple[str, ...] = ()

    def __init__(self, scenario, **options):
        if self.known_options is not None:
            unknown = set(options) - self.known_options
            if unknown:
                raise DriverConfigurationError(f"{self.name}: unknown option(s) {sorted(unknown)} "
                                               f"(known: {sorted(self.known_options)})")
        self.scenario = scenario
        self.options = options
        self.state = "unconfigured"
        self.stages = Stages()                  # per-stage wall time; the run's loop adds its own

    @classmethod
    def scenario_for(cls, sc, **options):
        """The scenario this backend runs: as given, unless the hardware is the source
        of truth for part of it (the robot's camera calibration)."""
        return sc

    # -- lifecycle -------------------------------------------------------------
    def configure(self) -> None:
        if self.state != "unconfigured":
            raise DriverStateError(f"{self.name}: configure() in state {self.state!r}")
        try:
            self._on_configure()
        except BaseException:
            self._on_close()      # release what was opened before the failure (hooks check for None)
            raise
        self.state = "inactive"

    def activate(self) -> None:
        if self.state != "inactive":
            raise DriverStateError(f"{self.name}: activate() in state {self.state!r} (configure first)")
        self._on_activate()
        self.state = "active"

    def deactivate(self) -> None:
        if self.state != "active":
            raise DriverStateError(f"{self.name}: deactivate() in state {self.state!r}")
        try:
            self._write(Command.zero())
        finally:
            self._on_deactivate()
            self.state = "inactive"

    def close(self) -> None:
        if self.state == "finalized":
            return
        try:
            if self.state == "active":
                self.deactivate()
        finally:
            if self.state != "unconfigured":
                self._on_close()
            self.state = "finalized"

    def __enter__(self) -> "Driver":
        try:
            if self.state == "unconfigured":
                self.configure()
            if self.state == "inactive":
                self.activate()
        except BaseException:
            self.close()          # ``with`` does not call __exit__ when __enter__ fails
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- I/O -------------------------------------------------------------------
    def read(self) -> Observation:
        self._require_active("read")
        return self._read()

    def write(self, cmd: Command) -> Command:
        """Send (v, ω, ϖ); returns what was actually sent (after the backend's clamping
        to its motor limits), which is what the trace records."""
        self._require_active("write")
        sent = self._write(cmd)
        return cmd if sent is None else sent

    def advance(self, dt: float) -> None:
        """Advance simulated time by ``dt`` (one control period)."""
        self._require_active("advance")
        if not self.simulated:
            raise DriverStateError(f"{self.name}: runs on the wall clock, advance() is for simulators")
        self._advance(dt)

    def ground_truth(self) -> GroundTruth | None:
        return None

    def info(self) -> dict:
        """Backend facts for the run summary."""
        return {}

    def report(self) -> dict:
        """Sections this backend adds to the run summary after the run (CAN counts)."""
        return {}

    @classmethod
    def worker_options(cls, options: dict) -> dict:
        """``options`` for one of many runs in a long-lived worker process (a campaign's):
        where the backend can share something costly between runs, it adds it here."""
        return options

    @classmethod
    def close_worker(cls) -> None:
        """Release what ``worker_options`` shared, when the worker process ends."""

    @classmethod
    def findings(cls, summary: dict, Ts: float) -> list[tuple[str, str]]:
        """What this backend's sections of a run's ``summary`` say went wrong, each as
        (the final line's few words, or "" for none; the summary's warning)."""
        return []

    def _require_active(self, what: str) -> None:
        if self.state != "active":
            raise DriverStateError(f"{self.name}: {what}() in state {self.state!r} (activate first)")

    # -- hooks -------------------------------------------------------------------
    def _on_configure(self) -> None: ...
    def _on_activate(self) -> None: ...
    def _on_deactivate(self) -> None: ...
    def _on_close(self) -> None: ...

    @abstractmethod
    def _read(self) -> Observation: ...

    @abstractmethod
    def _write(self, cmd: Command) -> Command | None: ...

    def _advance(self, dt: float) -> None:
        raise NotImplementedError
