"""A finished report read back from its result records (issue 23): ``read_results`` and
``report --from-results``, the same numbers without reading a recording, and the refusals."""

from __future__ import annotations

import dataclasses
import html
import json
import shutil
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import fulcrum_analysis as fa
from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import write_session
from fulcrum_analysis.report.cohort import report_cohort
from fulcrum_analysis.report.patient import FailedSession, PatientOptions, PatientResult
from tests._report_sessions import make_session

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
FAST = ["-j", "1", "--window-s", "15"]


def _write_cohort(d: Path) -> Path:
    """Two clinical sessions, a broken file between them and a lab recording (no events)."""
    d.mkdir(parents=True, exist_ok=True)
    write_session(make_session("patient-01", n=800, seed=1), d / "a-patient-01.mcap")
    (d / "b-broken.mcap").write_bytes(b"not an mcap file at all")
    write_session(make_session("patient-02", n=700, seed=2), d / "c-patient-02.mcap")
    lab = make_session("phantom", n=600, seed=3, sites=())
    lab = dataclasses.replace(lab, metadata={**lab.metadata, "source": "lab"})
    write_session(lab, d / "d-phantom.mcap")
    return d


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``first``: ``report`` of the cohort; ``again``: ``report --from-results first`` after the
    cohort was deleted (no recording left to open)."""
    root = tmp_path_factory.mktemp("results")
    cohort = _write_cohort(root / "cohort")
    first, again = root / "first", root / "again"
    res = runner.invoke(app, ["report", str(cohort), "-o", str(first), *FAST])
    assert res.exit_code == 0, res.output
    shutil.rmtree(cohort)  # --from-results has no recording to open
    res = runner.invoke(app, ["report", "--from-results", str(first), "-o", str(again), "-j", "1"])
    assert res.exit_code == 0, res.output
    assert "3 session(s) analysed, 1 failed" in res.stdout
    assert "reading the records and drawing took" in res.stdout
    return {"first": first, "again": again}


def _files(d: Path) -> list[str]:
    return sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file())


def _without_when_and_how(doc: dict[str, Any]) -> dict[str, Any]:
    prov = {k: v for k, v in doc["provenance"].items() if k not in ("created_utc", "command_line")}
    return {**doc, "provenance": prov}


@pytest.mark.slow
def test_a_redrawn_report_has_every_file_and_number_of_the_first(reports: dict[str, Path]) -> None:
    first, again = reports["first"], reports["again"]
    names = _files(first)
    assert names == _files(again)
    assert {"results/01-patient-01.json", "results/02-patient-02.json",
            "results/03-phantom.json", "results/failed-01.json",
            "tables/lab_sessions.csv"} <= set(names)  # fmt: skip
    a = json.loads((first / "summary.json").read_text())
    b = json.loads((again / "summary.json").read_text())
    assert _without_when_and_how(a) == _without_when_and_how(b)
    assert a["cohort"]["n_sites"] == 30 and a["cohort"]["n_failed"] == 1
    assert b["provenance"]["command_line"] != a["provenance"]["command_line"]
    # the page differs in its date and command line only
    page_a, page_b = ((d / "index.html").read_text() for d in (first, again))
    for doc, page in ((a, page_a), (b, page_b)):
        assert page.count(doc["provenance"]["created_utc"]) >= 1
    page_a = page_a.replace(a["provenance"]["created_utc"], "WHEN").replace(
        html.escape(a["provenance"]["command_line"]), "HOW"
    )
    page_b = page_b.replace(b["provenance"]["created_utc"], "WHEN").replace(
        html.escape(b["provenance"]["command_line"]), "HOW"
    )
    assert page_a == page_b
    # everything else byte for byte: tables, the patients' and the results' records, figures
    # (PNG and SVG carry no date: figures are equal too)
    for name in names:
        if name not in ("summary.json", "index.html"):
            assert (first / name).read_bytes() == (again / name).read_bytes(), name
    for name in ("patients.csv", "sites.csv", "site_summary.csv", "cohort_summary.csv",
                 "cohort_intervals.csv", "lab_sessions.csv"):  # fmt: skip
        pd.testing.assert_frame_equal(
            pd.read_csv(first / "tables" / name), pd.read_csv(again / "tables" / name)
        )


@pytest.mark.slow
def test_the_records_follow_their_schema(reports: dict[str, Path]) -> None:
    schema = json.loads((REPO / "data_schema" / "result-record.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    assert fa.json_schema("result-record") == schema
    records = sorted((reports["first"] / "results").glob("*.json"))
    assert len(records) == 4
    for path in records:
        doc = json.loads(path.read_text())
        jsonschema.validate(doc, schema, cls=jsonschema.Draft202012Validator)
        assert doc["schema_version"] == "1"
    failed = json.loads((reports["first"] / "results" / "failed-01.json").read_text())
    assert failed["ok"] is False and failed["report"]["position"] == 1
    assert failed["file_name"] == "b-broken.mcap" and failed["error"].startswith(
        str(reports["first"].parent / "cohort" / "b-broken.mcap")
    )
    # an analysed record with a field the schema does not know is not valid
    doc = json.loads((reports["first"] / "results" / "01-patient-01.json").read_text())
    assert not jsonschema.Draft202012Validator(schema).is_valid({**doc, "extra": 1})


def _assert_same(a: PatientResult | FailedSession, b: PatientResult | FailedSession) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, pd.DataFrame):
            pd.testing.assert_frame_equal(x, y, check_exact=True)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)  # NaN equal to NaN
        elif dataclasses.is_dataclass(x):
            _assert_same(x, y)  # type: ignore[arg-type]
        elif f.name == "analysis_json":
            assert json.dumps(x) == json.dumps(y)
        else:
            assert x == y, f.name


@pytest.mark.slow
def test_read_results_gives_the_objects_the_report_was_drawn_from(tmp_path: Path) -> None:
    cohort = _write_cohort(tmp_path / "cohort")
    opts = PatientOptions(window_s=15.0)
    rep = report_cohort(cohort, tmp_path / "r", workers=1, options=opts)
    back = fa.read_results(tmp_path / "r")
    assert [type(o).__name__ for o in back] == [
        "PatientResult", "FailedSession", "PatientResult", "PatientResult"
    ]  # fmt: skip
    drawn = [rep.results[0], rep.failed[0], *rep.results[1:]]
    for a, b in zip(drawn, back, strict=True):
        _assert_same(a, b)
    inputs = json.loads((tmp_path / "r" / "summary.json").read_text())["provenance"]["inputs"]
    assert [o.sha256 for o in back] == [i["sha256"] for i in inputs]
    assert len(back[0].sha256) == 64


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _invoke(*args: str) -> Any:
    return runner.invoke(app, ["report", *args, "-j", "1"])


def test_a_folder_that_is_not_a_report_is_refused(tmp_path: Path) -> None:
    (tmp_path / "notes").mkdir()
    res = _invoke("--from-results", str(tmp_path / "notes"), "-o", str(tmp_path / "new"))
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {tmp_path / 'notes'}: is not a fulcrum-analysis report (no summary.json "
        "written by it)\n"
    )
    assert not (tmp_path / "new").exists()


@pytest.mark.slow
def test_a_record_of_another_schema_version_is_refused(
    reports: dict[str, Path], tmp_path: Path
) -> None:
    out = _copy(reports["first"], tmp_path / "old")
    path = out / "results" / "02-patient-02.json"
    path.write_text(path.read_text().replace('"schema_version": "1"', '"schema_version": "2"'))
    res = _invoke("--from-results", str(out), "-o", str(tmp_path / "new"))
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {path}: result record of schema version '2': this fulcrum-analysis reads "
        "version '1'; write the report again with `fulcrum-analysis report`\n"
    )
    with pytest.raises(InvalidInputError) as err:
        fa.read_results(out)
    assert str(err.value) == res.stderr.removeprefix("error: ").rstrip("\n")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t[: len(t) // 2], "malformed result record: not JSON"),
        (
            lambda t: json.dumps({**json.loads(t), "fulcrum_mm": [1.0, 2.0]}),
            "malformed result record: fulcrum_mm: expected shape (3), got (2,)",
        ),
        (
            lambda t: json.dumps({k: v for k, v in json.loads(t).items() if k != "lines"}),
            "malformed result record: no 'lines'",
        ),
        (
            lambda t: json.dumps({**json.loads(t), "n_samples": "many"}),
            "malformed result record: 'n_samples': unexpected str",
        ),
    ],
    ids=["truncated", "a-short-fulcrum", "no-lines", "text-for-a-number"],
)
def test_a_malformed_record_is_refused_naming_it(
    reports: dict[str, Path], tmp_path: Path, edit: Any, message: str
) -> None:
    out = _copy(reports["first"], tmp_path / "bad")
    path = out / "results" / "01-patient-01.json"
    path.write_text(edit(path.read_text()))
    with pytest.raises(InvalidInputError) as err:
        fa.read_results(out)
    assert str(err.value).startswith(f"{path}: {message}")
    assert "\n" not in str(err.value)
    res = _invoke("--from-results", str(out), "-o", str(tmp_path / "new"))
    assert res.exit_code == 1 and res.stderr == f"error: {err.value}\n"


@pytest.mark.slow
def test_a_missing_record_and_a_report_without_records_are_refused(
    reports: dict[str, Path], tmp_path: Path
) -> None:
    out = _copy(reports["first"], tmp_path / "short")
    (out / "results" / "failed-01.json").unlink()
    with pytest.raises(InvalidInputError) as err:
        fa.read_results(out)
    assert str(err.value) == (
        f"{out / 'results'}: holds 3 result record(s) of the 4 the report was drawn from"
    )
    # the records of another report under this one's summary.json
    other = _copy(reports["first"], tmp_path / "other")
    doc = json.loads((other / "summary.json").read_text())
    doc["provenance"]["inputs"][2]["sha256"] = "0" * 64
    (other / "summary.json").write_text(json.dumps(doc))
    with pytest.raises(InvalidInputError) as err:
        fa.read_results(other)
    assert str(err.value) == (
        f"{other}: the result records of {other / 'results'} are not those of its summary.json "
        "(its provenance's inputs name other files or digests): write the report again with "
        "`fulcrum-analysis report`"
    )
    doc["provenance"] = None  # a summary.json without a provenance: the same refusal
    (other / "summary.json").write_text(json.dumps(doc))
    with pytest.raises(InvalidInputError) as err2:
        fa.read_results(other)
    assert str(err2.value) == str(err.value)
    shutil.rmtree(out / "results")
    with pytest.raises(InvalidInputError) as err:
        fa.read_results(out)
    assert str(err.value) == (
        f"{out}: holds no result records (results/*.json): a report written before they "
        "were, or not one; write it again with `fulcrum-analysis report`"
    )


@pytest.mark.slow
def test_named_recordings_are_checked_against_their_digests(tmp_path: Path) -> None:
    cohort = _write_cohort(tmp_path / "cohort")
    first = tmp_path / "first"
    assert _invoke(str(cohort), "-o", str(first), "--window-s", "15").exit_code == 0
    # the same recordings: redrawn, with SVG figures too
    res = _invoke(str(cohort), "--from-results", str(first), "-o", str(tmp_path / "same"),
                  "--formats", "png,svg")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert (tmp_path / "same" / "figures" / "01-patient-01-axes.svg").is_file()
    assert (tmp_path / "same" / "tables" / "sites.csv").read_bytes() == (
        first / "tables" / "sites.csv"
    ).read_bytes()
    # one recording changed since the report
    write_session(make_session("patient-02", n=700, seed=9), cohort / "c-patient-02.mcap")
    res = _invoke(str(cohort), "--from-results", str(first), "-o", str(tmp_path / "changed"))
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {cohort / 'c-patient-02.mcap'}: SHA-256 differs from the one recorded in "
        f"{first / 'results' / '02-patient-02.json'}: the recording changed since the report; "
        "report it again without --from-results\n"
    )
    assert not (tmp_path / "changed").exists()
    # a recording the report was not drawn from
    write_session(make_session("patient-09", n=600, seed=4), cohort / "e-new.mcap")
    res = _invoke(str(cohort), "--from-results", str(first), "-o", str(tmp_path / "more"))
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {cohort / 'e-new.mcap'}: is not among the recordings the report was drawn "
        "from: report these recordings again without --from-results\n"
    )


def test_the_analysis_options_are_refused_with_from_results(
    reports: dict[str, Path], tmp_path: Path
) -> None:
    for option in (["--estimator", "robust"], ["--window-s", "20"]):
        res = _invoke("--from-results", str(reports["first"]), "-o", str(tmp_path / "x"),
                      *option)  # fmt: skip
        assert res.exit_code == 2, res.output
        assert "not with --from-results" in res.output and option[0] in res.output
    res = _invoke("-o", str(tmp_path / "x"))  # neither the sessions nor --from-results
    assert res.exit_code == 2 and "--from-results OUT_DIR" in res.output
    assert not (tmp_path / "x").exists()
