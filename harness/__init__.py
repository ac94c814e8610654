"""Hardware-in-the-loop style test harness for the occlusion- and obstacle-avoiding
visual servoing controller of the seed paper."""

__version__ = "0.1.0"
