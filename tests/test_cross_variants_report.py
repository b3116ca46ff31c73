"""The sensitivity table's rows for the other choices of what ``cross`` leaves out (issue 21 §2).

Below ``cross`` (the core's whole hold and +-15 s), the table shows the cohort mean under
``cross_variants``: a window only, +-15, +-30 and +-60 s. Each row's mean is the pooled mean of
the sessions' own ``cross_variants`` errors.
"""

from __future__ import annotations

import numpy as np

from fulcrum_analysis.analysis import CROSS_VARIANTS
from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.report.reproduce import sensitivity_rows
from fulcrum_analysis.report.statistics import (
    cross_variant_summary,
    interval_summary,
    interval_table,
)
from tests._report_sessions import make_session

OPTS = PatientOptions(window_s=None, max_lines=30)


def test_the_sensitivity_table_has_a_row_per_cross_variant_with_the_sessions_mean() -> None:
    sessions = [make_session("p1", n=1500, seed=1), make_session("p2", n=1300, seed=3)]
    results = [result_from_session(s, OPTS, file_name=f"{k}.mcap") for k, s in enumerate(sessions)]
    variants = cross_variant_summary(results)
    assert list(variants) == list(CROSS_VARIANTS)
    labels = [v["label"] for v in variants.values()]
    assert labels == [
        "cross, window only ±15 s",
        "cross, window only ±30 s",
        "cross, window only ±60 s",
    ]
    for name, v in variants.items():
        pooled = [
            s["error_norm_mm"]
            for r in results
            for s in r.analysis_json["cross_variants"][name]["sites"]
        ]
        assert v["n_cores"] == len(pooled) > 0 and v["n_patients"] == 2
        assert abs(v["mean_error_mm"] - float(np.mean(pooled))) < 1e-12
        lo, hi = v["mean_error_mm_ci95"]
        assert lo <= v["mean_error_mm"] <= hi
    cohort = {**interval_summary(interval_table(results)), "cross_variants": variants}
    rows = sensitivity_rows(cohort)
    names = [row.split(" | ")[0].removeprefix("| ") for row in rows]
    assert names == ["all", "survey", "holds", "sites", "cross", *labels]
    for row, v in zip(rows[5:], variants.values(), strict=True):
        assert row.split(" | ")[2] == f"{v['mean_error_mm']:.2f}"
