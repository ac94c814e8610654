"""I/O backends behind one driver protocol (see ``drivers.base``)."""

from drivers.base import Command, Driver, GroundTruth, Observation, OccluderPx, TargetFeatures
from drivers.errors import (DriverConfigurationError, DriverError, DriverOperationError,
                            DriverStateError, DriverTimeoutError)
from drivers.registry import available, create, get_driver_class, register

__all__ = [
    "Command", "Driver", "GroundTruth", "Observation", "OccluderPx", "TargetFeatures",
    "DriverError", "DriverConfigurationError", "DriverOperationError", "DriverStateError",
    "DriverTimeoutError", "available", "create", "get_driver_class", "register",
]
