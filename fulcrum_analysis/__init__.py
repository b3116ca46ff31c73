"""fulcrum-analysis: fixed-fulcrum tip errors and on-line lever models for free-wrist robots.

Layers, lowest first (docs/design/layers.md): :mod:`fulcrum_analysis.errors` and
:mod:`fulcrum_analysis.core` (maths), :mod:`fulcrum_analysis.session` and
:mod:`fulcrum_analysis.sites` (records), :mod:`fulcrum_analysis.io` (MCAP files),
:mod:`fulcrum_analysis.sim` (simulator), :mod:`fulcrum_analysis.report` (figures, tables, HTML)
and :mod:`fulcrum_analysis.cli` (the command line).

The entry points a notebook or a script needs are here too, imported when first used (so
``import fulcrum_analysis`` stays light, and ``dir(fulcrum_analysis)`` lists them):

- reading and writing: :func:`read_session`, :func:`write_session` (:class:`LoadOptions`: the
  topics, frames and robot model a recording is read with);
- one session: :func:`analyze_session` -> :class:`SessionAnalysis` of a :class:`Session`;
- a cohort: :func:`simulate_cohort` (:class:`ProcedureParams`), :func:`report_cohort` ->
  :class:`CohortReport`, :func:`cohort_interval` -> :class:`CohortInterval` (the cohort mean's
  interval, patients as clusters), :func:`compare_reports` (two finished reports side by side),
  :func:`read_results` (a finished report's sessions read back from its result records);
- the documents' JSON schemas: :func:`json_schema` (``"analyze-output"``, ``"session-metadata"``,
  ``"result-record"``);
- the closed-loop control study: :func:`run_control_study` -> :class:`ControlStudy`.

Each result prints as one short line and shows as a small table in Jupyter.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fulcrum_analysis._resources import json_schema
    from fulcrum_analysis._version import __version__
    from fulcrum_analysis.analysis import SessionAnalysis, analyze_session
    from fulcrum_analysis.core.interval import CohortInterval, cohort_interval
    from fulcrum_analysis.io import LoadOptions, read_session, write_session
    from fulcrum_analysis.report.cohort import CohortReport, report_cohort
    from fulcrum_analysis.report.compare import compare_reports
    from fulcrum_analysis.report.results import read_results
    from fulcrum_analysis.session import Session
    from fulcrum_analysis.sim.cohort import simulate_cohort
    from fulcrum_analysis.sim.control import ControlStudy, run_control_study
    from fulcrum_analysis.sim.procedure import ProcedureParams

#: Each public name of the top level and the module that defines it.
_EXPORTS = {
    "CohortInterval": "fulcrum_analysis.core.interval",
    "CohortReport": "fulcrum_analysis.report.cohort",
    "ControlStudy": "fulcrum_analysis.sim.control",
    "LoadOptions": "fulcrum_analysis.io",
    "ProcedureParams": "fulcrum_analysis.sim.procedure",
    "Session": "fulcrum_analysis.session",
    "SessionAnalysis": "fulcrum_analysis.analysis",
    "analyze_session": "fulcrum_analysis.analysis",
    "cohort_interval": "fulcrum_analysis.core.interval",
    "compare_reports": "fulcrum_analysis.report.compare",
    "json_schema": "fulcrum_analysis._resources",
    "read_results": "fulcrum_analysis.report.results",
    "read_session": "fulcrum_analysis.io",
    "write_session": "fulcrum_analysis.io",
    "report_cohort": "fulcrum_analysis.report.cohort",
    "simulate_cohort": "fulcrum_analysis.sim.cohort",
    "run_control_study": "fulcrum_analysis.sim.control",
}

__all__ = [
    "CohortInterval",
    "CohortReport",
    "ControlStudy",
    "LoadOptions",
    "ProcedureParams",
    "Session",
    "SessionAnalysis",
    "__version__",
    "analyze_session",
    "cohort_interval",
    "compare_reports",
    "json_schema",
    "read_results",
    "read_session",
    "report_cohort",
    "run_control_study",
    "simulate_cohort",
    "write_session",
]


def __getattr__(name: str) -> Any:
    """The entry points, imported on first use (the report pulls in matplotlib), and
    ``__version__`` (importlib.metadata's look-up, also only when asked)."""
    if name == "__version__":
        from fulcrum_analysis._version import __version__

        return __version__
    if name not in _EXPORTS:
        raise AttributeError(f"module 'fulcrum_analysis' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # looked up once
    return value


def __dir__() -> list[str]:
    """The public names (:data:`__all__`) and the module's dunders, for ``dir()`` and completion
    (not the typing names this file imports)."""
    return sorted({*__all__, *(n for n in globals() if n.startswith("__"))})
