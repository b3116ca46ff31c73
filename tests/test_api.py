"""The package's top level and the short reprs that Jupyter shows."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import fulcrum_analysis as fa
from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import read_session, write_session
from tests._report_sessions import make_session


def test_the_top_level_names_are_the_entry_points() -> None:
    from fulcrum_analysis.report.cohort import report_cohort
    from fulcrum_analysis.report.results import read_results
    from fulcrum_analysis.sim.cohort import simulate_cohort

    assert fa.read_session is read_session and fa.write_session is write_session
    assert fa.analyze_session is analyze_session
    assert fa.report_cohort is report_cohort and fa.simulate_cohort is simulate_cohort
    assert fa.read_results is read_results
    assert sorted(n for n in fa.__all__ if n != "__version__") == sorted(fa._EXPORTS)
    assert all(getattr(fa, n) is not None for n in fa.__all__)


def test_importing_the_package_does_not_import_matplotlib() -> None:
    code = "import sys, fulcrum_analysis; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_session_and_analysis_show_a_summary_not_their_arrays(tmp_path: Path) -> None:
    s = make_session("patient-01", n=1500, seed=1)
    write_session(s, tmp_path / "p.mcap")
    s = read_session(tmp_path / "p.mcap")
    text = repr(s)
    assert text.startswith("Session(patient_id=patient-01, file=") and "samples=1500" in text
    assert f"events={len(s.events)}" in text and len(text) < 300 and "\n" not in text
    a = analyze_session(s)
    text = repr(a)
    x, y, z = a.fit.fulcrum_mm
    assert f"A_mm=({x:.2f}, {y:.2f}, {z:.2f})" in text and len(text) < 400
    assert f"mean_error_norm_mm={a.mean_error_norm_mm:.2f}" in text
    page = a._repr_html_()
    assert page.startswith("<table><caption>SessionAnalysis</caption>") and len(page) < 2000
    assert "<th style='text-align:left'>patient_id</th>" in page


def test_a_hostile_id_is_escaped_in_the_html_repr() -> None:
    s = make_session('<script>alert("x")</script>', n=600, seed=5)
    assert "<script" not in s._repr_html_() and "&lt;script&gt;" in s._repr_html_()
    assert "\x1b" not in repr(make_session("a\x1b[2Jb", n=600, seed=5))


@pytest.mark.slow
def test_a_cohort_report_shows_where_it_is_and_its_mean(tmp_path: Path) -> None:
    from fulcrum_analysis.report.cohort import write_report
    from fulcrum_analysis.report.patient import PatientOptions, result_from_session

    opts = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)
    res = result_from_session(make_session("p1", n=900, seed=2), opts, file_name="p1.mcap")
    rep = write_report([res], tmp_path / "r", workers=1)
    text = repr(rep)
    assert text.startswith(f"CohortReport(index_html={rep.index_html}, sessions_analysed=1,")
    assert f"mean_error_mm={rep.metric('mean_error_mm'):.2f})" in text
    assert "<caption>CohortReport</caption>" in rep._repr_html_()


def test_dir_lists_the_entry_points_and_not_the_typing_names() -> None:
    names = dir(fa)
    for name in ("read_session", "write_session", "analyze_session", "simulate_cohort",
                 "report_cohort", "run_control_study", "cohort_interval", "CohortReport",
                 "compare_reports", "json_schema", "read_results",
                 "Session", "SessionAnalysis", "ControlStudy", "__version__"):  # fmt: skip
        assert name in names and name in fa.__all__
    assert "TYPE_CHECKING" not in names and "Any" not in names
    from fulcrum_analysis.report.cohort import CohortReport
    from fulcrum_analysis.sim.control import ControlStudy

    assert fa.CohortReport is CohortReport and fa.ControlStudy is ControlStudy


def _one_line_and_a_small_table(obj: object, name: str) -> str:
    text = repr(obj)
    assert text.startswith(f"{name}(") and "\n" not in text and len(text) < 200, text
    page = obj._repr_html_()  # type: ignore[attr-defined]
    assert page.startswith(f"<table><caption>{name}</caption>") and len(page) < 2000
    return text


def test_the_control_study_prints_table_1_not_its_arrays(control_study_seed0: Any) -> None:
    study = control_study_seed0  # run_control_study(seed=0), shared (tests/conftest.py)
    text = _one_line_and_a_small_table(study, "ControlStudy")
    errors = " / ".join(f"{r.estimator} {r.mean_error_mm:.2f}" for r in study.runs)
    assert f"seed=0, structure={study.structure}, mean_error_mm={errors})" in text
    for run in study.runs:
        assert f"{run.estimator}_mean_error_mm</th>" in study._repr_html_()
        run_text = _one_line_and_a_small_table(run, "ControlRun")
        assert f"steps={len(run.steps)}" in run_text and f"periods={len(run.t_s)}" in run_text


def test_a_cohort_interval_shows_its_estimate_and_ends() -> None:
    values = [[1.0, 1.2], [0.8, 1.1, 0.9], [1.3], [1.0, 0.7]]
    ci = fa.cohort_interval(values, method="t")
    text = repr(ci)
    assert "\n" not in text and len(text) < 200 and f"{ci.estimate:.2f} mm" in text
    page = ci._repr_html_()
    assert page.startswith("<table><caption>CohortInterval</caption>") and len(page) < 2000
    assert f"<td style='text-align:left'>{ci.format_interval()}</td>" in page


def test_a_report_is_built_in_memory_then_written_as_built(tmp_path: Path) -> None:
    from fulcrum_analysis._atomic import MANIFEST_NAME
    from fulcrum_analysis.report.cohort import build_report
    from fulcrum_analysis.report.patient import FailedSession, PatientOptions, result_from_session

    opts = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)
    res = result_from_session(make_session("p1", n=900, seed=2), opts, file_name="p1.mcap")
    failed = FailedSession("p2.mcap", "", "p2.mcap: broken")
    built = build_report([res, failed], workers=1, title="T", formats=("png", "svg"))
    assert built.out_dir is None and built.index_html is None and built.files == ()
    assert not any(tmp_path.iterdir())  # building writes nothing
    assert repr(built).startswith("CohortReport(index_html=None, sessions_analysed=1, ")
    assert {"index.html", "summary.json", "tables/sites.csv", "figures/01-p1-axes.svg",
            "results/01-p1.json", "results/failed-01.json"} <= set(built.contents)  # fmt: skip
    a = built.write(tmp_path / "a")
    b = built.write(tmp_path / "b")
    assert a.out_dir == tmp_path / "a" and a.index_html == tmp_path / "a" / "index.html"
    assert a.files == b.files == tuple(sorted([*built.contents, MANIFEST_NAME]))
    for rel, data in built.contents.items():  # each file as built, byte for byte
        on_disk = (tmp_path / "b" / rel).read_bytes()
        assert on_disk == (data.encode("utf-8") if isinstance(data, str) else data), rel
    assert built.out_dir is None  # writing returns a new record; the built one is unchanged
