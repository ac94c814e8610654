"""Backends for the campaign and CLI tests, loaded by ``module:Class`` name (so the
campaign's spawned worker processes find them too)."""

from __future__ import annotations

import os

from drivers.base import Option
from drivers.kinematic import KinematicDriver


def _index(sc) -> int:
    return int(sc.name.rsplit("-", 1)[1])


class RaisingDriver(KinematicDriver):
    """The kinematic backend, raising a plain exception (not a DriverError) a second
    into every run whose scenario index is a multiple of 4."""

    def _advance(self, dt: float) -> None:
        if _index(self.scenario) % 4 == 0 and self.t >= 1.0:
            raise RuntimeError("simulated bug in a backend")
        super()._advance(dt)


class DyingDriver(KinematicDriver):
    """Kills its worker process in every run of scenario index 3 (mod 7)."""

    def _read(self):
        if _index(self.scenario) % 7 == 3 and self.t >= 0.3:
            os._exit(7)
        return super()._read()


class FailingDriver(KinematicDriver):
    """A driver error (a lost connection, say) at t = 0.3 s in every run of scenario
    index 3 (mod 7): the process lives on, the run ends early."""

    def _read(self):
        if _index(self.scenario) % 7 == 3 and self.t >= 0.3:
            from drivers.errors import DriverOperationError
            raise DriverOperationError("fake: the connection to the world was lost")
        return super()._read()


class DiesOnceDriver(KinematicDriver):
    """Kills its worker in the first try of scenario index 3 (mod 7), then runs: the
    marker files in $HARNESS_TEST_MARKERS say which indices already died once."""

    def _read(self):
        i = _index(self.scenario)
        marker = os.path.join(os.environ["HARNESS_TEST_MARKERS"], str(i))
        if i % 7 == 3 and self.t >= 0.3 and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(9)
        return super()._read()


class HangingDriver(KinematicDriver):
    """Never finishes a period of scenario index 1 (mod 5). The others run on exact
    obstacle models: well inside the test's 2 s timeout on a loaded machine."""

    def _on_configure(self):
        from dataclasses import replace
        sc = self.scenario
        self.scenario = replace(sc, sensors=replace(sc.sensors, sonar=replace(sc.sensors.sonar, model="exact")))
        super()._on_configure()

    def _read(self):
        if _index(self.scenario) % 5 == 1:
            import time
            time.sleep(3600)
        return super()._read()


class OptionDriver(KinematicDriver):
    """A plugin backend with a flag of its own on ``harness run``."""

    known_options = frozenset({"sensors", "gain"})
    cli_options = KinematicDriver.cli_options + (Option("--fake-gain", "gain", "a plugin's own option", type=float),)
    seen: list = []

    def _on_configure(self) -> None:
        OptionDriver.seen.append(dict(self.options))
        super()._on_configure()


class SlowRealtimeDriver(KinematicDriver):
    """A real-time backend whose every read takes longer than the 150 ms period (an
    embedded PC too slow for the loop)."""

    simulated = False

    def _read(self):
        import time

        time.sleep(0.2)
        return super()._read()
