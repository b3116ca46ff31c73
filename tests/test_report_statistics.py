"""The report's cohort statistics: intervals per definition and group, and their figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest

from fulcrum_analysis import cohort_interval
from fulcrum_analysis.analysis import FULCRUM_DEFINITIONS, analyze_session
from fulcrum_analysis.report.figures import (
    cohort_boxplot_figure,
    sensitivity_figure,
    site_errors_figure,
)
from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.report.statistics import interval_summary, interval_table
from fulcrum_analysis.report.tables import site_table
from fulcrum_analysis.sites import site_sort_key
from tests._report_sessions import make_session

OPTS = PatientOptions(window_s=None, max_lines=30)


@pytest.fixture(scope="module")
def sessions() -> list:
    return [
        make_session("p1", n=1500, seed=1),
        make_session("p2", n=1200, seed=2, n_targeted=0, drift_mm=6.0),
        make_session("p3", n=1300, seed=3, n_targeted=1),
        make_session("p1", n=1100, seed=4),  # a second session of p1: resampled with it
    ]


@pytest.fixture(scope="module")
def table(sessions: list) -> pd.DataFrame:
    results = [result_from_session(s, OPTS, file_name=f"{k}.mcap") for k, s in enumerate(sessions)]
    return interval_table(results)


def _norms(sessions: list, name: str, keep=lambda site: True) -> list[np.ndarray]:
    """Per patient (p1, p2, p3) the |eps| of its cores under a definition, from the analysis."""
    out: dict[str, list[float]] = {}
    for s in sessions:
        d = analyze_session(s).definitions[name]
        out.setdefault(s.patient_id, []).extend(x.error_norm_mm for x in d.sites if keep(x.site))
    return [np.array(out[p]) for p in ("p1", "p2", "p3")]


def test_every_definition_has_its_cohort_interval_resampling_patients(sessions, table) -> None:
    for name in FULCRUM_DEFINITIONS:
        row = table[(table["definition"] == name) & (table["group"] == "all")].iloc[0]
        norms = _norms(sessions, name)
        if not any(a.size for a in norms):  # these sessions never stop: no hold
            assert name == "holds" and row["note"] == "not computed for any session"
            assert np.isnan(row["mean_error_mm"])
            continue
        ref = cohort_interval(norms)
        assert row["n_patients"] == 3 and row["n_cores"] == ref.n_cores
        assert row["mean_error_mm"] == pytest.approx(ref.estimate, rel=1e-12)
        assert (row["ci95_low_mm"], row["ci95_high_mm"]) == pytest.approx((ref.low, ref.high))
        assert row["method"] == "t" and pd.isna(row["n_resamples"])  # 3 patients: too few


def test_systematic_targeted_and_per_site_rows(sessions, table) -> None:
    sys_ = _norms(sessions, "all", lambda s: not s.startswith("T"))
    tgt = _norms(sessions, "all", lambda s: s.startswith("T"))
    diff = cohort_interval(sys_, minus=tgt)
    row = table[(table["definition"] == "all") & (table["group"] == "systematic - targeted")]
    assert row.iloc[0]["mean_error_mm"] == pytest.approx(diff.estimate, rel=1e-12)
    assert row.iloc[0]["n_patients"] == 2  # p2 has no targeted core
    rbl = table[(table["definition"] == "survey") & (table["group"] == "RBL")].iloc[0]
    ref = cohort_interval(_norms(sessions, "survey", lambda s: s == "RBL"))
    assert rbl["mean_error_mm"] == pytest.approx(ref.estimate, rel=1e-12)
    summary = interval_summary(table)
    assert summary["mean_error_mm_ci95"] == [
        pytest.approx(cohort_interval(_norms(sessions, "all")).low),
        pytest.approx(cohort_interval(_norms(sessions, "all")).high),
    ]
    how = summary["interval"]
    assert (how["method"], how["methods_used"], how["n_resamples"], how["seed"]) == (
        "studentized", ["t"], None, None)  # fmt: skip
    assert how["description"].startswith("studentized (bootstrap-t) bootstrap over patients")
    assert summary["systematic_minus_targeted_mm"] == pytest.approx(diff.estimate)
    assert list(summary["definitions"]) == list(FULCRUM_DEFINITIONS)


def test_five_patients_get_the_studentized_interval_of_9999_resamples() -> None:
    sessions = [make_session(f"q{k}", n=700, seed=10 + k) for k in range(5)]
    results = [result_from_session(s, OPTS, file_name=f"q{k}.mcap") for k, s in enumerate(sessions)]
    table = interval_table(results)
    row = table[(table["definition"] == "all") & (table["group"] == "all")].iloc[0]
    norms = [np.array([x.error_norm_mm for x in analyze_session(s).definitions["all"].sites])
             for s in sessions]  # fmt: skip
    ref = cohort_interval(norms)
    assert (ref.method, ref.n_resamples) == ("studentized", 9999)
    assert (row["method"], row["n_resamples"]) == ("studentized", 9999)
    assert (row["ci95_low_mm"], row["ci95_high_mm"]) == pytest.approx((ref.low, ref.high))
    how = interval_summary(table)["interval"]
    assert (how["method"], how["n_resamples"], how["seed"], how["decimals"]) == (
        "studentized",
        9999,
        0,
        1,
    )
    assert "studentized" in how["methods_used"]


def test_sensitivity_figure_marks_the_paper_and_each_interval(table) -> None:
    fig = sensitivity_figure(table, paper_mm=7.5)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == list(FULCRUM_DEFINITIONS)
    paper = [ln for ln in ax.lines if ln.get_gid() == "paper"]
    assert len(paper) == 1 and paper[0].get_ydata()[0] == 7.5
    means = next(c for c in ax.collections if c.get_gid() == "means").get_offsets()[:, 1]
    rows = table[table["group"] == "all"]
    np.testing.assert_allclose(means, rows["mean_error_mm"].dropna())
    assert [t.get_text() for t in ax.texts] == ["not computed"]  # holds: no session has one


def test_fig8_shows_the_interval_and_fig7_the_sd_from_a(sessions) -> None:
    results = [result_from_session(s, OPTS, file_name=f"{k}.mcap") for k, s in enumerate(sessions)]
    fig = cohort_boxplot_figure(site_table(results), mean_ci_mm=(4.0, 6.0))
    band = [p for p in fig.axes[0].patches if p.get_gid() == "cohort-mean-ci"]
    assert len(band) == 1
    y0, height = band[0].get_y(), band[0].get_height()  # data units along y
    assert (y0, y0 + height) == (4.0, 6.0)
    a = analyze_session(sessions[0])
    fig7 = site_errors_figure(a.sites_frame())  # the frame carries the error bars' column
    bars = [c for c in fig7.axes[1].collections if c.get_gid() == "sd-from-A"]
    assert len(bars) == 1 and len(bars[0].get_segments()) == len(a.sites)
    # the bar above each norm is the sd of |eps|: A's serial tip covariance projected on eps's
    # direction, not the sqrt of its trace (the 3D rms, larger)
    by_site = {s.site: s for s in a.sites}
    order = sorted(by_site, key=site_sort_key)  # the figure's order
    for seg, name in zip(bars[0].get_segments(), order, strict=True):
        s = by_site[name]
        u = s.error_mm / np.linalg.norm(s.error_mm)
        expected = float(np.sqrt(u @ s.predicted_cov_serial_mm2 @ u))
        assert seg[1][1] - s.error_norm_mm == pytest.approx(expected, rel=1e-9)
        assert expected < s.predicted_sd_serial_mm
    assert "±1 sd of |eps| from A (serial)" in fig7.axes[1].get_legend_handles_labels()[1]


def test_report_warns_about_cores_outside_a_hold(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fulcrum_analysis.cli import app
    from fulcrum_analysis.io import write_session

    cohort = tmp_path / "cohort"
    cohort.mkdir()
    session = make_session("p9", n=900, seed=9, n_targeted=0)
    write_session(session, cohort / "p9.mcap")
    args = ["report", str(cohort), "-o", str(tmp_path / "out"), "--workers", "1"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    warnings = [ln for ln in result.stderr.splitlines() if "not inside a locked hold" in ln]
    assert len(warnings) == len(session.events)  # this probe never stops
    first = analyze_session(session).sites[0]
    assert warnings[0] == (
        f"warning: p9.mcap: core {first.site} at {first.t_s:.1f} s is not inside a locked hold "
        "(a late event stamp, or a core taken while the probe moved)"
    )
