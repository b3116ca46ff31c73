"""The report is keyed by session, never by patient id; one bad session never stops it."""

from __future__ import annotations

import concurrent.futures as cf
import json
import re
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PathCollection

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import write_session
from fulcrum_analysis.report import patient as patient_mod
from fulcrum_analysis.report.cohort import report_cohort, write_report
from fulcrum_analysis.report.cohort_figures import render_boxplot
from fulcrum_analysis.report.figures import cohort_boxplot_figure
from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.report.tables import site_table
from tests._report_sessions import make_session

OPTS = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)


@pytest.fixture(scope="module")
def same_ids() -> list:
    """Three sessions: two of patient ``a`` (a repeat biopsy) and one of patient ``a-2``."""
    specs = [("a", "x.mcap", 1, 900), ("a", "y.mcap", 2, 700), ("a-2", "z.mcap", 3, 800)]
    return [(make_session(pid, n=n, seed=seed), file_name) for pid, file_name, seed, n in specs]


@pytest.mark.slow
def test_two_sessions_of_one_id_stay_two_sessions(tmp_path: Path, same_ids: list) -> None:
    results = [
        result_from_session(s, OPTS, file_name=name, sha256="ab" * 32) for s, name in same_ids
    ]
    out = tmp_path / "r"
    rep = write_report(results, out, workers=1, options=OPTS)

    # one JSON and one set of figures per session, none overwriting another
    assert sorted(p.name for p in (out / "patients").iterdir()) == [
        "01-a.json", "02-a.json", "03-a-2.json"
    ]  # fmt: skip
    for (s, _), name in zip(same_ids, ["01-a", "02-a", "03-a-2"], strict=True):
        doc = json.loads((out / "patients" / f"{name}.json").read_text())
        assert doc["n_samples"] == s.n_samples
        assert doc == json.loads(json.dumps(analyze_session(s, window_s=20.0).to_json_dict()))
        assert {f"figures/{name}-{k}.png" for k in ("sites", "axes", "trajectory")} <= set(
            rep.files
        )
    assert len(rep.files) == len(set(rep.files))

    # the tables carry the session and its file; each session lists its own cores only
    sites = pd.read_csv(out / "tables" / "sites.csv")
    assert list(sites.columns[:4]) == ["patient", "session", "file", "site"]
    assert sites.groupby("session", sort=False).size().to_dict() == {
        "01-a": 15, "02-a": 15, "03-a-2": 15
    }  # fmt: skip
    assert sites.groupby("session", sort=False)["file"].first().to_dict() == {
        "01-a": "x.mcap", "02-a": "y.mcap", "03-a-2": "z.mcap"
    }  # fmt: skip
    for (s, _), name in zip(same_ids, ["01-a", "02-a", "03-a-2"], strict=True):
        norms = sites.loc[sites["session"] == name, "error_norm_mm"].to_numpy()
        expected = analyze_session(s).site_error_norms_mm
        np.testing.assert_allclose(np.sort(norms), np.sort(expected), rtol=1e-9)
    patients = pd.read_csv(out / "tables" / "patients.csv")
    assert list(patients[["patient", "session", "file"]].itertuples(index=False, name=None)) == [
        ("a", "01-a", "x.mcap"), ("a", "02-a", "y.mcap"), ("a-2", "03-a-2", "z.mcap")
    ]  # fmt: skip
    assert rep.metric("n_analysed") == 3 and rep.metric("n_patients") == 2

    doc = json.loads((out / "summary.json").read_text())
    entries = [(e["patient"], e["session"], e["file"], len(e["sites"])) for e in doc["patients"]]
    assert entries == [
        ("a", "01-a", "x.mcap", 15), ("a", "02-a", "y.mcap", 15), ("a-2", "03-a-2", "z.mcap", 15)
    ]  # fmt: skip

    # shown as two sessions of one patient
    page = rep.index_html.read_text()
    assert re.findall(r"<h2>Patient (.*?)</h2>", page) == [
        "a (session 1 of 2, file x.mcap)", "a (session 2 of 2, file y.mcap)", "a-2"
    ]  # fmt: skip


def test_the_box_plot_has_one_box_per_session(same_ids: list) -> None:
    results = [result_from_session(s, OPTS, file_name=name) for s, name in same_ids]
    fig = cohort_boxplot_figure(site_table(results))
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == [
        "a (session 1 of 2)", "a (session 2 of 2)", "a-2"
    ]  # fmt: skip
    cores = [c for c in ax.collections if isinstance(c, PathCollection) and c.get_gid() == "cores"]
    assert [len(c.get_offsets()) for c in cores] == [15, 15, 15]
    drawn = render_boxplot(site_table(results), formats=("svg",))  # PNG always (the HTML's)
    assert list(drawn) == ["png", "svg"]
    assert drawn["png"].startswith(b"\x89PNG") and drawn["svg"].startswith(b"<?xml")
    assert list(render_boxplot(site_table(results))) == ["png"]


def _cohort(d: Path) -> list[Path]:
    d.mkdir()
    paths = []
    for k in (1, 2, 3):
        p = d / f"patient-0{k}.mcap"
        write_session(make_session(f"P{k}", n=600, seed=k), p)
        paths.append(p)
    return paths


@pytest.mark.slow
@pytest.mark.parametrize(
    ("error", "expected"),
    [
        (
            MemoryError("Unable to allocate 8.00 TiB for an array with shape (1099511627776,)"),
            "MemoryError: Unable to allocate 8.00 TiB for an array with shape (1099511627776,)",
        ),
        (MemoryError(), "MemoryError (out of memory)"),
        (ZeroDivisionError("float division\nby zero"), "ZeroDivisionError: float division by zero"),
        (RuntimeError(""), "RuntimeError"),
    ],
)
def test_any_exception_of_one_session_is_listed_and_the_others_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: Exception, expected: str
) -> None:
    paths = _cohort(tmp_path / "c")
    real = patient_mod.read_session

    def read(path: Path, **kw: object) -> object:
        if Path(path).name == "patient-02.mcap":
            raise error
        return real(path, **kw)

    monkeypatch.setattr(patient_mod, "read_session", read)
    calls: list[tuple[int, int]] = []
    rep = report_cohort(tmp_path / "c", tmp_path / "r", workers=1, options=OPTS,
                        progress=lambda d, t: calls.append((d, t)))  # fmt: skip
    # the bar counts sessions (the failed one too) and ends at 3/3: the figures and the
    # writing that follow are not counted as more sessions
    assert calls == [(0, 3), (1, 3), (2, 3), (3, 3)]
    assert [r.patient_id for r in rep.results] == ["P1", "P3"]
    (failed,) = rep.failed
    assert failed.file_name == "patient-02.mcap"
    assert failed.error == f"{paths[1]}: {expected}"
    doc = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert doc["failed"] == [{"file": "patient-02.mcap", "error": f"{paths[1]}: {expected}"}]
    assert [p["patient"] for p in doc["patients"]] == ["P1", "P3"]


@pytest.mark.slow
def test_a_session_whose_figures_fail_is_still_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.report import cohort_figures as cohort_mod

    _cohort(tmp_path / "c")
    real = cohort_mod.render_patient_figures

    def render(result: object, label: str | None = None, formats: tuple = ("png",)) -> object:
        if label == "P2":
            raise MemoryError("no room for the figure")
        return real(result, label, formats)  # type: ignore[arg-type]

    monkeypatch.setattr(cohort_mod, "render_patient_figures", render)
    rep = report_cohort(tmp_path / "c", tmp_path / "r", workers=1, options=OPTS)
    assert [r.patient_id for r in rep.results] == ["P1", "P2", "P3"] and not rep.failed
    assert rep.results[1].notes[-1] == (
        "figures not drawn: patient-02.mcap: MemoryError: no room for the figure"
    )
    assert not any(f.startswith("figures/02-") for f in rep.files)
    assert "figures/03-P3-axes.png" in rep.files
    assert "figures not drawn: patient-02.mcap: MemoryError" in rep.index_html.read_text()


class _DiesOn(cf.Executor):
    """Runs each task here, as a process pool would, until the task of ``culprit`` "kills its
    worker": that task and every later one fail with BrokenProcessPool, as in a real pool."""

    def __init__(self, culprit: str) -> None:
        self.culprit, self.broken, self.ran = culprit, False, []

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def]
        fut: cf.Future = cf.Future()
        if self.broken or (args and getattr(args[0], "name", None) == self.culprit):
            self.broken = True
            fut.set_exception(BrokenProcessPool("A process in the process pool was terminated"))
        else:
            self.ran.append(getattr(args[0], "name", fn.__name__))
            fut.set_result(fn(*args, **kwargs))
        return fut


@pytest.mark.slow
def test_a_session_that_kills_its_worker_loses_only_itself(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.report import cohort as cohort_mod

    paths = _cohort(tmp_path / "c")
    pool = _DiesOn("patient-02.mcap")
    alone: list[_DiesOn] = []

    def solo(workers: int) -> _DiesOn:  # each retry in a "process" of its own, which dies again
        assert workers == 1
        alone.append(_DiesOn("patient-02.mcap"))
        return alone[-1]

    monkeypatch.setattr(cohort_mod, "local_process_pool", solo)
    calls: list[tuple[int, int, int]] = []  # (done, total, retries started by then)
    rep = report_cohort(
        tmp_path / "c", tmp_path / "r", executor=pool, options=OPTS,
        progress=lambda done, total: calls.append((done, total, len(alone))),
    )  # fmt: skip
    # the pool gives up sessions 2 and 3; each counts once, when its own retry has ended
    assert calls == [(0, 3, 0), (1, 3, 0), (2, 3, 1), (3, 3, 2)]
    assert pool.ran == ["patient-01.mcap"] and [a.ran for a in alone] == [[], ["patient-03.mcap"]]
    assert [r.patient_id for r in rep.results] == ["P1", "P3"]
    assert [(f.file_name, f.error) for f in rep.failed] == [
        ("patient-02.mcap", f"{paths[1]}: {cohort_mod.DIED}")
    ]
    assert {"figures/01-P1-axes.png", "figures/02-P3-axes.png"} <= set(rep.files)
    doc = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert doc["failed"] == [{"file": "patient-02.mcap", "error": f"{paths[1]}: {cohort_mod.DIED}"}]


@pytest.mark.slow
def test_sessions_queued_behind_a_dying_worker_are_analysed_again(tmp_path: Path) -> None:
    _cohort(tmp_path / "c")
    pool = _DiesOn("patient-02.mcap")  # dies once; the retry runs in a real process of its own
    rep = report_cohort(tmp_path / "c", tmp_path / "r", executor=pool, options=OPTS)
    assert [r.patient_id for r in rep.results] == ["P1", "P2", "P3"] and not rep.failed


@pytest.mark.slow
def test_a_lab_session_whose_figures_fail_keeps_its_note_in_its_section(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A lab session (no biopsy events) whose figures fail is reported without them, and says
    so under the lab section, as a patient's page does (the note was dropped)."""
    from dataclasses import replace

    from fulcrum_analysis.report import cohort_figures as cohort_mod
    from fulcrum_analysis.report.cohort import write_report
    from fulcrum_analysis.report.patient import result_from_session

    lab = replace(
        result_from_session(make_session("L1", n=600, seed=4), OPTS, file_name="l1.mcap"),
        source="lab",
    )
    real = cohort_mod.render_patient_figures

    def render(result: object, label: str | None = None, formats: tuple = ("png",)) -> object:
        if label == "L1":
            raise MemoryError("no room for the figure")
        return real(result, label, formats)  # type: ignore[arg-type]

    monkeypatch.setattr(cohort_mod, "render_patient_figures", render)
    rep = write_report([lab], tmp_path / "r", workers=1, options=OPTS)
    note = "figures not drawn: l1.mcap: MemoryError: no room for the figure"
    assert rep.results[0].notes[-1] == note
    assert f'<li class="note">L1: {note}</li>' in rep.index_html.read_text()
