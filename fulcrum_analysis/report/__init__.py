"""report layer (docs/design/layers.md): the paper's figures, tables and the cohort's HTML report.

======================================================  ==========================================
:func:`~fulcrum_analysis.report.cohort.report_cohort`   analyse a directory of sessions and write
                                                        figures, CSV tables, summary.json and a
                                                        self-contained index.html (atomically)
:func:`~fulcrum_analysis.report.cohort.build_report`    the report of patients already analysed,
                                                        built in memory: a
                                                        :class:`~fulcrum_analysis.report.cohort.CohortReport`
                                                        whose ``write(out_dir)`` writes it
:func:`~fulcrum_analysis.report.cohort.write_report`    both at once
:func:`~fulcrum_analysis.report.cohort.analyze_cohort`  the per-patient work mapped through an
                                                        executor, without writing anything
:mod:`~fulcrum_analysis.report.figures`                 Fig. 6, 7, 8 and the moving fulcrum, each
                                                        a function that returns a Figure
:mod:`~fulcrum_analysis.report.tables`                  per-site, per-patient, cohort tables
:mod:`~fulcrum_analysis.report.reproduce`               ``reports/``: the paper reproduced on the
                                                        default synthetic cohort
======================================================  ==========================================

The submodules are imported on demand, so ``import fulcrum_analysis.report.figures`` does not load
the MCAP reader or the simulator.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["analyze_cohort", "build_report", "report_cohort", "write_report"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("fulcrum_analysis.report.cohort"), name)
    raise AttributeError(f"module 'fulcrum_analysis.report' has no attribute {name!r}")
