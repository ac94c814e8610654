"""Lazy registry of backends by name; packages add theirs with the entry-point
group ``harness.drivers`` (``name = "module:Class"``), or name one as ``module:Class``."""

from __future__ import annotations

import functools
import importlib
from importlib.metadata import entry_points

from drivers.errors import DriverConfigurationError

_BUILTIN = {
    "kinematic": "drivers.kinematic:KinematicDriver",
    "pybullet": "drivers.pybullet:PyBulletDriver",
    "hil": "drivers.can.hil:HilDriver",
    "robot": "drivers.robot:RobotDriver",
}
_extra: dict[str, str] = {}


def register(name: str, target: str) -> None:
    """Register ``module:Class`` under ``name`` (imported only when used)."""
    _extra[name] = target


@functools.cache
def _plugins() -> tuple[tuple[str, str], ...]:
    """The ``harness.drivers`` entry points, read once a process: the scan of every
    installed distribution is slow against a short kinematic run, and each run looks
    a backend up twice."""
    return tuple((ep.name, ep.value) for ep in entry_points(group="harness.drivers"))


def _table() -> dict[str, str]:
    table = dict(_BUILTIN)
    for name, value in _plugins():
        table.setdefault(name, value)
    table.update(_extra)
    return table


def available() -> list[str]:
    return sorted(_table())


def get_driver_class(name: str):
    """The class registered as ``name``; a ``module:Class`` name is imported as it is
    (a backend that needs no registration, e.g. in a campaign's worker processes)."""
    table = _table()
    if name not in table and ":" in name:
        table[name] = name
    if name not in table:
        raise DriverConfigurationError(f"unknown driver {name!r}; available: {', '.join(sorted(table))}")
    module, _, cls = table[name].partition(":")
    try:
        found = getattr(importlib.import_module(module), cls)
    except Exception as exc:        # a plugin's import may fail any way: it is that backend's fault alone
        raise DriverConfigurationError(f"driver {name!r} ({table[name]}) cannot be loaded: {exc}") from exc
    from drivers.base import Driver
    if not (isinstance(found, type) and issubclass(found, Driver)):
        raise DriverConfigurationError(f"driver {name!r} ({table[name]}) is not a drivers.base.Driver subclass")
    return found


def create(name: str, scenario, **options):
    return get_driver_class(name)(scenario, **options)
