"""The figures of a cohort report, rendered to bytes: each session's (Fig. 6, Fig. 7, the moving
fulcrum), the cohort's (Fig. 8, the sensitivity to the fulcrum's definition).

Each function returns ``{format: bytes}`` (PNG always: the HTML embeds it), so that it can run
in a worker process and only the calling process writes files
(:mod:`fulcrum_analysis.report.cohort`).
"""

from __future__ import annotations

import gc
import io
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fulcrum_analysis.core.fulcrum import line_distances_mm
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report import figures as figs
from fulcrum_analysis.report.patient import PatientResult, failure_message
from fulcrum_analysis.report.statistics import PAPER_MEAN_ERROR_MM

__all__ = [
    "DEFAULT_FORMATS",
    "FIGURE_FORMATS",
    "check_formats",
    "line_distances",
    "render_boxplot",
    "render_patient_figures",
    "render_sensitivity",
    "render_session",
]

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
        out["sites"] = _encode(
            figs.site_errors_figure(result.sites, title=f"Tip error at the biopsy sites: {pid}"),
            formats,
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
                line_distances(result),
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


def line_distances(result: PatientResult) -> np.ndarray:
    """Distance of each kept probe axis from the session's A, mm."""
    return line_distances_mm(result.fulcrum_mm, result.lines_wrist_mm, result.lines_axis)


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


def render_session(
    item: tuple[PatientResult, str], formats: Sequence[str] = DEFAULT_FORMATS
) -> dict[str, dict[str, bytes]] | str:
    """The figures of one session, or one line saying why they could not be drawn."""
    result, label = item
    try:
        return render_patient_figures(result, label, formats)
    except Exception as err:  # one session's figures never stop the report
        return figure_failure(item, err)


def figure_failure(item: tuple[PatientResult, str], err: Exception) -> str:
    return f"figures not drawn: {failure_message(item[0].file_name or item[1], err)}"
