"""One exception tree for every backend."""


class DriverError(Exception):
    """Base of every driver error."""


class DriverConfigurationError(DriverError):
    """The backend cannot be configured from this scenario or its resources."""


class DriverStateError(DriverError):
    """A call out of lifecycle order (e.g. write before activate)."""


class DriverOperationError(DriverError):
    """An I/O operation failed while active."""


class DriverTimeoutError(DriverOperationError):
    """An I/O operation did not complete in time."""
