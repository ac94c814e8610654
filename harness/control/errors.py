class ParameterError(ValueError):
    """An invalid control parameter; ``name`` is the offending parameter."""

    def __init__(self, name: str, reason: str):
        self.name = name
        self.reason = reason
        super().__init__(f"{name}: {reason}")
