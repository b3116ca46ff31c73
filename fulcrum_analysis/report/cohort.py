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
import gc
import io
import json
import math
import os
import shutil
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from html import escape as _e
from pathlib import Path
from typing import Any, TypeVar

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fulcrum_analysis._atomic import MANIFEST_NAME, staged_directory
from fulcrum_analysis._pool import local_process_pool, map_ordered, shut_down_after
from fulcrum_analysis._resources import FOXGLOVE_LAYOUT
from fulcrum_analysis._text import summary_html, summary_repr
from fulcrum_analysis._version import __version__
from fulcrum_analysis.core.checks import AT_LEAST_ONE, check_option
from fulcrum_analysis.core.definitions import DEFINITIONS
from fulcrum_analysis.core.interval import MIN_STUDENTIZED_PATIENTS, format_interval
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import is_recording
from fulcrum_analysis.report import figures as figs
from fulcrum_analysis.report._outdir import check_replaceable_dir, has_summary_by
from fulcrum_analysis.report._sessions import safe_name
from fulcrum_analysis.report.html import HtmlSection, Provenance, render_html
from fulcrum_analysis.report.patient import (
    FailedSession,
    PatientOptions,
    PatientResult,
    analyze_patient,
    failure_message,
)
from fulcrum_analysis.report.results import RESULTS_DIR, record_of, record_text
from fulcrum_analysis.report.statistics import (
    BOOTSTRAP_SEED,
    PAPER_MEAN_ERROR_MM,
    cross_variant_summary,
    interval_summary,
    interval_table,
)
from fulcrum_analysis.report.tables import (
    cohort_summary,
    patient_table,
    sessions_of,
    site_summary_table,
    site_table,
    write_csv,
)

__all__ = [
    "GENERATOR",
    "CohortReport",
    "analyze_cohort",
    "check_output_dir",
    "check_sessions_outside",
    "executor_pool",
    "find_sessions",
    "render_boxplot",
    "render_patient_figures",
    "report_cohort",
    "safe_name",
    "summary_document",
    "with_budget",
    "write_report",
]

#: What ``summary.json`` says in ``"generator"``: marks a directory this module may replace.
GENERATOR = "fulcrum-analysis report"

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
    """What :func:`report_cohort` produced.

    Attributes
    ----------
    out_dir
        The report directory.
    index_html
        ``out_dir / "index.html"``.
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
    files
        Every file written, relative to ``out_dir``.
    """

    out_dir: Path
    index_html: Path
    summary: pd.DataFrame
    patients: pd.DataFrame
    sites: pd.DataFrame
    results: tuple[PatientResult, ...]
    failed: tuple[FailedSession, ...]
    files: tuple[str, ...] = field(default_factory=tuple)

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


# -- figures ---------------------------------------------------------------------------------


#: The formats a report's figures can be written in; PNG is always rendered (the HTML embeds it).
FIGURE_FORMATS: tuple[str, ...] = ("png", "svg")
#: The figure files a report writes unless asked for others.
DEFAULT_FORMATS: tuple[str, ...] = ("png",)


def check_formats(formats: Iterable[str]) -> tuple[str, ...]:
    """``formats`` without repeats, in order, each one of :data:`FIGURE_FORMATS`.

    Raises
    ------
    InvalidInputError
        If ``formats`` is empty or names another format.
    """
    out = tuple(dict.fromkeys(f.strip().lower() for f in formats))
    bad = [f for f in out if f not in FIGURE_FORMATS]
    if bad or not out:
        raise InvalidInputError(
            f"formats: expected one or more of {', '.join(FIGURE_FORMATS)}, got "
            f"{', '.join(repr(f) for f in bad) if bad else 'none'}"
        )
    return out


def _encode(fig: Figure, formats: Sequence[str] = DEFAULT_FORMATS) -> dict[str, bytes]:
    """The figure rendered once per format, ``{format: bytes}``: PNG always (the HTML embeds it),
    and each other of ``formats``; SVG made reproducible (no date, fixed ids)."""
    out = {}
    for fmt in dict.fromkeys(("png", *formats)):
        buf = io.BytesIO()
        if fmt == "png":
            figs.save_png(fig, buf)
        else:
            with matplotlib.rc_context(
                {"svg.hashsalt": "fulcrum-analysis", "svg.fonttype": "path"}
            ):
                fig.savefig(buf, format=fmt, metadata={"Date": None})
        out[fmt] = buf.getvalue()
    return out


@contextmanager
def _collector_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off while a session's figures are drawn (then as it
    was): matplotlib allocates tens of thousands of small objects per figure, and the
    collections they trigger took about a tenth of the drawing time. The figures' garbage is
    collected at the next collection after."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()


def render_patient_figures(
    result: PatientResult, label: str | None = None, formats: Sequence[str] = DEFAULT_FORMATS
) -> dict[str, dict[str, bytes]]:
    """Fig. 7, Fig. 6 and the moving fulcrum of one session, as ``{key: {format: bytes}}``.

    Keys: ``"sites"`` (only if the session has biopsy events), ``"axes"``, ``"trajectory"``
    (only if the tracker ran). ``label`` names the session in the titles (default: its
    patient id), shown escaped (:func:`fulcrum_analysis.report.figures.figure_text`). Each
    figure is rendered once per format: PNG always, and each other of ``formats``.
    """
    with _collector_paused():
        return _render_patient_figures(result, label, formats)


def _render_patient_figures(
    result: PatientResult, label: str | None, formats: Sequence[str]
) -> dict[str, dict[str, bytes]]:
    out: dict[str, dict[str, bytes]] = {}
    pid = figs.figure_text(result.patient_id if label is None else label)
    if len(result.sites):
        sites = result.sites
        entries = result.analysis_json.get("sites") or []
        if [e.get("site") for e in entries] == [str(x) for x in sites["site"]]:
            # the sd of |eps| that A's own (serial) uncertainty explains, as error bars
            sites = sites.assign(
                error_norm_sd_serial_mm=[float(e["error_norm_sd_serial_mm"]) for e in entries]
            )
        out["sites"] = _encode(
            figs.site_errors_figure(sites, title=f"Tip error at the biopsy sites: {pid}"), formats
        )
    out["axes"] = _encode(
        figs.probe_axes_figure(
            result.lines_wrist_mm,
            result.lines_axis,
            result.lines_length_mm,
            result.fulcrum_mm,
            true_fulcrum_mm=None if result.truth is None else result.truth.fulcrum_mm,
            max_lines=max(1, result.lines_wrist_mm.shape[0]),
            n_samples=result.n_samples,
            title=f"Probe axes and fulcrum A: {pid}",
        ),
        formats,
    )
    if result.is_lab and result.lines_t_s.size == result.lines_wrist_mm.shape[0] > 0:
        out["distance"] = _encode(
            figs.line_distance_figure(
                result.lines_t_s,
                _line_distances(result),
                title=f"Distance of the probe axis from A: {pid}",
            ),
            formats,
        )
    tr = result.tracked
    if tr is not None and tr.sd_mm is not None:
        out["trajectory"] = _encode(
            figs.fulcrum_trajectory_figure(
                tr.t_s,
                tr.fulcrum_mm,
                tr.sd_mm,
                fixed_fulcrum_mm=result.fulcrum_mm,
                true_t_s=None if result.truth is None else result.truth.t_s,
                true_fulcrum_mm=None if result.truth is None else result.truth.fulcrum_mm,
                event_t_s=result.event_t_s,
                band_label="±2 sd (serially correlated residuals)",
                title=f"Moving fulcrum: {pid}",
            ),
            formats,
        )
    return out


def _line_distances(result: PatientResult) -> np.ndarray:
    """Distance of each kept probe axis from the session's A, mm."""
    r = result.fulcrum_mm - result.lines_wrist_mm
    u = result.lines_axis
    perp = r - u * np.einsum("ij,ij->i", r, u)[:, None]
    return np.sqrt(np.einsum("ij,ij->i", perp, perp))


def lab_table(results: Sequence[PatientResult], names: Sequence[str]) -> pd.DataFrame:
    """One row per lab session: A, its sd, the line residuals, the moving fulcrum's travel."""
    rows = []
    for name, r in zip(names, results, strict=True):
        d = _line_distances(r)
        sd = r.fulcrum_sd_serial_mm
        tr = r.tracked
        rows.append({
            "session": name, "file": r.file_name, "patient": r.patient_id,
            "n_samples": r.n_samples, "duration_s": r.duration_s,
            "ax_mm": r.fulcrum_mm[0], "ay_mm": r.fulcrum_mm[1], "az_mm": r.fulcrum_mm[2],
            "sd_serial_x_mm": sd[0], "sd_serial_y_mm": sd[1], "sd_serial_z_mm": sd[2],
            "line_rms_mm": r.rms_mm,
            "line_distance_p95_mm": float(np.percentile(d, 95)) if d.size else float("nan"),
            "moving_lateral_travel_mm": (
                float("nan") if tr is None or tr.lateral_path_mm is None else tr.lateral_path_mm
            ),
            "moving_lateral_span_mm": float("nan") if tr is None else tr.lateral_span_mm,
        })  # fmt: skip
    return pd.DataFrame(rows, columns=list(LAB_COLUMNS))


#: Columns of ``tables/lab_sessions.csv`` (and of ``summary.json``'s ``lab_sessions``).
LAB_COLUMNS = (
    "session", "file", "patient", "n_samples", "duration_s", "ax_mm", "ay_mm", "az_mm",
    "sd_serial_x_mm", "sd_serial_y_mm", "sd_serial_z_mm", "line_rms_mm",
    "line_distance_p95_mm", "moving_lateral_travel_mm", "moving_lateral_span_mm",
)  # fmt: skip


def _lab_section(
    table: pd.DataFrame, headings: Sequence[str], figures_of: Sequence[dict[str, dict[str, bytes]]]
) -> HtmlSection:
    from fulcrum_analysis.report.html import table_html

    body = (
        "<p>Recordings without biopsy events (pivot calibrations, phantom trials, robot tests): "
        "the fixed fulcrum A with its serial standard deviation, the distance of the probe axes "
        "from A (rms and 95th percentile), and the moving fulcrum's sideways travel and span. "
        "They have no per-site tip error and are kept out of the cohort statistics above "
        "(<code>tables/lab_sessions.csv</code>).</p>"
        + table_html(
            table,
            digits=3,
            text_columns=("session", "file", "patient"),
            href="tables/lab_sessions.csv",
        )
    )
    captions = {
        "axes": "probe axes and the fulcrum A",
        "distance": "distance of the probe axis from A over time and its distribution",
        "trajectory": "the moving fulcrum",
    }
    figures = tuple(
        (by_key[key]["png"], f"{heading}: {caption}")
        for heading, by_key in zip(headings, figures_of, strict=True)
        for key, caption in captions.items()
        if key in by_key
    )
    return HtmlSection("Lab recordings (no biopsy events)", "lab", body, figures)


def render_boxplot(
    sites: pd.DataFrame,
    mean_ci_mm: tuple[float, float] | None = None,
    formats: Sequence[str] = DEFAULT_FORMATS,
) -> dict[str, bytes]:
    """Fig. 8 of a cohort's site table (with the cohort mean's interval), ``{format: bytes}``."""
    return _encode(figs.cohort_boxplot_figure(sites, mean_ci_mm=mean_ci_mm), formats)


def render_sensitivity(
    intervals: pd.DataFrame, formats: Sequence[str] = DEFAULT_FORMATS
) -> dict[str, bytes]:
    """The sensitivity figure of :func:`~fulcrum_analysis.report.statistics.interval_table`,
    ``{format: bytes}``."""
    return _encode(figs.sensitivity_figure(intervals, paper_mm=PAPER_MEAN_ERROR_MM), formats)


def _fallback_note(how: dict[str, Any]) -> str:
    """A sentence where some rows' method is not the one asked for (few patients), else ''."""
    others = [m for m in how["methods_used"] if m != how["method"]]
    if not others:
        return ""
    return (
        f" Where a group has fewer than {MIN_STUDENTIZED_PATIENTS} patients its interval is "
        f"the {' or '.join(others)} interval instead (the method column says which)."
        if how["method"] == "studentized"
        else f" Some rows' method is {' or '.join(others)} (the method column says which)."
    )


def _statistics_section(intervals: pd.DataFrame, png: bytes | None) -> HtmlSection:
    from fulcrum_analysis.report.html import table_html

    shown = intervals[
        intervals["group"].isin(["all", "systematic", "targeted", "systematic - targeted"])
    ].copy()
    shown["95 % interval (mm)"] = [
        format_interval(lo, hi, m)
        for lo, hi, m in zip(shown["ci95_low_mm"], shown["ci95_high_mm"], shown["method"],
                             strict=True)
    ]  # fmt: skip
    shown = shown[["definition", "group", "n_patients", "n_cores", "mean_error_mm",
                   "95 % interval (mm)", "method", "note"]]  # fmt: skip
    how = interval_summary(intervals)["interval"]
    resampled = (
        f", {how['n_resamples']} resamples, seed {how['seed']}; its ends carry Monte Carlo "
        "error, so they are shown to 0.1 mm"
        if how["n_resamples"] is not None
        else ""
    )
    body = (
        "<p>The cohort mean |eps| with a 95 % interval that treats patients as the independent "
        f"units (the cores of a patient go together: {_e(how['description'])}{resampled}), "
        "under each definition of the samples A is fitted on: "
        + ", ".join(f"<b>{d.name}</b> ({_e(d.summary)})" for d in DEFINITIONS.values())
        + ". "
        f"{_e(how['coverage'])}{_e(_fallback_note(how))} Per site, see "
        "<code>tables/cohort_intervals.csv</code>.</p>"
        + table_html(
            shown,
            digits=2,
            text_columns=("definition", "group", "method", "note"),
            href="tables/cohort_intervals.csv",
        )
    )
    figures = () if png is None else (
        (png, f"The cohort mean under each definition with its 95 % interval; the dashed "
              f"line is the paper's {PAPER_MEAN_ERROR_MM:g} mm"),
    )  # fmt: skip
    return HtmlSection("Cohort statistics and fulcrum definitions", "statistics", body, figures)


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


def _render_session(
    item: tuple[PatientResult, str], formats: Sequence[str] = DEFAULT_FORMATS
) -> dict[str, dict[str, bytes]] | str:
    """The figures of one session, or one line saying why they could not be drawn."""
    result, label = item
    try:
        return render_patient_figures(result, label, formats)
    except Exception as err:  # one session's figures never stop the report
        return _figure_failure(item, err)


def _figure_failure(item: tuple[PatientResult, str], err: Exception) -> str:
    return f"figures not drawn: {failure_message(item[0].file_name or item[1], err)}"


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
        The figure files to write: ``"png"`` and/or ``"svg"`` (:data:`FIGURE_FORMATS`). Each
        figure is rendered once per format; the HTML embeds the PNG, rendered in any case.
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
        return _write_report(
            outcomes, Path(out_dir), pool=_InlineExecutor() if broken else pool,
            drawn=None, options=opts,
            title=title or _default_title(Path(cohort_dir)),
            command_line=command_line, sections=tuple(sections),
            extra_summary=extra_summary, inputs=paths if copy_inputs else (), formats=formats,
        )  # fmt: skip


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
    """Write the report of patients already analysed (e.g. with :func:`result_from_session`).

    Parameters are those of :func:`report_cohort`; ``outcomes`` are the per-patient records
    (:class:`PatientResult` or :class:`FailedSession`) in the order to report them, and
    ``options`` only describe, in the provenance, how they were analysed. ``progress(done,
    total)`` counts the sessions whose figures are drawn (a failed one has none: it counts at
    once), ``total`` the number of sessions; the cohort's figures and the writing come after.
    """
    out = Path(out_dir)
    formats = check_formats(formats)
    check_output_dir(out, force=force)
    with executor_pool(executor, workers, len(outcomes)) as pool:
        return _write_report(
            outcomes, out, pool=pool, drawn=progress, options=options or PatientOptions(),
            title=title, command_line=command_line, sections=tuple(sections),
            extra_summary=extra_summary, inputs=(), formats=formats,
        )  # fmt: skip


def _write_report(
    outcomes: Sequence[PatientResult | FailedSession],
    out: Path,
    *,
    pool: cf.Executor,
    drawn: ProgressCallback | None,
    options: PatientOptions,
    title: str,
    command_line: str | None,
    sections: tuple[HtmlSection, ...],
    extra_summary: dict[str, Any] | None,
    inputs: Sequence[Path],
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
    by_session = map_ordered(pool, _render_session, labelled, formats, on_done=on_drawn,
                             on_error=_figure_failure)  # fmt: skip
    rendered: list[dict[str, dict[str, bytes]]] = []
    for k, figures_of in enumerate(by_session):
        if isinstance(figures_of, str):  # the session stays in the report, without figures
            if k < len(results):
                results[k] = replace(results[k], notes=(*results[k].notes, figures_of))
            figures_of = {}
        rendered.append(figures_of)
    lab_rendered = rendered[len(results) :]
    rendered = rendered[: len(results)]
    labs_frame = lab_table(labs, [k.name for k in lab_keys]) if labs else None
    boxplot = box_future.result() if box_future is not None else None
    sensitivity = sens_future.result() if sens_future is not None else None
    if intervals is not None:
        png = None if sensitivity is None else sensitivity["png"]
        sections = (*sections, _statistics_section(intervals, png))
    if labs_frame is not None:
        sections = (*sections, _lab_section(labs_frame, [k.heading for k in lab_keys],
                                            lab_rendered))  # fmt: skip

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

    out.parent.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    with staged_directory(out) as tmp:

        def put(rel: str, data: bytes | str) -> None:
            target = tmp / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(data, str):
                target.write_text(data, encoding="utf-8", newline="\n")
            else:
                target.write_bytes(data)
            written.append(rel)
            if rel.endswith(".png") and isinstance(data, bytes):
                png_paths.setdefault(data, rel)

        png_paths: dict[bytes, str] = {}
        names = [k.name for k in keys]  # unique by construction: never two outputs on one path
        site_frames = [sites[sites["session"] == name].reset_index(drop=True) for name in names]
        for fmt in formats:
            if boxplot is not None:
                put(f"figures/cohort-boxplot.{fmt}", boxplot[fmt])
            if sensitivity is not None:
                put(f"figures/sensitivity.{fmt}", sensitivity[fmt])
        for name, r, figures_of in zip(
            names + [k.name for k in lab_keys], results + labs, rendered + lab_rendered,
            strict=True,
        ):  # fmt: skip
            for key, by_format in figures_of.items():
                for fmt in formats:
                    put(f"figures/{name}-{key}.{fmt}", by_format[fmt])
            put(f"patients/{name}.json", json.dumps(r.analysis_json, indent=2) + "\n")
        for rel, record in _result_records(outcomes, key_of, title, options):
            put(rel, record_text(record))
        (tmp / "tables").mkdir()
        for rel, frame in (
            ("tables/sites.csv", sites),
            ("tables/site_summary.csv", by_site),
            ("tables/patients.csv", patients),
            ("tables/cohort_summary.csv", summary),
            *((("tables/cohort_intervals.csv", intervals),) if intervals is not None else ()),
            *((("tables/lab_sessions.csv", labs_frame),) if labs_frame is not None else ()),
        ):
            write_csv(frame, tmp / rel)
            written.append(rel)
        for section in sections:  # e.g. the control study's table1.csv and figures
            for rel, data in section.files:
                put(rel, data)
        doc = summary_document(summary, patients, sites, failed, provenance)
        if stats_doc is not None:
            doc["cohort"].update(stats_doc)
        if labs_frame is not None:
            doc["lab_sessions"] = [
                {k: _num(v) for k, v in row.items()} for row in labs_frame.to_dict("records")
            ]
        if extra_summary:
            doc.update(extra_summary)
        put("summary.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        page = render_html(
            title=title,
            summary=summary,
            patients=patients,
            results=results,
            failed=failed,
            site_frames=site_frames,
            headings=[k.heading for k in keys],
            site_summary=by_site,
            cohort_figures={} if boxplot is None else {"boxplot": boxplot["png"]},
            patient_figures=[{k: v["png"] for k, v in f.items()} for f in rendered],
            provenance=provenance,
            sections=sections,
            session_names=names,
            figure_paths=png_paths,
        )
        put("index.html", page)
        for p in inputs:
            target = tmp / "sessions" / p.name
            target.parent.mkdir(exist_ok=True)
            shutil.copy2(p, target)
            written.append(f"sessions/{p.name}")
        if inputs and (layout := Path(inputs[0]).parent / FOXGLOVE_LAYOUT).is_file():
            shutil.copy2(layout, tmp / "sessions" / FOXGLOVE_LAYOUT)  # with the sessions
            written.append(f"sessions/{FOXGLOVE_LAYOUT}")
    written.append(MANIFEST_NAME)
    return CohortReport(
        out_dir=out,
        index_html=out / "index.html",
        summary=summary,
        patients=patients,
        sites=sites,
        results=tuple(results + labs),
        failed=tuple(failed),
        files=tuple(sorted(written)),
    )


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
