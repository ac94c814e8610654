"""The control core's parameter error: the strict config loader's, so a bad value names its file and key."""

from harness.config import ParameterError

__all__ = ["ParameterError"]
