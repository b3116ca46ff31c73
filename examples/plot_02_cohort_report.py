"""
A cohort report
===============

Simulate a small synthetic cohort, analyse every session and write the report (HTML, figures,
CSV tables, ``summary.json``), as ``fulcrum-analysis report COHORT_DIR -o OUT_DIR`` does.
"""

import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from fulcrum_analysis.report import figures
from fulcrum_analysis.report.cohort import report_cohort
from fulcrum_analysis.sim.cohort import simulate_cohort
from fulcrum_analysis.sim.procedure import ProcedureParams

workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
cohort = workdir / "sessions"
simulate_cohort(
    cohort,
    n_patients=3,
    seed=0,
    procedure=ProcedureParams(rate_hz=20.0, pace=0.3),
    executor=ThreadPoolExecutor(1),  # any concurrent.futures.Executor
)
report = report_cohort(cohort, workdir / "report", workers=1)
print(f"{len(report.results)} patients analysed, {len(report.failed)} failed")
print(sorted(p.name for p in (workdir / "report").iterdir()))

# %%
# One row per patient
print(report.patients[["patient", "n_sites", "mean_error_mm", "max_error_mm"]].round(2))

# %%
# The tip error at the sites, per patient (the paper's Fig. 8)
fig = figures.cohort_boxplot_figure(report.sites)
