"""Report tables, summary.json and the HTML page, from sessions built in memory."""

from __future__ import annotations

import concurrent.futures as cf
import html
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report import cohort as cohort_mod
from fulcrum_analysis.report.cohort import safe_name, write_report
from fulcrum_analysis.report.patient import (
    FailedSession,
    PatientOptions,
    PatientResult,
    result_from_session,
)
from fulcrum_analysis.report.tables import (
    cohort_summary,
    patient_table,
    site_summary_table,
    site_table,
)
from fulcrum_analysis.report.view3d import view3d_script_tag
from fulcrum_analysis.sim.control import ControlStudy
from fulcrum_analysis.sites import SYSTEMATIC_SITES, site_sort_key
from tests._control_study import control_study_of
from tests._report_sessions import make_session

OPTS = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)


@pytest.fixture(scope="module")
def sessions() -> list:
    return [
        make_session("patient-01", n=1500, seed=1),
        make_session("patient-02", n=1200, seed=2, n_targeted=0, drift_mm=6.0),
        make_session("patient-03", n=1000, seed=3, truth=False, n_targeted=1),
    ]


@pytest.fixture(scope="module")
def results(sessions: list) -> list[PatientResult]:
    return [
        result_from_session(s, OPTS, file_name=f"{s.patient_id}.mcap", sha256="ab" * 32)
        for s in sessions
    ]


def test_site_table_equals_the_analysis_core(sessions: list, results: list) -> None:
    table = site_table(results)
    assert list(table.columns) == [
        "patient", "session", "file", "site", "kind", "t_s",
        "ex_mm", "ey_mm", "ez_mm", "error_norm_mm", "error_norm_sd_serial_mm",
    ]  # fmt: skip
    assert len(table) == 15 + 12 + 13
    for k, s in enumerate(sessions, start=1):
        expected = analyze_session(s).sites_frame()
        expected = expected.iloc[
            sorted(range(len(expected)), key=lambda i: site_sort_key(expected["site"].iloc[i]))
        ].reset_index(drop=True)
        got = table[table["patient"] == s.patient_id].reset_index(drop=True)
        assert set(got["session"]) == {f"0{k}-{s.patient_id}"}
        assert set(got["file"]) == {f"{s.patient_id}.mcap"}
        got = got.drop(columns=["session", "file"])
        pd.testing.assert_frame_equal(got, expected, check_exact=True)
    # scheme order within a patient, systematic sites first
    assert list(table.loc[table["patient"] == "patient-01", "site"]) == [
        *SYSTEMATIC_SITES, "T1", "T2", "T3"
    ]  # fmt: skip


def test_patient_table_equals_the_analysis_core(sessions: list, results: list) -> None:
    table = patient_table(results).set_index("patient")
    # A's sd: the serial (realistic) one first, the independent-noise one named a lower bound
    sd_columns = [c for c in table.columns if c.startswith("fulcrum_sd")]
    assert sd_columns == [
        "fulcrum_sd_serial_x_mm", "fulcrum_sd_serial_y_mm", "fulcrum_sd_serial_z_mm",
        "fulcrum_sd_iid_lower_bound_x_mm", "fulcrum_sd_iid_lower_bound_y_mm",
        "fulcrum_sd_iid_lower_bound_z_mm",
    ]  # fmt: skip
    for s in sessions:
        a = analyze_session(s, window_s=OPTS.window_s)
        row = table.loc[s.patient_id]
        np.testing.assert_array_equal(
            row[["fulcrum_x_mm", "fulcrum_y_mm", "fulcrum_z_mm"]].to_numpy(float),
            a.fit.fulcrum_mm,
        )
        np.testing.assert_allclose(
            row[
                [
                    "fulcrum_sd_iid_lower_bound_x_mm",
                    "fulcrum_sd_iid_lower_bound_y_mm",
                    "fulcrum_sd_iid_lower_bound_z_mm",
                ]
            ].to_numpy(float),
            a.fit.sd_mm,
            rtol=1e-15,
        )
        assert row["mean_error_mm"] == pytest.approx(a.mean_error_norm_mm, rel=1e-15)
        assert row["median_error_mm"] == pytest.approx(a.median_error_norm_mm, rel=1e-15)
        assert row["max_error_mm"] == a.max_error_norm_mm
        norms = a.site_error_norms_mm  # the three statistics evo users expect, from the sites
        assert row["rmse_error_mm"] == pytest.approx(np.sqrt(np.mean(norms**2)), rel=1e-14)
        assert row["sd_error_mm"] == pytest.approx(np.std(norms, ddof=1), rel=1e-14)
        assert row["min_error_mm"] == norms.min()
        assert row["condition_number"] == pytest.approx(a.fit.condition_number, rel=1e-12)
        assert row["axis_rms_mm"] == a.fit.rms_mm
        assert row["n_samples"] == s.n_samples and row["n_sites"] == len(s.events)
        assert a.moving is not None
        np.testing.assert_allclose(
            row[
                ["fulcrum_sd_serial_x_mm", "fulcrum_sd_serial_y_mm", "fulcrum_sd_serial_z_mm"]
            ].to_numpy(float),
            a.fit.sd_serial_mm,
            rtol=1e-15,
        )
        assert row["tracked_lateral_span_mm"] == a.moving.lateral_span_mm
        assert row["tracked_axial_span_mm"] == a.moving.axial_span_mm
        assert "tracked_span_mm" not in row.index  # the 3D span is mostly along-axis wander
        if s.truth.get("fulcrum") is not None:
            m = a.moving.mean_axis
            truth = s.truth["fulcrum"].values
            lateral = truth - np.outer(truth @ m, m)
            diam = np.sqrt(((lateral[:, None] - lateral[None]) ** 2).sum(-1).max())
            assert row["true_lateral_span_mm"] == pytest.approx(diam, rel=1e-9)
            assert row["true_lateral_span_mm"] <= row["true_span_mm"] + 1e-9
    assert table.loc["patient-02", "n_targeted"] == 0
    assert np.isnan(table.loc["patient-02", "mean_error_targeted_mm"])
    assert np.isnan(table.loc["patient-03", "true_span_mm"])
    assert table.loc["patient-01", "true_span_mm"] > 20.0  # planted drift of +-12 mm


def test_cohort_summary_pools_every_core(sessions: list, results: list) -> None:
    failed = [FailedSession("bad.mcap", "", "bad.mcap: truncated")]
    summary = cohort_summary(results, failed).set_index("metric")["value"]
    norms = np.concatenate([analyze_session(s).site_error_norms_mm for s in sessions])
    per_patient = [analyze_session(s).mean_error_norm_mm for s in sessions]
    assert summary["n_sessions"] == 4 and summary["n_patients"] == 3
    assert summary["n_analysed"] == 3
    assert summary["n_failed"] == 1 and summary["n_sites"] == norms.size
    assert summary["mean_error_mm"] == pytest.approx(norms.mean(), rel=1e-14)
    assert summary["max_error_mm"] == norms.max()
    assert summary["mean_of_patient_means_mm"] == pytest.approx(np.mean(per_patient), rel=1e-14)
    assert summary["min_patient_mean_mm"] == pytest.approx(min(per_patient), rel=1e-15)
    assert summary["max_true_span_mm"] == max(r.truth.span_mm for r in results if r.truth)
    lateral = [r.tracked.lateral_span_mm for r in results if r.tracked]
    assert summary["max_tracked_lateral_span_mm"] == max(lateral)
    assert summary["n_patients_tracked_lateral_span_over_20mm"] == sum(v > 20.0 for v in lateral)


def test_analysis_json_is_that_of_analyze_with_the_window(sessions: list, results: list) -> None:
    """The report runs the tracker and the analysis one after the other (memory), same JSON."""
    for s, r in zip(sessions, results, strict=True):
        doc = analyze_session(s, window_s=OPTS.window_s).to_json_dict()
        assert json.dumps(r.analysis_json) == json.dumps(doc)
    too_long = PatientOptions(window_s=1e6)
    r = result_from_session(sessions[0], too_long)
    assert r.tracked is None and r.analysis_json == analyze_session(sessions[0]).to_json_dict()
    assert r.notes == (
        "moving-fulcrum tracker (1e+06 s window) failed: window_s=1e+06 s is longer than the "
        "data (1500 samples over 149.9 s): choose a shorter window",
        *results[0].notes,  # then the analysis's own notes, as with a window that fits
    )


def test_tracked_trajectory_draws_the_serial_band(sessions: list, results: list) -> None:
    for s, r in zip(sessions, results, strict=True):
        mv = analyze_session(s, window_s=OPTS.window_s).moving
        assert mv is not None and r.tracked is not None and r.tracked.sd_mm is not None
        ok = mv.valid
        serial = mv.sd_serial_mm[ok]
        # every kept point's sd is the serial one of some window (subsampled in time order)
        idx = np.searchsorted(mv.t_mid_s[ok], r.tracked.t_s)
        np.testing.assert_array_equal(r.tracked.sd_mm, serial[idx])
        assert np.all(serial >= np.sqrt(np.diagonal(mv.cov_mm2[ok], axis1=1, axis2=2)) - 1e-12)
        assert r.tracked.lateral_span_mm == mv.lateral_span_mm
        assert r.tracked.lateral_path_mm == mv.lateral_travel_mm


def test_site_summary_table_aggregates_the_core_per_site(sessions: list, results: list) -> None:
    table = site_summary_table(results).set_index("site")
    assert list(table.index) == [*SYSTEMATIC_SITES, "T1", "T2", "T3"]
    frames = pd.concat([analyze_session(s).sites_frame() for s in sessions])
    for label, group in frames.groupby("site"):
        row = table.loc[label]
        assert row["n_cores"] == len(group)
        assert row["mean_error_mm"] == pytest.approx(group["error_norm_mm"].mean(), rel=1e-14)
        assert row["max_error_mm"] == group["error_norm_mm"].max()
        assert row["mean_ez_mm"] == pytest.approx(group["ez_mm"].mean(), rel=1e-12, abs=1e-12)
    # patient-01 has T1-T3, patient-02 none, patient-03 only T1
    assert table.loc["T1", "n_cores"] == 2 and table.loc["T3", "n_cores"] == 1
    assert table.loc["RBL", "n_cores"] == 3 and table.loc["T2", "kind"] == "targeted"


def test_safe_name_strips_path_and_markup() -> None:
    assert safe_name("patient-01") == "patient-01"
    assert safe_name("../../etc/passwd") == "etc_passwd"
    assert safe_name("<script>alert(1)</script>") == "script_alert_1_script"
    assert safe_name("...") == "patient"


def test_write_report_files_html_and_summary(tmp_path: Path, results: list) -> None:
    out = tmp_path / "report"
    failed = FailedSession("broken.mcap", "cd" * 32, "broken.mcap: chunk CRC mismatch")
    rep = write_report([results[0], failed, *results[1:]], out, workers=1, options=OPTS,
                       title="Test cohort", command_line="pytest")  # fmt: skip
    assert rep.out_dir == out and rep.index_html.is_file()
    expected = {
        "index.html", "summary.json", "tables/sites.csv", "tables/patients.csv",
        "tables/site_summary.csv",
        "tables/cohort_summary.csv", "figures/cohort-boxplot.png",
        ".fulcrum-analysis-files",  # the list of these files (a user's own are told apart)
        "tables/cohort_intervals.csv", "figures/sensitivity.png",
    } | {f"patients/0{k}-patient-0{k}.json" for k in (1, 2, 3)} | {
        f"results/0{k}-patient-0{k}.json" for k in (1, 2, 3)  # what the report is drawn from
    } | {"results/failed-01.json"} | {
        f"figures/0{k}-patient-0{k}-{fig}.png"  # PNG only unless asked for (formats=)
        for k in (1, 2, 3) for fig in ("sites", "axes", "trajectory")
    }  # fmt: skip
    assert set(rep.files) == expected
    assert {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} == expected
    assert [p.name for p in tmp_path.iterdir()] == ["report"]  # no temporary left behind

    # CSVs read back equal the in-memory tables
    sites = pd.read_csv(out / "tables/sites.csv")
    np.testing.assert_allclose(sites["error_norm_mm"], rep.sites["error_norm_mm"], rtol=1e-9)
    assert list(sites["site"]) == list(rep.sites["site"])

    doc = json.loads((out / "summary.json").read_text())
    assert doc["generator"] == cohort_mod.GENERATOR
    assert doc["cohort"]["n_patients"] == 3 and doc["cohort"]["n_failed"] == 1
    assert doc["cohort"]["mean_error_mm"] == pytest.approx(rep.metric("mean_error_mm"))
    assert [p["patient"] for p in doc["patients"]] == ["patient-01", "patient-02", "patient-03"]
    assert doc["patients"][1]["mean_error_targeted_mm"] is None  # NaN is not JSON
    assert len(doc["patients"][0]["sites"]) == 15
    assert doc["failed"] == [{"file": "broken.mcap", "error": "broken.mcap: chunk CRC mismatch"}]
    assert doc["provenance"]["command_line"] == "pytest"
    # the cohort mean's interval over patients, for the paper's definition and every other
    lo, hi = doc["cohort"]["mean_error_mm_ci95"]
    assert lo < doc["cohort"]["mean_error_mm"] < hi
    defs = doc["cohort"]["definitions"]
    assert list(defs) == ["all", "survey", "holds", "sites", "cross"]
    assert defs["all"]["mean_error_mm"] == pytest.approx(doc["cohort"]["mean_error_mm"])
    assert defs["all"]["mean_error_mm_ci95"] == [lo, hi]
    how = doc["cohort"]["interval"]
    assert (how["method"], how["confidence"]) == ("studentized", 0.95)
    # 3 patients: too few distinct resamples for the studentized interval, so every row is t
    assert (how["methods_used"], how["n_resamples"], how["seed"]) == (["t"], None, None)
    intervals = pd.read_csv(out / "tables/cohort_intervals.csv")
    first = intervals.iloc[0]
    assert (first["definition"], first["group"]) == ("all", "all")
    assert first["ci95_low_mm"] == pytest.approx(lo) and first["n_patients"] == 3
    assert first["method"] == "t" and np.isnan(first["n_resamples"])
    assert [i["file"] for i in doc["provenance"]["inputs"]] == [
        "patient-01.mcap", "broken.mcap", "patient-02.mcap", "patient-03.mcap"
    ]  # fmt: skip

    page = rep.index_html.read_text()
    assert "<title>Test cohort</title>" in page
    assert "http://" not in page.replace("http://www.w3.org", "")  # nothing fetched from a network
    headings = re.findall(r"<h2>(.*?)</h2>", page)
    assert headings == ["Cohort summary", "Cohort statistics and fulcrum definitions",
                        "Patient patient-01", "Patient patient-02",
                        "Patient patient-03", "Provenance"]  # fmt: skip
    assert page.count("data:image/png;base64,") == 2 + 3 * 3
    assert f'data-metric="mean_error_mm">{rep.metric("mean_error_mm"):.2f}<' in page
    assert f"{results[0].sites['error_norm_mm'].mean():.2f}" in page
    assert "Sessions that could not be analysed (1)" in page
    assert "<h3>Per biopsy site, over the cohort</h3>" in page
    assert "broken.mcap: chunk CRC mismatch" in page
    assert "cd" * 32 in page and "ab" * 32 in page  # SHA-256 of the inputs
    assert "fulcrum-analysis " in page and "<code>pytest</code>" in page
    # a t interval is exact arithmetic: its ends to 0.01 mm, the method named beside them
    assert f'<td class="text">{lo:.2f} to {hi:.2f}</td><td class="text">t</td>' in page
    assert "fewer than 5 patients its interval is the t interval instead" in page


def test_patient_id_with_script_is_escaped(tmp_path: Path) -> None:
    evil = '<script>alert("x")</script>'
    res = result_from_session(make_session(evil, n=600, seed=5), OPTS, file_name="<b>.mcap")
    failed = FailedSession("<img src=x onerror=alert(1)>.mcap", "", "<i>bad</i>")
    rep = write_report([res, failed], tmp_path / "r", workers=1)
    page = rep.index_html.read_text()
    own = view3d_script_tag()  # the page's one script, its 3D views' (issue 25 §6): no other
    assert page.count(own) == 1
    page = page.replace(own, "")
    assert "<script" not in page and "<img src=x" not in page and "<i>bad" not in page
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;" in page
    assert "&lt;img src=x onerror=alert(1)&gt;.mcap" in page
    # the id never reaches a file name unsanitised
    names = {p.name for p in (tmp_path / "r").rglob("*")}
    assert "01-script_alert_x_script.json" in names
    assert all(re.fullmatch(r"[A-Za-z0-9_.-]+", n) for n in names)


@pytest.mark.slow
def test_replaces_a_report_but_refuses_other_directories(tmp_path: Path, results: list) -> None:
    out = tmp_path / "out"
    write_report(results[:1], out, workers=1)
    first = (out / "summary.json").read_text()
    write_report(results[1:2], out, workers=1)
    assert (out / "summary.json").read_text() != first
    assert not (out / "figures" / "01-patient-01-axes.png").exists()  # nothing left of the old one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]

    precious = tmp_path / "thesis"
    precious.mkdir()
    (precious / "chapter1.tex").write_text("years of work")
    with pytest.raises(InvalidInputError) as err:
        write_report(results[:1], precious, workers=1)
    assert str(err.value) == (
        f"{precious}: exists and is not a fulcrum-analysis report (no summary.json written by "
        "it): refusing to replace it; choose a new or empty output directory"
    )
    assert [p.name for p in precious.iterdir()] == ["chapter1.tex"]


@pytest.mark.slow
def test_interrupted_write_keeps_the_previous_report(
    tmp_path: Path, results: list, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    write_report(results[:1], out, workers=1)
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))

    def boom(**kwargs: object) -> str:
        raise KeyboardInterrupt

    monkeypatch.setattr(cohort_mod, "render_html", boom)
    with pytest.raises(KeyboardInterrupt):
        write_report(results[1:2], out, workers=1)
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.slow
def test_caller_executor_and_progress(tmp_path: Path, results: list) -> None:
    calls: list[tuple[int, int]] = []
    with cf.ThreadPoolExecutor(2) as pool:
        rep = write_report(results[1:], tmp_path / "r", executor=pool,
                           progress=lambda d, t: calls.append((d, t)))  # fmt: skip
    assert len(rep.results) == 2
    # sessions whose figures are drawn, of the 2 sessions: the cohort's figures are not counted
    assert calls == [(0, 2), (1, 2), (2, 2)]


def test_workers_must_be_positive(tmp_path: Path, results: list) -> None:
    with pytest.raises(InvalidInputError, match=r"^workers: expected an integer >= 1, got 0$"):
        write_report(results, tmp_path / "r", workers=0)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"estimator": "median"}, "estimator: expected one of 'lsq', 'robust', got 'median'"),
        ({"window_s": float("nan")}, "window_s: expected a number > 0, got nan"),
        ({"window_s": 0}, "window_s: expected a number > 0, got 0"),
        ({"max_lines": 0}, "max_lines: expected an integer >= 1, got 0"),
        ({"max_trajectory_points": 1}, "max_trajectory_points: expected an integer >= 2, got 1"),
    ],
)
def test_patient_options_are_checked_in_the_one_wording(
    options: dict[str, object], message: str
) -> None:
    with pytest.raises(InvalidInputError) as err:
        PatientOptions(**options)  # type: ignore[arg-type]
    assert str(err.value) == message


@pytest.mark.slow
def test_control_study_section_and_summary(
    tmp_path: Path, results: list, control_study_seed0: ControlStudy
) -> None:
    from fulcrum_analysis.report.control_section import control_section, control_summary

    # run_control_study(0, ("constant", "eq3")), from the run's one default study
    study = control_study_of(control_study_seed0, ("constant", "eq3"))
    means = study.mean_error_mm()
    doc = control_summary(study)
    assert doc["mean_error_mm"] == means
    assert doc["paper_mean_error_mm"] == {"constant": 2.36, "eq3": 0.81}
    assert [s["direction"] for s in doc["steps"]] == [
        "+x",
        "-x",
        "-x",
        "+x",
        "+z",
        "-z",
        "-z",
        "+z",
    ]
    table = study.table()
    assert [s["eq3_displacement_norm_error_mm"] for s in doc["steps"]] == list(
        table["eq3_displacement_norm_error_mm"][:8]
    )

    section = control_section(study)
    assert section.anchor == "control" and len(section.figures) == 3
    rep = write_report(results[:1], tmp_path / "r", workers=1, sections=[section],
                       extra_summary={"control": doc})  # fmt: skip
    page = rep.index_html.read_text()
    assert re.findall(r"<h2>(.*?)</h2>", page)[:2] == ["Cohort summary", "Control study (Table 1)"]
    assert '<a href="#control">Control study (Table 1)</a>' in page
    start = page.index('<section id="control">')
    control_html = page[start : page.index("<section id=", start + 1)]
    assert control_html.count("data:image/png;base64,") == 3
    for name in ("constant", "eq3"):
        assert f"<td>{means[name]:.2f}</td>" in control_html
    assert "<td>2.36</td>" in control_html and "<td>0.81</td>" in control_html
    # what each column is worth, where Table 1 is shown: the page, and a note beside the CSV
    from fulcrum_analysis.report.control_section import TABLE1_NOTE

    assert "paper&#x27;s published mean error (mm)" in control_html
    assert "<h3>Table 1: |10 mm − displacement norm| of each step (mm)</h3>" in control_html
    assert html.escape(TABLE1_NOTE) in control_html
    assert "tuned to the paper by construction" in TABLE1_NOTE and "not tuned" in TABLE1_NOTE
    assert (tmp_path / "r" / "tables" / "table1.txt").read_text() == TABLE1_NOTE + "\n"
    header = (tmp_path / "r" / "tables" / "table1.csv").read_text().splitlines()[0]
    assert (
        header
        == "step,direction,constant_displacement_norm_error_mm,eq3_displacement_norm_error_mm"
    )
    assert f"divides the mean step error by {means['constant'] / means['eq3']:.1f}" in page
    saved = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert saved["control"]["mean_error_mm"] == pytest.approx(means)


def test_report_names_each_uncertainty_for_what_it_is(tmp_path: Path, results: list) -> None:
    rep = write_report(results[:1], tmp_path / "r", workers=1)
    page = rep.index_html.read_text()
    # Fig. 7's bar and the sites table: the sd of |eps|, not of the 3D tip error
    assert "error bars are ±1 sd of |eps| that the uncertainty of A alone explains" in page
    assert "often as large as the error itself" not in page
    assert (
        '<th class="num" title="error_norm_sd_serial_mm">sd of |eps| from A, serial (mm)</th>'
        in page
    )
    assert "fulcrum A ± sd, serially correlated residuals (mm)" in page
    assert "sd of A for independent noise: a lower bound (mm)" in page
    header = (tmp_path / "r" / "tables" / "patients.csv").read_text().splitlines()[0].split(",")
    assert [c for c in header if c.startswith("fulcrum_sd")] == [
        "fulcrum_sd_serial_x_mm", "fulcrum_sd_serial_y_mm", "fulcrum_sd_serial_z_mm",
        "fulcrum_sd_iid_lower_bound_x_mm", "fulcrum_sd_iid_lower_bound_y_mm",
        "fulcrum_sd_iid_lower_bound_z_mm",
    ]  # fmt: skip
    site = json.loads((tmp_path / "r" / "summary.json").read_text())["patients"][0]
    assert "fulcrum_sd_iid_lower_bound_x_mm" in site and "fulcrum_sd_x_mm" not in site


def test_session_without_biopsy_events(tmp_path: Path) -> None:
    res = result_from_session(make_session("lab-01", n=800, sites=()), OPTS)
    rep = write_report([res], tmp_path / "r", workers=1)
    assert len(rep.sites) == 0
    assert not any("sites" in f for f in rep.files if f.startswith("figures/"))
    assert "figures/cohort-boxplot.png" not in rep.files  # nothing to box
    doc = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert doc["cohort"]["n_sites"] == 0 and doc["cohort"]["mean_error_mm"] is None
    assert doc["patients"][0]["sites"] == []
    page = rep.index_html.read_text()
    assert "no biopsy event" in page and page.count("data:image/png;base64,") == 2


def test_table_numbers_have_one_precision_per_column_and_prose_headings() -> None:
    from fulcrum_analysis.report.html import column_decimals, prose_heading, table_html

    frame = pd.DataFrame(
        {
            "site": ["RBL", "RBM", "LAM"],
            "n_cores": [3, 12, 1],
            "ex_mm": [-0.00869, 0.17, 12.5],  # mixed magnitudes: two decimals for all
            "tiny_mm": [1e-5, -2e-5, 3e-5],  # never 1e-05
            "ey_mm": [-0.001, 0.004, np.nan],  # never -0.00
        }
    )
    assert column_decimals(frame["n_cores"]) == 0
    assert column_decimals(frame["ex_mm"]) == 2
    assert column_decimals(frame["ey_mm"]) == 4  # small: two significant digits, for the column
    page = table_html(frame, digits=2, href="tables/x.csv")
    cells = re.findall(r"<td>([^<]*)</td>", page)
    assert cells == [
        "3", "-0.01", "0.0000", "-0.0010",
        "12", "0.17", "0.0000", "0.0040",
        "1", "12.50", "0.0000", "–",
    ]  # fmt: skip
    assert not [c for c in cells if "e" in c or re.fullmatch(r"-0\.0*", c)]
    assert re.findall(r"<th[^>]*>([^<]*)</th>", page) == [
        "site", "cores", "eps_x (mm)", "tiny (mm)", "eps_y (mm)",
    ]  # fmt: skip
    assert '<th class="num" title="ex_mm">eps_x (mm)</th>' in page  # the CSV's name on hover
    assert '<a class="download" href="tables/x.csv" download>' in page
    assert prose_heading("mean |eps| (mm)") == "mean |eps| (mm)"  # prose already: kept
    assert prose_heading("duration_pct") == "duration (%)"


@pytest.mark.slow
def test_each_figure_and_table_links_a_file_the_report_wrote(tmp_path: Path, results: list) -> None:
    from importlib.metadata import version

    from tests._report_links import broken_links, file_links

    rep = write_report(results, tmp_path / "r", workers=1)
    links = file_links(rep.index_html)
    assert broken_links(rep.index_html) == []
    written = set(rep.files)
    assert {"summary.json", "tables/patients.csv", "tables/sites.csv"} <= set(links) <= written
    figures = [h for h in links if h.endswith(".png")]
    page = rep.index_html.read_text()
    n_figures = page.count("<figure>")
    assert n_figures >= 1 + 3 * len(results)  # Fig. 8, each session's
    assert page.count('<figure><a class="zoom" href="figures/') == n_figures  # a tap opens it
    assert len(figures) == 2 * n_figures  # ...and its caption links it
    json_links = [h for h in links if h.startswith("patients/") and h.endswith(".json")]
    assert len(set(json_links)) == len(results)
    for dist in ("numpy", "scipy", "pandas", "matplotlib"):
        assert f'<td class="text">{dist}</td><td class="text">{version(dist)}</td>' in page
    assert '<td class="text">seed of the resampled intervals</td>' in page
