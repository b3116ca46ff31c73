"""fulcrum-analysis: fixed-fulcrum tip errors and on-line lever models for free-wrist robots.

Layers, lowest first (docs/design/layers.md): :mod:`fulcrum_analysis.errors` and
:mod:`fulcrum_analysis.core` (maths), :mod:`fulcrum_analysis.session` and
:mod:`fulcrum_analysis.sites` (records), :mod:`fulcrum_analysis.io` (MCAP files),
:mod:`fulcrum_analysis.sim` (simulator), :mod:`fulcrum_analysis.report` (figures, tables, HTML)
and :mod:`fulcrum_analysis.cli` (the command line).

The main entry points are here too (imported when first used, so ``import fulcrum_analysis``
stays light): :func:`read_session`, :func:`write_session`, :func:`analyze_session`,
:func:`simulate_cohort`, :func:`report_cohort`, :func:`run_control_study`,
:func:`cohort_interval` (the cohort mean's interval, patients as clusters), and the records
:class:`Session` and :class:`SessionAnalysis`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fulcrum_analysis._version import __version__

if TYPE_CHECKING:
    from fulcrum_analysis.analysis import SessionAnalysis, analyze_session
    from fulcrum_analysis.core.interval import cohort_interval
    from fulcrum_analysis.io import read_session, write_session
    from fulcrum_analysis.report.cohort import report_cohort
    from fulcrum_analysis.session import Session
    from fulcrum_analysis.sim.cohort import simulate_cohort
    from fulcrum_analysis.sim.control import run_control_study

#: Each public name of the top level and the module that defines it.
_EXPORTS = {
    "Session": "fulcrum_analysis.session",
    "SessionAnalysis": "fulcrum_analysis.analysis",
    "analyze_session": "fulcrum_analysis.analysis",
    "cohort_interval": "fulcrum_analysis.core.interval",
    "read_session": "fulcrum_analysis.io",
    "write_session": "fulcrum_analysis.io",
    "report_cohort": "fulcrum_analysis.report.cohort",
    "simulate_cohort": "fulcrum_analysis.sim.cohort",
    "run_control_study": "fulcrum_analysis.sim.control",
}

__all__ = [
    "Session",
    "SessionAnalysis",
    "__version__",
    "analyze_session",
    "cohort_interval",
    "read_session",
    "report_cohort",
    "run_control_study",
    "simulate_cohort",
    "write_session",
]


def __getattr__(name: str) -> Any:
    """The entry points, imported on first use (the report pulls in matplotlib)."""
    if name not in _EXPORTS:
        raise AttributeError(f"module 'fulcrum_analysis' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(_EXPORTS[name]), name)
