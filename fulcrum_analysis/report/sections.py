"""The cohort report's HTML sections drawn from its tables: the cohort statistics under each
fulcrum definition, and the lab recordings (sessions without biopsy events)."""

from __future__ import annotations

from collections.abc import Sequence
from html import escape as _e
from typing import Any

import numpy as np
import pandas as pd

from fulcrum_analysis.core.definitions import DEFINITIONS
from fulcrum_analysis.core.interval import MIN_STUDENTIZED_PATIENTS, format_interval
from fulcrum_analysis.report.cohort_figures import line_distances
from fulcrum_analysis.report.html import HtmlSection, table_html
from fulcrum_analysis.report.patient import PatientResult
from fulcrum_analysis.report.statistics import PAPER_MEAN_ERROR_MM, interval_summary

__all__ = ["LAB_COLUMNS", "lab_section", "lab_table", "statistics_section"]


def lab_table(results: Sequence[PatientResult], names: Sequence[str]) -> pd.DataFrame:
    """One row per lab session: A, its sd, the line residuals, the moving fulcrum's travel."""
    rows = []
    for name, r in zip(names, results, strict=True):
        d = line_distances(r)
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


def lab_section(
    table: pd.DataFrame,
    headings: Sequence[str],
    figures_of: Sequence[dict[str, dict[str, bytes]]],
    notes: Sequence[Sequence[str]] = (),
) -> HtmlSection:
    """The lab sessions' section: their table, each session's ``notes`` (what the reader
    decided, a figure not drawn) under its heading, and their figures."""
    said = "".join(
        f'<li class="note">{_e(heading)}: {_e(note)}</li>'
        for heading, session_notes in zip(headings, notes, strict=False)
        for note in session_notes
    )
    body = (
        "<p>Recordings without biopsy events (pivot calibrations, phantom trials, robot tests): "
        "the fixed fulcrum A with its serial standard deviation, the distance of the probe axes "
        "from A (its rms over every sample of the fit, and its 95th percentile over the axes "
        "drawn in the session's figures, evenly spaced in time), and the moving fulcrum's "
        "sideways travel and span. "
        "They have no per-site tip error and are kept out of the cohort statistics above "
        "(<code>tables/lab_sessions.csv</code>).</p>"
        + table_html(
            table,
            digits=3,
            text_columns=("session", "file", "patient"),
            href="tables/lab_sessions.csv",
        )
        + (f'<ul class="notes">{said}</ul>' if said else "")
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


def statistics_section(intervals: pd.DataFrame, png: bytes | None) -> HtmlSection:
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
