"""fulcrum-analysis: fixed-fulcrum tip errors and on-line lever models for free-wrist robots.

Layers, lowest first (see DESIGN.md §2): :mod:`fulcrum_analysis.errors` and
:mod:`fulcrum_analysis.core` (maths), :mod:`fulcrum_analysis.session` and
:mod:`fulcrum_analysis.sites` (records), :mod:`fulcrum_analysis.io` (MCAP files),
:mod:`fulcrum_analysis.sim` (simulator), :mod:`fulcrum_analysis.report` (figures, tables, HTML)
and :mod:`fulcrum_analysis.cli` (the command line).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fulcrum-analysis")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
