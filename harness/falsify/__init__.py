"""Falsification: a search over a family's draws for the failures random campaigns
miss (harness.falsify.search), shrunk (shrink) and grouped by mechanism (cluster),
with the failure rate they imply under the family's own distribution."""

from harness.falsify.falsify import Falsify, FalsifySpec, format_report

__all__ = ["Falsify", "FalsifySpec", "format_report"]
