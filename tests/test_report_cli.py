"""``fulcrum-analysis report`` and ``demo`` through typer's CliRunner."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from fulcrum_analysis.report.cohort import GENERATOR
from tests._report_sessions import make_session

runner = CliRunner()


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two good sessions and a truncated one."""
    d = tmp_path_factory.mktemp("cohort")
    for k in (1, 2):
        write_session(make_session(f"patient-0{k}", n=800, seed=k), d / f"patient-0{k}.mcap")
    good = (d / "patient-01.mcap").read_bytes()
    (d / "patient-03.mcap").write_bytes(good[: len(good) // 2])
    return d


@pytest.mark.slow
def test_report_lists_the_corrupt_file_and_reports_the_others(cohort: Path, tmp_path: Path) -> None:
    before = {p.name: p.read_bytes() for p in cohort.iterdir()}
    out = tmp_path / "rep"
    res = runner.invoke(app, ["report", str(cohort), "-o", str(out), "--workers", "1",
                              "--window-s", "15"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "2 session(s) analysed, 1 failed" in res.stdout
    assert f"report: {out / 'index.html'}" in res.stdout
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    (warning,) = [ln for ln in warnings if ln.startswith("warning: skipped")]
    assert warning.startswith(f"warning: skipped {cohort / 'patient-03.mcap'}: file is truncated")
    # the others: these probes never stop, so no core is inside a locked hold
    assert all("is not inside a locked hold" in ln for ln in warnings if ln != warning)
    assert "Traceback" not in res.output
    doc = json.loads((out / "summary.json").read_text())
    assert doc["generator"] == GENERATOR
    assert [p["patient"] for p in doc["patients"]] == ["patient-01", "patient-02"]
    assert doc["failed"][0]["file"] == "patient-03.mcap"
    assert doc["failed"][0]["error"] == warning.removeprefix("warning: skipped ")
    assert doc["provenance"]["command_line"].startswith("fulcrum-analysis ")
    page = (out / "index.html").read_text()
    assert "Sessions that could not be analysed (1)" in page and "patient-03.mcap" in page
    assert {p.name: p.read_bytes() for p in cohort.iterdir()} == before  # inputs untouched


@pytest.mark.slow
def test_report_strict_exits_1_when_a_session_failed(cohort: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", str(cohort), "-o", str(tmp_path / "r"), "-j", "1",
                              "--window-s", "off", "--strict"])  # fmt: skip
    assert res.exit_code == 1
    assert (tmp_path / "r" / "index.html").is_file()


def test_report_bad_inputs_are_one_line_errors(tmp_path: Path, cohort: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    res = runner.invoke(app, ["report", str(empty), "-o", str(tmp_path / "r")])
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {empty}: holds no .mcap session file: write one with `fulcrum-analysis "
        "simulate cohort` or point to the directory of your recordings\n"
    )
    res = runner.invoke(app, ["report", str(tmp_path / "nope"), "-o", str(tmp_path / "r")])
    assert res.exit_code == 1
    assert (
        res.stderr == f"error: {tmp_path / 'nope'}: does not exist: expected a cohort directory\n"
    )
    (tmp_path / "a-file").write_text("x")
    res = runner.invoke(app, ["report", str(tmp_path / "a-file"), "-o", str(tmp_path / "r")])
    assert res.stderr == (
        f"error: {tmp_path / 'a-file'}: is not a directory nor a recording (.mcap, .bag, .csv, "
        ".mha, .mhd, a rosbag2 folder): expected a cohort directory or one recording\n"
    )
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("keep me")
    res = runner.invoke(app, ["report", str(cohort), "-o", str(notes)])
    assert res.exit_code == 1 and res.stderr.count("\n") == 1
    assert "is not a fulcrum-analysis report" in res.stderr
    assert (notes / "todo.txt").read_text() == "keep me"
    res = runner.invoke(app, ["report", str(cohort), "-o", str(tmp_path / "r"), "--workers", "0"])
    assert res.exit_code == 2  # usage error, typer's own


@pytest.mark.slow
def test_report_formats_writes_each_figure_once_per_format(cohort: Path, tmp_path: Path) -> None:
    out = tmp_path / "r"
    res = runner.invoke(app, ["report", str(cohort), "-o", str(out), "-j", "1",
                              "--formats", "svg,png"])  # fmt: skip
    assert res.exit_code == 0, res.output
    figures = sorted(p.name for p in (out / "figures").iterdir())
    stems = sorted({p.rsplit(".", 1)[0] for p in figures})
    assert figures == sorted(f"{s}.{ext}" for s in stems for ext in ("png", "svg"))
    assert "01-patient-01-axes" in stems and "cohort-boxplot" in stems
    assert (out / "figures/01-patient-01-axes.svg").read_bytes().startswith(b"<?xml")
    # SVG alone: no PNG file, but the HTML still embeds its PNG images
    res = runner.invoke(app, ["report", str(cohort), "-o", str(out), "-j", "1",
                              "--formats", "svg"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert {p.suffix for p in (out / "figures").iterdir()} == {".svg"}
    assert "data:image/png;base64," in (out / "index.html").read_text()


def test_report_formats_unknown_is_a_usage_error(cohort: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", str(cohort), "-o", str(tmp_path / "r"),
                              "--formats", "png,pdf"])  # fmt: skip
    assert res.exit_code == 2
    assert "Invalid value for '--formats': expected one or more of png, svg, got 'pdf'" in (
        " ".join(res.stderr.replace("│", " ").split())
    )
    assert not (tmp_path / "r").exists()


def test_report_exits_1_when_no_session_can_be_analysed(tmp_path: Path) -> None:
    d = tmp_path / "bad"
    d.mkdir()
    (d / "a.mcap").write_bytes(b"not an mcap file at all")
    res = runner.invoke(app, ["report", str(d), "-o", str(tmp_path / "r"), "-j", "1"])
    assert res.exit_code == 1
    lines = res.stderr.splitlines()
    assert lines[0].startswith(f"error: {d / 'a.mcap'}: ")
    assert lines[-1] == f"error: {d}: no session could be analysed (report written to " \
        f"{tmp_path / 'r'})"  # fmt: skip


@pytest.mark.slow
def test_demo_simulates_reports_and_says_where(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.sim import cohort as sim_cohort
    from fulcrum_analysis.sim import control as sim_control
    from fulcrum_analysis.sim.procedure import ProcedureParams

    real_cohort, real_control = sim_cohort.simulate_cohort, sim_control.run_control_study
    seen: dict[str, object] = {}

    def short(out_dir: str, n_patients: int = 9, seed: int = 0, **kw: object) -> list[Path]:
        # the default cohort, with short low-rate sessions so that the test stays fast
        seen.update(n_patients=n_patients, seed=seed)
        return real_cohort(out_dir, n_patients, seed,
                           procedure=ProcedureParams(rate_hz=10.0, pace=0.2), **kw)  # type: ignore[arg-type]  # fmt: skip

    def two_estimators(seed: int = 0, **kw: object) -> object:
        # two estimators on a short cross (a quarter of the samples), so that the test stays fast
        seen["control_seed"] = seed
        return real_control(seed, ("constant", "eq3"), step_s=1.0, hold_s=0.5, ramp_s=0.5)

    monkeypatch.setattr(sim_cohort, "simulate_cohort", short)
    monkeypatch.setattr(sim_control, "run_control_study", two_estimators)
    out = tmp_path / "demo"
    res = runner.invoke(app, ["demo", "-o", str(out), "--patients", "2", "--seed", "3", "-j", "1"])
    assert res.exit_code == 0, res.output
    assert seen == {"n_patients": 2, "seed": 3, "control_seed": 3}
    assert "2 session(s) analysed, 0 failed" in res.stdout
    assert f"report: {out / 'index.html'}" in res.stdout
    assert sorted(p.name for p in (out / "sessions").iterdir()) == [
        "foxglove-layout.json", "patient-01.mcap", "patient-02.mcap"
    ]  # fmt: skip
    doc = json.loads((out / "summary.json").read_text())
    assert doc["cohort"]["n_patients"] == 2
    assert all(p["true_span_mm"] is not None for p in doc["patients"])
    means = doc["control"]["mean_error_mm"]
    assert set(means) == {"constant", "eq3"}
    assert f"control study: mean step error constant {means['constant']:.2f} mm, eq3 " \
        f"{means['eq3']:.2f} mm" in res.stdout  # fmt: skip
    page = (out / "index.html").read_text()
    assert re.findall(r"<h2>(.*?)</h2>", page)[:2] == ["Cohort summary", "Control study (Table 1)"]
    assert f"<td>{means['eq3']:.2f}</td>" in page and "<td>0.81</td>" in page
    # the control study's table and figures are files beside the cohort's, not only in the page
    table1 = (out / "tables" / "table1.csv").read_text().splitlines()
    assert table1[0] == (
        "step,direction,constant_displacement_norm_error_mm,eq3_displacement_norm_error_mm"
    ) and table1[-1].startswith("mean,")
    for stem in ("control-fig11-12-steps", "control-fig13-cross", "control-table1"):
        assert (out / "figures" / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert re.search(
        r"^the whole demo \(simulation, control study, analysis, report\) took [0-9.]+ s$",
        res.stdout, re.M,
    )  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no temporary left


def test_demo_refuses_a_directory_that_is_not_a_report_before_simulating(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.sim import cohort as sim_cohort

    def fail(*args: object, **kw: object) -> None:
        raise AssertionError("simulated although the output directory is refused")

    monkeypatch.setattr(sim_cohort, "simulate_cohort", fail)
    (tmp_path / "mine.txt").write_text("x")
    res = runner.invoke(app, ["demo", "-o", str(tmp_path), "--no-control"])
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {tmp_path}: exists and is not a fulcrum-analysis report (no summary.json "
        "written by it): refusing to replace it; choose a new or empty output directory\n"
    )


@pytest.mark.slow
def test_demo_without_control(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fulcrum_analysis.sim import cohort as sim_cohort
    from fulcrum_analysis.sim.procedure import ProcedureParams

    real = sim_cohort.simulate_cohort
    monkeypatch.setattr(
        sim_cohort, "simulate_cohort",
        lambda out_dir, n_patients, seed, **kw: real(
            out_dir, n_patients, seed, procedure=ProcedureParams(rate_hz=10.0, pace=0.2), **kw
        ),
    )  # fmt: skip
    out = tmp_path / "d"
    res = runner.invoke(app, ["demo", "-o", str(out), "--patients", "1", "--no-control", "-j", "1"])
    assert res.exit_code == 0, res.output
    assert "control study" not in res.stdout
    assert "control" not in json.loads((out / "summary.json").read_text())
    assert "Control study" not in (out / "index.html").read_text()
    assert "note:" not in res.stderr
    # run again into the same folder: it is simulated again, and the demo says so
    res = runner.invoke(app, ["demo", "-o", str(out), "--patients", "1", "--no-control", "-j", "1"])
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines()[0] == (
        f"note: {out} holds an earlier report: the cohort is simulated again and the report "
        "replaced"
    )


def test_report_refuses_an_output_directory_that_holds_its_inputs(tmp_path: Path) -> None:
    """`report DEMO/sessions -o DEMO` would replace DEMO, and so delete its own input."""
    demo = tmp_path / "demo"
    (demo / "sessions").mkdir(parents=True)
    session = demo / "sessions" / "patient-01.mcap"
    write_session(make_session("patient-01", n=400, seed=1), session)
    (demo / "summary.json").write_text(json.dumps({"generator": GENERATOR}))  # an earlier report
    res = runner.invoke(app, ["report", str(demo / "sessions"), "-o", str(demo)])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {demo}: holds the input session {session}; replacing the report would delete "
        "it: choose an output directory outside the sessions' folder"
    )
    assert session.is_file()


def test_the_bar_counts_sessions_and_then_says_what_follows() -> None:
    import io

    from rich.console import Console
    from rich.progress import Progress

    from fulcrum_analysis.cli._app import ProgressHook
    from fulcrum_analysis.cli.report import WRITING

    with Progress(console=Console(file=io.StringIO())) as bar:
        hook = ProgressHook(bar, bar.add_task("analysing sessions", total=None), then=WRITING)
        seen = []
        for done in range(4):
            hook(done, 3)
            (task,) = bar.tasks
            seen.append((task.completed, task.total, task.description))
    assert seen == [
        (0, 3, "analysing sessions"),
        (1, 3, "analysing sessions"),
        (2, 3, "analysing sessions"),
        (3, 3, "drawing the figures, writing the report"),
    ]


@pytest.fixture(scope="module")
def two_reports(cohort: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The report of the cohort (two sessions and a truncated one) and that of its first file."""
    root = tmp_path_factory.mktemp("reports")
    for name, source in (("whole", cohort), ("one", cohort / "patient-01.mcap")):
        res = runner.invoke(app, ["report", str(source), "-o", str(root / name), "-j", "1",
                                  "--window-s", "15"])  # fmt: skip
        assert res.exit_code == 0, res.output
    return root / "whole", root / "one"


@pytest.mark.slow
def test_report_of_one_recording_is_the_report_of_that_session(
    cohort: Path, two_reports: tuple[Path, Path], tmp_path: Path
) -> None:
    """``report FILE`` (a recording, not a folder) writes the one-session report: the same
    patient, the same errors as the cohort report's row for it, and no interval over patients."""
    from fulcrum_analysis.io import read_session
    from tests._bags import pose_streams, write_bag

    whole, out = two_reports
    doc = json.loads((out / "summary.json").read_text())
    assert [p["patient"] for p in doc["patients"]] == ["patient-01"]
    page = (out / "index.html").read_text()
    assert "<title>Fixed-fulcrum tip error: session patient-01.mcap</title>" in page
    intervals = (out / "tables/cohort_intervals.csv").read_text().splitlines()
    assert intervals[1].startswith("all,all,1,") and intervals[1].endswith(
        ",,,,,fewer than 2 patients: no interval"
    )
    sites = (out / "tables/sites.csv").read_text().splitlines()
    theirs = (whole / "tables/sites.csv").read_text().splitlines()
    assert sites[0] == theirs[0]
    assert sites[1:] == [r for r in theirs[1:] if r.startswith("patient-01,")]
    # a rosbag2 folder is one recording too, not a cohort of its storage files
    one = cohort / "patient-01.mcap"
    bag = write_bag(tmp_path / "run", "mcap", pose_streams(read_session(one)))
    res = runner.invoke(app, ["report", str(bag), "-o", str(tmp_path / "bag-rep"), "-j", "1",
                              "--window-s", "15"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "bag-rep" / "summary.json").read_text())
    assert [p["patient"] for p in doc["patients"]] == ["run"]
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    res = runner.invoke(app, ["report", str(bag), "-o", str(bag / "rep"), "-j", "1"])
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {bag / 'rep'}: is inside the recording {bag}; choose an output outside it "
        "(inputs are never modified)\n"
    )
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


@pytest.mark.slow
def test_compare_puts_two_reports_side_by_side(
    two_reports: tuple[Path, Path], tmp_path: Path
) -> None:
    import csv

    whole, one = two_reports
    before = {p: p.read_bytes() for d in two_reports for p in d.rglob("*") if p.is_file()}
    out = tmp_path / "cmp.csv"
    res = runner.invoke(app, ["compare", str(whole), str(one), "--csv", str(out)])
    assert res.exit_code == 0, res.output
    assert "mean |eps| per patient (mm)" in res.stdout and f"wrote {out}" in res.stdout
    rows = {(r["table"], r["name"]): r for r in csv.DictReader(out.read_text().splitlines())}
    a = json.loads((whole / "summary.json").read_text())["cohort"]
    b = json.loads((one / "summary.json").read_text())["cohort"]
    n = rows[("cohort", "n_patients")]
    assert (n["unit"], n["a"], n["b"], n["b_minus_a"]) == ("count", "2", "1", "-1")
    m = rows[("cohort", "mean_error_mm")]
    assert float(m["a"]) == pytest.approx(a["mean_error_mm"], rel=1e-9)
    assert float(m["b"]) == pytest.approx(b["mean_error_mm"], rel=1e-9)
    assert float(m["b_minus_a"]) == pytest.approx(b["mean_error_mm"] - a["mean_error_mm"], rel=1e-9)
    cross = rows[("cohort", "cross.mean_error_mm")]
    assert float(cross["a"]) == pytest.approx(a["definitions"]["cross"]["mean_error_mm"], rel=1e-9)
    low = rows[("cohort", "mean_error_mm_ci95_low")]  # one patient: no interval, shown empty
    assert float(low["a"]) == pytest.approx(a["mean_error_mm_ci95"][0], rel=1e-9)
    assert (low["b"], low["b_minus_a"]) == ("", "")
    p1, p2 = rows[("patient", "patient-01")], rows[("patient", "patient-02")]
    assert p1["a"] == p1["b"] and float(p1["b_minus_a"]) == 0.0  # the same session, one number
    assert p2["a"] != "" and (p2["b"], p2["b_minus_a"]) == ("", "")
    assert {p: p.read_bytes() for p in before} == before  # the reports are only read
    # what is not a report, and an output that would replace a report's file
    res = runner.invoke(app, ["compare", str(whole), str(tmp_path)])
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {tmp_path}: holds no summary.json: expected a report written by "
        "`fulcrum-analysis report`\n"
    )
    res = runner.invoke(app, ["compare", str(whole), str(one), "--csv", str(one / "summary.json")])
    assert res.exit_code == 1 and res.stderr.startswith(f"error: {one / 'summary.json'}: ")
    assert {p: p.read_bytes() for p in before} == before


def _summary(d: Path, patients: list[tuple[str, str, float | None]], **cohort: object) -> Path:
    d.mkdir()
    doc = {
        "generator": GENERATOR,
        "cohort": {"n_patients": len(patients), "mean_error_mm": 1.0, **cohort},
        "patients": [{"patient": p, "session": s, "mean_error_mm": v} for p, s, v in patients],
        "provenance": {"package_version": "0.1.0", "estimator": "lsq",
                       "moving-fulcrum window (s)": "60"},
    }  # fmt: skip
    (d / "summary.json").write_text(json.dumps(doc))
    return d


def test_compare_pairs_sessions_by_patient_and_session_and_refuses_what_is_not_a_summary(
    tmp_path: Path,
) -> None:
    """A patient with two sessions is paired session by session whatever the order each report
    lists them in; an undetermined number is a row with an empty side, not dropped; a
    difference in how the reports were made is said; a summary of another shape is one line."""
    a = _summary(tmp_path / "a", [("P1", "s1", 1.0), ("P1", "s2", 2.0), ("P2", "x", None)],
                 definitions={"holds": {"mean_error_mm": None}})  # fmt: skip
    b = _summary(tmp_path / "b", [("P1", "s2", 2.5), ("P1", "s1", 1.5), ("P2", "x", 3.0)])
    doc = json.loads((b / "summary.json").read_text())
    doc["provenance"]["estimator"] = "robust"
    (b / "summary.json").write_text(json.dumps(doc))
    res = runner.invoke(app, ["compare", str(a), str(b), "--csv", "-"])
    assert res.exit_code == 0, res.output
    rows = res.stdout.splitlines()
    assert "patient,P1 (s1),mm,1,1.5,0.5" in rows and "patient,P1 (s2),mm,2,2.5,0.5" in rows
    assert "patient,P2,mm,,3," in rows
    assert "cohort,holds.mean_error_mm,mm,,," in rows  # undetermined in A, absent in B: kept
    assert res.stderr == (
        "note: the reports differ in estimator (lsq in A, robust in B): B - A mixes that change "
        "with the data's\n"
    )
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "summary.json").write_text(
        json.dumps({"generator": GENERATOR, "cohort": {"mean_error_mm_ci95": ["x", 1]}})
    )
    res = runner.invoke(app, ["compare", str(a), str(tmp_path / "c")])
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {tmp_path / 'c' / 'summary.json'}: is not a report's summary (expected a "
        "number, got 'x')\n"
    )
