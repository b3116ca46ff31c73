"""The cohort report: analyse every session of a directory and write figures, tables and HTML.

:func:`report_cohort` maps :func:`fulcrum_analysis.report.patient.analyze_patient` over the sessions
(``*.mcap``) of a directory through a :class:`concurrent.futures.Executor` (docs/design/layers.md):
a local :class:`~concurrent.futures.ProcessPoolExecutor` by default, or any executor the caller
hands in (a ``dask.distributed`` client's executor, a thread pool in tests). Figures are rendered
through the same executor, so the work spreads over the workers; the workers return bytes, and only
the calling process writes files.

Output directory layout::

    OUT_DIR/
      index.html                 the self-contained report (figures embedded)
      summary.json               headline numbers, per-patient numbers, failures, provenance
      tables/sites.csv           one row per biopsy core of every session
      tables/site_summary.csv    one row per site label over the cohort
      tables/patients.csv        one row per session
      tables/cohort_summary.csv  metric, value, unit
      tables/cohort_intervals.csv cohort mean |eps| with its 95 % interval, per fulcrum
                                 definition and group (report.statistics)
      figures/cohort-boxplot.png     (and .svg with formats=("png", "svg"))
      figures/sensitivity.png        the cohort mean under each fulcrum definition
      figures/<session>-{sites,axes,trajectory}.png
      patients/<session>.json    the ``analyze --json`` document of each session
      results/<session>.json     the result record of each session, failed ones as
                                 results/failed-NN.json: what the report is drawn from,
                                 read back by report.results.read_results

Everything is keyed by session, never by patient id (two sessions may carry one id): ``<session>``
is ``NN-<id>``, ``NN`` the session's position among the analysed ones, so names are unique by
construction (:mod:`fulcrum_analysis.report._sessions`); the tables carry it in their
``session`` column, with the session's ``file``.

Everything is written into a temporary directory beside ``OUT_DIR`` and renamed into place at
the end, so an interrupted run leaves either the previous report or the new one, never half of
one. An existing ``OUT_DIR`` is replaced only if it is empty or is itself a report written by this
function (its ``summary.json`` says so); anything else is refused rather than deleted.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import os
import shutil
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd

from fulcrum_analysis._atomic import MANIFEST_NAME, staged_directory
from fulcrum_analysis._pool import local_process_pool, map_ordered, shut_down_after
from fulcrum_analysis._resources import FOXGLOVE_LAYOUT
from fulcrum_analysis._text import summary_html, summary_repr
from fulcrum_analysis._version import __version__
from fulcrum_analysis.core.checks import AT_LEAST_ONE, check_option
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import is_recording
from fulcrum_analysis.report._outdir import GENERATOR, check_replaceable_dir, has_summary_by
from fulcrum_analysis.report._sessions import safe_name
from fulcrum_analysis.report.cohort_figures import (
    DEFAULT_FORMATS,
    check_formats,
    figure_failure,
    render_boxplot,
    render_sensitivity,
    render_session,
)
from fulcrum_analysis.report.html import HtmlSection, Provenance, render_html
from fulcrum_analysis.report.patient import (
    FailedSession,
    PatientOptions,
    PatientResult,
    analyze_patient,
    failure_message,
)
from fulcrum_analysis.report.results import (
    RESULTS_DIR,
    check_recordings,
    read_report_records,
    record_of,
    record_text,
)
from fulcrum_analysis.report.sections import lab_section, lab_table, statistics_section
from fulcrum_analysis.report.statistics import (
    BOOTSTRAP_SEED,
    cross_variant_summary,
    interval_summary,
    interval_table,
)
from fulcrum_analysis.report.tables import (
    cohort_summary,
    csv_text,
    patient_table,
    sessions_of,
    site_summary_table,
    site_table,
)

__all__ = [
    "GENERATOR",
    "CohortReport",
    "analyze_cohort",
    "build_report",
    "check_output_dir",
    "check_sessions_outside",
    "executor_pool",
    "find_sessions",
    "redraw_report",
    "report_cohort",
    "safe_name",
    "summary_document",
    "with_budget",
    "write_report",
]

ProgressCallback = Callable[[int, int], None]
T = TypeVar("T")


def find_sessions(cohort_dir: str | os.PathLike[str]) -> list[Path]:
    """The session files of a cohort directory, sorted by name; a recording named itself (a
    file, a rosbag2 folder) is a cohort of that one session.

    Raises
    ------
    InvalidInputError
        If ``cohort_dir`` is not a directory or holds no ``.mcap`` file.
    """
    d = Path(cohort_dir)
    if not d.exists():
        raise InvalidInputError("does not exist: expected a cohort directory", path=d)
    if is_recording(d):  # one recording (a file, a rosbag2 folder): a report of one session
        return [d]
    if not d.is_dir():
        raise InvalidInputError(
            "is not a directory nor a recording (.mcap, .bag, .csv, .mha, .mhd, a rosbag2 "
            "folder): expected a cohort directory or one recording",
            path=d,
        )
    files = sorted(p for p in d.iterdir() if is_recording(p))
    if not files:
        raise InvalidInputError(
            "holds no .mcap session file: write one with `fulcrum-analysis simulate cohort` "
            "or point to the directory of your recordings",
            path=d,
        )
    return files


@dataclass(frozen=True, eq=False)
class CohortReport:
    """A cohort's report: built in memory (:func:`build_report`), then written
    (:meth:`write`); :func:`report_cohort` does both.

    Attributes
    ----------
    title
        Title of the HTML page.
    summary
        Cohort summary (metric, value, unit).
    patients
        Per-patient table.
    sites
        Per-site table (every core of every patient).
    results
        The analysed patients, in file order.
    failed
        The sessions that could not be analysed, with their error.
    contents
        Every file of the report, by its path relative to the report directory: bytes or text.
    out_dir
        Where the report was written; ``None`` until it is.
    files
        Every file written, relative to ``out_dir`` (the manifest included); empty until
        written.
    """

    title: str
    summary: pd.DataFrame
    patients: pd.DataFrame
    sites: pd.DataFrame
    results: tuple[PatientResult, ...]
    failed: tuple[FailedSession, ...]
    contents: Mapping[str, bytes | str] = field(repr=False)
    out_dir: Path | None = None
    files: tuple[str, ...] = ()

    @property
    def index_html(self) -> Path | None:
        """``out_dir / "index.html"``, or ``None`` before the report is written."""
        return None if self.out_dir is None else self.out_dir / "index.html"

    def write(
        self,
        out_dir: str | os.PathLike[str],
        *,
        force: bool = False,
        inputs: Sequence[str | os.PathLike[str]] = (),
    ) -> CohortReport:
        """Write the report into ``out_dir`` (atomically) and return it with ``out_dir`` and
        ``files`` set.

        ``inputs`` are copied into ``out_dir/sessions/`` (with the Foxglove layout beside the
        first one, if there is one). ``force`` as for :func:`report_cohort`.

        Raises
        ------
        InvalidInputError
            If ``out_dir`` exists and is not a report of ours, or holds files it did not write
            (unless ``force``), or holds an input or lies inside one.
        """
        out = Path(out_dir)
        copied = [Path(p) for p in inputs]
        check_output_dir(out, force=force)
        _check_inputs_outside(copied, out)
        written: list[str] = []
        with staged_directory(out) as tmp:
            for rel, data in self.contents.items():
                target = tmp / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                if isinstance(data, str):
                    target.write_text(data, encoding="utf-8", newline="\n")
                else:
                    target.write_bytes(data)
                written.append(rel)
            for src in copied:
                target = tmp / "sessions" / src.name
                target.parent.mkdir(exist_ok=True)
                shutil.copy2(src, target)
                written.append(f"sessions/{src.name}")
            if copied and (layout := copied[0].parent / FOXGLOVE_LAYOUT).is_file():
                shutil.copy2(layout, tmp / "sessions" / FOXGLOVE_LAYOUT)  # with the sessions
                written.append(f"sessions/{FOXGLOVE_LAYOUT}")
        written.append(MANIFEST_NAME)
        return replace(self, out_dir=out, files=tuple(sorted(written)))

    def _summary_rows(self) -> list[tuple[str, object]]:
        rows: list[tuple[str, object]] = [
            ("index_html", self.index_html),
            ("sessions_analysed", len(self.results)),
            ("sessions_failed", len(self.failed)),
        ]
        if len(self.sites):
            rows.append(("cores", len(self.sites)))
            rows.append(("mean_error_mm", f"{self.metric('mean_error_mm'):.2f}"))
        return rows

    def __repr__(self) -> str:
        """One line: where the report is, sessions analysed and failed, the mean ``|eps|``."""
        return summary_repr("CohortReport", self._summary_rows())

    def _repr_html_(self) -> str:
        """Jupyter: the same as a small table."""
        return summary_html("CohortReport", self._summary_rows())

    def metric(self, name: str) -> float:
        """One value of :attr:`summary` by metric name."""
        row = self.summary.loc[self.summary["metric"] == name, "value"]
        if row.empty:
            raise KeyError(name)
        return float(row.iloc[0])


# -- summary.json ----------------------------------------------------------------------------


def _num(x: Any) -> Any:
    """JSON-safe number: NaN and Inf become ``None`` (JSON has neither)."""
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def summary_document(
    summary: pd.DataFrame,
    patients: pd.DataFrame,
    sites: pd.DataFrame,
    failed: Sequence[FailedSession],
    provenance: Provenance,
) -> dict[str, Any]:
    """The ``summary.json`` document: numbers first, provenance in its own object."""
    per_patient = []
    for row in patients.to_dict(orient="records"):
        rows = sites[sites["session"] == row["session"]]
        entry = {k: _num(v) for k, v in row.items()}
        entry["sites"] = [
            {
                "site": str(s["site"]),
                "kind": str(s["kind"]),
                "t_s": _num(s["t_s"]),
                "error_mm": [_num(s["ex_mm"]), _num(s["ey_mm"]), _num(s["ez_mm"])],
                "error_norm_mm": _num(s["error_norm_mm"]),
            }
            for s in rows.to_dict(orient="records")
        ]
        per_patient.append(entry)
    return {
        "generator": GENERATOR,
        "cohort": {
            str(m): (int(v) if u == "count" and np.isfinite(v) else _num(v))
            for m, v, u in zip(summary["metric"], summary["value"], summary["unit"], strict=True)
        },
        "patients": per_patient,
        "failed": [{"file": f.file_name, "error": f.error} for f in failed],
        "provenance": {
            "package_version": provenance.package_version,
            "command_line": provenance.command_line,
            "created_utc": provenance.created_utc,
            "inputs": [{"file": n, "sha256": s} for n, s in provenance.inputs],
            **{k: v for k, v in provenance.extra},
        },
    }


# -- the run ---------------------------------------------------------------------------------


def _check_inputs_outside(paths: Sequence[Path], out_dir: Path) -> None:
    """Refuse an output directory that holds an input: replacing it would delete the input."""
    out = out_dir.resolve()
    for p in paths:
        if p.is_dir() and out.is_relative_to(p.resolve()):  # a rosbag2 folder is one input
            raise InvalidInputError(
                f"is inside the recording {p}; choose an output outside it (inputs are never "
                "modified)",
                path=out_dir,
            )
        if p.resolve().is_relative_to(out):
            raise InvalidInputError(
                f"holds the input session {p}; replacing the report would delete it: "
                "choose an output directory outside the sessions' folder",
                path=out_dir,
            )


def _default_title(cohort_dir: Path) -> str:
    kind = "session" if is_recording(cohort_dir) else "cohort"
    return f"Fixed-fulcrum tip error: {kind} {cohort_dir.name}"


def check_sessions_outside(cohort_dir: str | os.PathLike[str], out_dir: Path) -> None:
    """Raise :class:`InvalidInputError` if ``out_dir`` holds a session of ``cohort_dir``,
    naming it (replacing the report would delete it). Nothing is said here of a cohort without
    sessions, nor of ``out_dir`` being the cohort folder itself (the command's generic check of
    its inputs says that)."""
    try:
        paths = find_sessions(cohort_dir)
    except InvalidInputError:
        return
    if Path(cohort_dir).resolve() != Path(out_dir).resolve():
        _check_inputs_outside(paths, Path(out_dir))


def check_output_dir(out_dir: str | os.PathLike[str], *, force: bool = False) -> None:
    """Raise :class:`InvalidInputError` unless ``out_dir`` is absent, empty or a report of ours
    (holding no file of the user's, unless ``force``)."""
    check_replaceable_dir(
        out_dir,
        is_ours=has_summary_by(GENERATOR),
        refusal="exists and is not a fulcrum-analysis report (no summary.json written by it): "
        "refusing to replace it; choose a new or empty output directory",
        force=force,
    )


def _failed(path: Path, err: Exception) -> FailedSession:
    return FailedSession(path.name, "", failure_message(path, err))


#: What a session whose worker process died is listed with (a session that exhausts the memory
#: gets its process killed by the system rather than a MemoryError).
DIED = "the process analysing it died (killed by the system: out of memory?); not analysed"


def _analyze_all(
    pool: cf.Executor,
    paths: Sequence[Path],
    options: PatientOptions,
    on_done: ProgressCallback | None,
) -> tuple[list[PatientResult | FailedSession], bool]:
    """Every session through ``pool``, in order, and whether the pool broke.

    A worker process that dies (killed for its memory, a crash in a compiled library) breaks a
    process pool: the session it ran and every session still queued fail with it. Each of those
    is analysed again in a process of its own, so that only the session that kills its process
    is lost, and listed with :data:`DIED`; the others are reported. ``on_done(done, n)`` counts
    sessions finished: a lost one when its own analysis ends, not when the pool gives it up.
    """
    done, lost_now = 0, False

    def on_error(path: Path, err: Exception) -> PatientResult | FailedSession | None:
        nonlocal lost_now
        lost_now = isinstance(err, cf.BrokenExecutor)  # map_ordered calls on_done next
        return None if lost_now else _failed(path, err)

    def finished(*_of_map: int) -> None:
        nonlocal done, lost_now
        if lost_now:
            lost_now = False
            return
        done += 1
        if on_done is not None:
            on_done(done, len(paths))

    outcomes = map_ordered(pool, analyze_patient, paths, options, on_done=finished,
                            on_error=on_error)  # fmt: skip
    lost = [k for k, o in enumerate(outcomes) if o is None]
    for k in lost:
        outcomes[k] = _analyze_alone(paths[k], options)
        finished()
    return [o for o in outcomes if o is not None], bool(lost)


def _analyze_alone(path: Path, options: PatientOptions) -> PatientResult | FailedSession:
    with shut_down_after(local_process_pool(1)) as solo:
        try:
            return solo.submit(analyze_patient, path, options).result()
        except cf.BrokenExecutor:
            return FailedSession(path.name, "", f"{path}: {DIED}")
        except Exception as err:
            return _failed(path, err)


def _default_command_line() -> str:
    return " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "report_cohort"


#: The libraries whose installed versions the provenance names (they make the numbers and figures).
PROVENANCE_LIBRARIES = ("numpy", "scipy", "pandas", "matplotlib")


def _installed_version(dist: str) -> str:
    """The installed version of ``dist`` (its distribution metadata), or "unknown"."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


@contextmanager
def executor_pool(
    executor: cf.Executor | None, workers: int | None, n_tasks: int
) -> Iterator[cf.Executor]:
    """The caller's executor, or a local pool of ``workers`` processes shut down at the end.

    ``workers=None`` means one process per CPU, at most ``n_tasks``; one worker runs the tasks
    in this process (no pool to start).
    """
    if workers is not None:
        check_option("workers", workers, AT_LEAST_ONE)
    if executor is not None:
        yield executor
        return
    n = workers or max(1, min(n_tasks, os.cpu_count() or 1))
    with shut_down_after(_InlineExecutor() if n == 1 else local_process_pool(n)) as pool:
        yield pool


def analyze_cohort(
    paths: Sequence[str | os.PathLike[str]],
    *,
    options: PatientOptions | None = None,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
) -> list[PatientResult | FailedSession]:
    """Map :func:`analyze_patient` over session files through an executor; results in order.

    Parameters
    ----------
    paths
        Session files.
    options
        How each patient is analysed.
    executor, workers
        As for :func:`report_cohort`.
    progress
        ``progress(done, total)``: sessions analysed of all sessions, as for
        :func:`report_cohort`.

    Returns
    -------
    list of PatientResult or FailedSession
        One per path, in the order of ``paths``; a session that fails is a
        :class:`FailedSession`, it does not raise.
    """
    files = [Path(p) for p in paths]
    if progress is not None:
        progress(0, len(files))
    with executor_pool(executor, workers, len(files)) as pool:
        return _analyze_all(pool, files, options or PatientOptions(), progress)[0]


def report_cohort(
    cohort_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    options: PatientOptions | None = None,
    title: str | None = None,
    command_line: str | None = None,
    sections: Iterable[HtmlSection] = (),
    extra_summary: dict[str, Any] | None = None,
    files: Sequence[str | os.PathLike[str]] | None = None,
    copy_inputs: bool = False,
    force: bool = False,
    formats: Sequence[str] = DEFAULT_FORMATS,
    progress: ProgressCallback | None = None,
) -> CohortReport:
    """Analyse every session of ``cohort_dir`` and write the report into ``out_dir``.

    Parameters
    ----------
    cohort_dir
        Directory of ``.mcap`` session files (one per patient).
    out_dir
        Report directory (created; an earlier report there is replaced atomically).
    executor
        Runs the per-patient work and the figures. ``None``: a local process pool of
        ``workers`` processes, shut down at the end. A caller's executor is not shut down.
    workers
        Processes of the default pool (``None``: one per CPU, at most one per session);
        ignored when ``executor`` is given. ``1`` runs everything in this process.
    options
        How each patient is analysed (estimator, tracker window, subsampling).
    title
        Title of the HTML page.
    command_line
        Shown in the provenance (default: this process's ``sys.argv``).
    sections
        Extra HTML sections (e.g. the control study), placed after the cohort summary.
    extra_summary
        Extra top-level entries of ``summary.json`` (must be JSON-serialisable).
    files
        The sessions to report, instead of every ``.mcap`` of ``cohort_dir``.
    copy_inputs
        Also copy the session files into ``out_dir/sessions/`` (the demo keeps its synthetic
        sessions with its report this way).
    force
        Replace an earlier report even if files the user added there (not in its list of
        files) would be deleted with it; without it they are named in the error.
    formats
        The figure files to write: ``"png"`` and/or ``"svg"``
        (:data:`~fulcrum_analysis.report.cohort_figures.FIGURE_FORMATS`). Each figure is
        rendered once per format; the HTML embeds the PNG, rendered in any case.
    progress
        ``progress(done, total)``: ``done`` sessions analysed of ``total``, the number of
        sessions; called with ``(0, total)`` first, then once per session as it finishes (one
        that fails counts too), up to ``(total, total)``. The cohort's figures and the writing
        come after the last call and are not counted as sessions.

    Returns
    -------
    CohortReport

    Raises
    ------
    InvalidInputError
        If ``cohort_dir`` holds no session, ``workers`` is not positive, ``formats`` names an
        unknown format, or ``out_dir`` exists
        and is not a report this function wrote, or holds files it did not write (unless
        ``force``). A session that cannot be read or analysed does not raise: it is listed in
        the report with its error.
    """
    paths = [Path(f) for f in files] if files is not None else find_sessions(cohort_dir)
    formats = check_formats(formats)
    check_output_dir(Path(out_dir), force=force)
    _check_inputs_outside(paths, Path(out_dir))
    opts = options or PatientOptions()
    if progress is not None:
        progress(0, len(paths))
    with executor_pool(executor, workers, len(paths)) as pool:
        outcomes, broken = _analyze_all(pool, paths, opts, progress)
        if opts.kinematic_sd is not None:  # computed by each session's task (issue 23)
            sections, extra_summary = with_budget(outcomes, opts.kinematic_sd, sections,
                                                  extra_summary)  # fmt: skip
        built = _build(
            outcomes, pool=_InlineExecutor() if broken else pool, drawn=None, options=opts,
            title=title or _default_title(Path(cohort_dir)), command_line=command_line,
            sections=tuple(sections), extra_summary=extra_summary, formats=formats,
        )  # fmt: skip
    return built.write(out_dir, force=force, inputs=paths if copy_inputs else ())


def with_budget(
    outcomes: Sequence[PatientResult | FailedSession],
    kinematic_sd: str,
    sections: Iterable[HtmlSection],
    extra_summary: dict[str, Any] | None,
) -> tuple[tuple[HtmlSection, ...], dict[str, Any]]:
    """The kinematic budget's section first among ``sections``, its rows in the summary
    (``kinematic_budget`` first among ``extra_summary``): from each outcome's
    :attr:`~fulcrum_analysis.report.patient.PatientResult.budget_row`, as analysed or as read
    back from its record."""
    from fulcrum_analysis.report.budget_section import budget_section

    rows = [
        (o.budget_row or {"file": o.file_name, "error": "no kinematic budget"})
        if isinstance(o, PatientResult)
        else {"file": o.file_name, "error": o.error}
        for o in outcomes
    ]
    extra = {"kinematic_budget": {"kinematic_sd": kinematic_sd, "sessions": rows}}
    return (budget_section(rows, kinematic_sd), *sections), {**extra, **(extra_summary or {})}


def build_report(
    outcomes: Sequence[PatientResult | FailedSession],
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    options: PatientOptions | None = None,
    title: str = "Fixed-fulcrum tip error",
    command_line: str | None = None,
    sections: Iterable[HtmlSection] = (),
    extra_summary: dict[str, Any] | None = None,
    formats: Sequence[str] = DEFAULT_FORMATS,
    progress: ProgressCallback | None = None,
) -> CohortReport:
    """The report of patients already analysed, built in memory (write it with
    :meth:`CohortReport.write`).

    Parameters are those of :func:`report_cohort`; ``outcomes`` are the per-patient records
    (:class:`PatientResult` or :class:`FailedSession`, analysed or read back with
    :func:`~fulcrum_analysis.report.results.read_results`) in the order to report them, and
    ``options`` only describe, in the provenance, how they were analysed. ``progress(done,
    total)`` counts the sessions whose figures are drawn (a failed one has none: it counts at
    once), ``total`` the number of sessions; the cohort's figures and the page come after.
    """
    formats = check_formats(formats)
    with executor_pool(executor, workers, len(outcomes)) as pool:
        return _build(
            outcomes, pool=pool, drawn=progress, options=options or PatientOptions(),
            title=title, command_line=command_line, sections=tuple(sections),
            extra_summary=extra_summary, formats=formats,
        )  # fmt: skip


def write_report(
    outcomes: Sequence[PatientResult | FailedSession],
    out_dir: str | os.PathLike[str],
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    options: PatientOptions | None = None,
    title: str = "Fixed-fulcrum tip error",
    command_line: str | None = None,
    sections: Iterable[HtmlSection] = (),
    extra_summary: dict[str, Any] | None = None,
    force: bool = False,
    formats: Sequence[str] = DEFAULT_FORMATS,
    progress: ProgressCallback | None = None,
) -> CohortReport:
    """:func:`build_report` of ``outcomes``, written into ``out_dir`` (:meth:`CohortReport.write`;
    ``force`` as for :func:`report_cohort`). ``out_dir`` is checked before the report is built,
    so that a refusal costs nothing."""
    check_output_dir(Path(out_dir), force=force)
    built = build_report(
        outcomes, executor=executor, workers=workers, options=options, title=title,
        command_line=command_line, sections=sections, extra_summary=extra_summary,
        formats=formats, progress=progress,
    )  # fmt: skip
    return built.write(out_dir, force=force)


def _build(
    outcomes: Sequence[PatientResult | FailedSession],
    *,
    pool: cf.Executor,
    drawn: ProgressCallback | None,
    options: PatientOptions,
    title: str,
    command_line: str | None,
    sections: tuple[HtmlSection, ...],
    extra_summary: dict[str, Any] | None,
    formats: tuple[str, ...],
) -> CohortReport:
    every = [o for o in outcomes if isinstance(o, PatientResult)]
    failed = [o for o in outcomes if isinstance(o, FailedSession)]
    # lab recordings (no biopsy events) have their own section, out of the cohort statistics
    results = [r for r in every if not r.is_lab]
    labs = [r for r in every if r.is_lab]
    if drawn is not None:  # sessions whose figures are drawn; a failed one has none to draw
        drawn(len(failed), len(outcomes))
    sites = site_table(results)
    intervals = interval_table(results) if len(sites) else None
    stats_doc = (
        None
        if intervals is None
        else {**interval_summary(intervals), "cross_variants": cross_variant_summary(results)}
    )
    ci = None if stats_doc is None else stats_doc["mean_error_mm_ci95"]
    box_future = (
        pool.submit(render_boxplot, sites, None if ci is None else (ci[0], ci[1]), formats)
        if len(sites)
        else None
    )
    sens_future = (
        pool.submit(render_sensitivity, intervals, formats) if intervals is not None else None
    )
    all_keys = sessions_of(every)
    key_of = {id(r): k for r, k in zip(every, all_keys, strict=True)}
    keys = [key_of[id(r)] for r in results]
    lab_keys = [key_of[id(r)] for r in labs]
    labelled = [(r, key_of[id(r)].label) for r in results + labs]
    on_drawn = None if drawn is None else (lambda k, _: drawn(len(failed) + k, len(outcomes)))
    by_session = map_ordered(pool, render_session, labelled, formats, on_done=on_drawn,
                             on_error=figure_failure)  # fmt: skip
    rendered: list[dict[str, dict[str, bytes]]] = []
    for k, figures_of in enumerate(by_session):
        if isinstance(figures_of, str):  # the session stays in the report, without figures
            group, i = (results, k) if k < len(results) else (labs, k - len(results))
            group[i] = replace(group[i], notes=(*group[i].notes, figures_of))
            figures_of = {}
        rendered.append(figures_of)
    lab_rendered = rendered[len(results) :]
    rendered = rendered[: len(results)]
    labs_frame = lab_table(labs, [k.name for k in lab_keys]) if labs else None
    boxplot = box_future.result() if box_future is not None else None
    sensitivity = sens_future.result() if sens_future is not None else None
    if intervals is not None:
        png = None if sensitivity is None else sensitivity["png"]
        sections = (*sections, statistics_section(intervals, png))
    if labs_frame is not None:
        sections = (*sections, lab_section(labs_frame, [k.heading for k in lab_keys],
                                            lab_rendered, [r.notes for r in labs]))  # fmt: skip

    summary = cohort_summary(results, failed)
    patients = patient_table(results)
    by_site = site_summary_table(results)
    window = "off" if options.window_s is None else f"{options.window_s:g}"
    provenance = Provenance(
        package_version=__version__,
        command_line=command_line or _default_command_line(),
        created_utc=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        inputs=tuple((o.file_name, o.sha256) for o in outcomes),
        extra=(
            ("python", sys.version.split()[0]),
            *((dist, _installed_version(dist)) for dist in PROVENANCE_LIBRARIES),
            ("seed of the resampled intervals", str(BOOTSTRAP_SEED)),
            ("estimator", options.estimator),
            ("moving-fulcrum window (s)", window),
        ),
    )

    contents: dict[str, bytes | str] = {}
    names = [k.name for k in keys]  # unique by construction: never two outputs on one path
    for fmt in formats:
        if boxplot is not None:
            contents[f"figures/cohort-boxplot.{fmt}"] = boxplot[fmt]
        if sensitivity is not None:
            contents[f"figures/sensitivity.{fmt}"] = sensitivity[fmt]
    for name, r, figures_of in zip(
        names + [k.name for k in lab_keys], results + labs, rendered + lab_rendered, strict=True
    ):
        for key, by_format in figures_of.items():
            for fmt in formats:
                contents[f"figures/{name}-{key}.{fmt}"] = by_format[fmt]
        contents[f"patients/{name}.json"] = json.dumps(r.analysis_json, indent=2) + "\n"
    for rel, record in _result_records(outcomes, key_of, title, options):
        contents[rel] = record_text(record)
    for rel, frame in (
        ("tables/sites.csv", sites),
        ("tables/site_summary.csv", by_site),
        ("tables/patients.csv", patients),
        ("tables/cohort_summary.csv", summary),
        *((("tables/cohort_intervals.csv", intervals),) if intervals is not None else ()),
        *((("tables/lab_sessions.csv", labs_frame),) if labs_frame is not None else ()),
    ):
        contents[rel] = csv_text(frame)
    for section in sections:  # e.g. the control study's table1.csv and figures
        contents.update(section.files)
    doc = summary_document(summary, patients, sites, failed, provenance)
    if stats_doc is not None:
        doc["cohort"].update(stats_doc)
    if labs_frame is not None:
        doc["lab_sessions"] = [
            {k: _num(v) for k, v in row.items()} for row in labs_frame.to_dict("records")
        ]
    if extra_summary:
        doc.update(extra_summary)
    contents["summary.json"] = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    png_paths: dict[bytes, str] = {}  # each figure's file, for the page's links
    for rel, data in contents.items():
        if rel.endswith(".png") and isinstance(data, bytes):
            png_paths.setdefault(data, rel)
    contents["index.html"] = render_html(
        title=title,
        summary=summary,
        patients=patients,
        results=results,
        failed=failed,
        site_frames=[sites[sites["session"] == name].reset_index(drop=True) for name in names],
        headings=[k.heading for k in keys],
        site_summary=by_site,
        cohort_figures={} if boxplot is None else {"boxplot": boxplot["png"]},
        patient_figures=[{k: v["png"] for k, v in f.items()} for f in rendered],
        provenance=provenance,
        sections=sections,
        session_names=names,
        figure_paths=png_paths,
    )
    return CohortReport(
        title=title,
        summary=summary,
        patients=patients,
        sites=sites,
        results=tuple(results + labs),
        failed=tuple(failed),
        contents=contents,
    )


def redraw_report(
    out_dir: str | os.PathLike[str],
    new_dir: str | os.PathLike[str],
    *,
    recordings: Sequence[str | os.PathLike[str]] | None = None,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    command_line: str | None = None,
    force: bool = False,
    formats: Sequence[str] = DEFAULT_FORMATS,
    progress: ProgressCallback | None = None,
) -> CohortReport:
    """Write the report ``out_dir`` was drawn from again, into ``new_dir``, from its records.

    No recording is read, unless ``recordings`` are named: then each is read once, for its
    SHA-256, and a report whose recordings changed is refused.

    Raises
    ------
    InvalidInputError
        As :func:`~fulcrum_analysis.report.results.read_results`; if ``recordings`` are not
        those of the report or one's SHA-256 is not the recorded one; as
        :func:`write_report`.
    """
    formats = check_formats(formats)
    check_output_dir(Path(new_dir), force=force)  # before any record or recording is read
    back = read_report_records(out_dir)
    if recordings is not None:
        check_recordings(back, [Path(p) for p in recordings])
    sections: tuple[Any, ...] = ()
    extra = None
    if back.options.kinematic_sd is not None:
        sections, extra = with_budget(back.outcomes, back.options.kinematic_sd, (), None)
    return build_report(  # new_dir checked above, and again as it is written
        back.outcomes, executor=executor, workers=workers, options=back.options,
        title=back.title, command_line=command_line, sections=sections, extra_summary=extra,
        formats=formats, progress=progress,
    ).write(new_dir, force=force)  # fmt: skip


def _result_records(
    outcomes: Sequence[PatientResult | FailedSession],
    key_of: dict[int, Any],
    title: str,
    options: PatientOptions,
) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(path, record)`` of each outcome's result record (:mod:`fulcrum_analysis.report.results`):
    ``results/<session>.json`` for an analysed session, ``results/failed-NN.json`` for a failed
    one (``NN`` its place among the failed), each holding its place among ``outcomes``."""
    n_failed = sum(isinstance(o, FailedSession) for o in outcomes)
    width = max(2, len(str(n_failed)))
    k_failed = 0
    for position, o in enumerate(outcomes):
        if isinstance(o, PatientResult):
            session = key_of[id(o)].name
            rel = f"{RESULTS_DIR}/{session}.json"
        else:
            k_failed += 1
            session = None
            rel = f"{RESULTS_DIR}/failed-{k_failed:0{width}d}.json"
        yield rel, record_of(o, position=position, outcomes=len(outcomes), session=session,
                             title=title, options=options)  # fmt: skip


class _InlineExecutor(cf.Executor):
    """Runs each task at submit time in this process (``workers=1``: no pool to start)."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> cf.Future[T]:
        fut: cf.Future[T] = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as err:  # delivered through the future, as a pool would
            fut.set_exception(err)
        return fut
