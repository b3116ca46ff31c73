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
        f"error: {tmp_path / 'a-file'}: is not a directory: expected a cohort directory of "
        ".mcap session files\n"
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
        "patient-01.mcap", "patient-02.mcap"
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
