"""The report's tables (pandas DataFrames, written as CSV): per site, per patient, cohort summary.

* :func:`site_table`: one row per biopsy core of every session, columns
  :data:`SITE_TABLE_COLUMNS` (patient, session, file, site, kind, t_s, ex_mm, ey_mm, ez_mm,
  error_norm_mm, error_norm_sd_serial_mm: the sd of |eps| that A's serial uncertainty explains,
  Fig. 7's error bars), sessions in cohort order and sites in scheme order within a session.
* :func:`site_summary_table`: one row per site label (``RBL`` ... ``T3``) over the cohort: how
  many cores, mean, median and max |eps|, and the mean of each component, in scheme order.
* :func:`patient_table`: one row per analysed session: the patient, the session, the file, the
  fit (A, its standard deviations for serially correlated residuals and, a lower bound, for
  independent ones,
  conditioning, RMS distance of the axes), the error statistics at the sites, how far the
  fulcrum moved (tracked: sideways, perpendicular to the mean probe axis, and along it; true for
  synthetic sessions).
* :func:`cohort_summary`: the cohort's headline numbers as ``metric, value, unit`` rows, the
  numbers the paper reports (mean tip error over the cohort, how far the fulcrum moved).

Rows are keyed by session (``session``: the session's output name, unique in the report, see
:mod:`fulcrum_analysis.report._sessions`), never by patient id: two sessions of one patient are
two rows with the same ``patient``. All lengths are mm; error statistics are of the norm of
eps = T - T_r at the biopsy sites.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from fulcrum_analysis._atomic import atomic_path
from fulcrum_analysis.core.accuracy import error_norm_statistics
from fulcrum_analysis.report._sessions import SessionKey, session_keys
from fulcrum_analysis.report.patient import SITE_COLUMNS, FailedSession, PatientResult
from fulcrum_analysis.sites import site_sort_key

__all__ = [
    "SITE_TABLE_COLUMNS",
    "SPAN_THRESHOLD_MM",
    "cohort_summary",
    "csv_safe",
    "csv_text",
    "patient_table",
    "sessions_of",
    "site_summary_table",
    "site_table",
    "write_csv",
]

#: The paper's "fulcrum point can move more than 2 cm".
SPAN_THRESHOLD_MM = 20.0

#: The columns of :func:`site_table`: those of a session's sites (:data:`SITE_COLUMNS`) with the
#: session and its file after the patient.
SITE_TABLE_COLUMNS: tuple[str, ...] = (SITE_COLUMNS[0], "session", "file", *SITE_COLUMNS[1:])


def sessions_of(results: Sequence[PatientResult]) -> list[SessionKey]:
    """The key (output name, label) of each analysed session, in order."""
    return session_keys([(r.patient_id, r.file_name) for r in results])


def site_table(results: Sequence[PatientResult]) -> pd.DataFrame:
    """One row per biopsy core of every session (columns :data:`SITE_TABLE_COLUMNS`)."""
    frames = []
    for r, key in zip(results, sessions_of(results), strict=True):
        s = r.sites.copy()
        order = sorted(range(len(s)), key=lambda i: site_sort_key(str(s["site"].iloc[i])))
        s = s.iloc[order]
        frames.append(s.assign(session=key.name, file=r.file_name))
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype=_dtype(c)) for c in SITE_TABLE_COLUMNS})
    return pd.concat(frames, ignore_index=True)[list(SITE_TABLE_COLUMNS)]


def site_summary_table(results: Sequence[PatientResult]) -> pd.DataFrame:
    """One row per site label over the cohort, in scheme order.

    Columns: ``site``, ``kind``, ``n_cores``, ``mean_error_mm``, ``median_error_mm``,
    ``max_error_mm``, ``mean_ex_mm``, ``mean_ey_mm``, ``mean_ez_mm``.
    """
    sites = site_table(results)
    columns = ["site", "kind", "n_cores", "mean_error_mm", "median_error_mm", "max_error_mm",
               "mean_ex_mm", "mean_ey_mm", "mean_ez_mm"]  # fmt: skip
    rows = []
    for label in sorted(set(sites["site"].astype(str)), key=site_sort_key):
        g = sites[sites["site"] == label]
        norm = g["error_norm_mm"].to_numpy(dtype=np.float64)
        rows.append(
            {
                "site": label,
                "kind": str(g["kind"].iloc[0]),
                "n_cores": int(norm.size),
                "mean_error_mm": float(norm.mean()),
                "median_error_mm": float(np.median(norm)),
                "max_error_mm": float(norm.max()),
                "mean_ex_mm": float(g["ex_mm"].mean()),
                "mean_ey_mm": float(g["ey_mm"].mean()),
                "mean_ez_mm": float(g["ez_mm"].mean()),
            }
        )
    return pd.DataFrame(rows, columns=columns)


def _dtype(column: str) -> str:
    return "object" if column in ("patient", "session", "file", "site", "kind") else "float64"


def _stats(values: np.ndarray) -> dict[str, float]:
    """``{"mean_error_mm": ..., "median_error_mm": ..., ...}``: the six statistics of |eps|
    (:func:`~fulcrum_analysis.core.accuracy.error_norm_statistics`) under the tables' names."""
    return {f"{k}_error_mm": v for k, v in error_norm_statistics(values).items()}


def patient_table(results: Sequence[PatientResult]) -> pd.DataFrame:
    """One row per analysed session (a patient with two sessions has two rows).

    Columns: ``patient``, ``session`` (the session's output name, unique), ``file``,
    ``n_samples``, ``duration_s``, ``n_sites``, ``n_targeted``, ``fulcrum_x_mm``,
    ``fulcrum_y_mm``, ``fulcrum_z_mm``, ``fulcrum_sd_serial_x_mm``, ``fulcrum_sd_serial_y_mm``,
    ``fulcrum_sd_serial_z_mm`` (serially correlated residuals, ``FulcrumFit.cov_serial_mm2``:
    the realistic one), ``fulcrum_sd_iid_lower_bound_x_mm``, ``fulcrum_sd_iid_lower_bound_y_mm``,
    ``fulcrum_sd_iid_lower_bound_z_mm`` (independent line noise, docs/models/fulcrum.md: a lower
    bound, on the default cohort about 200 times smaller), ``condition_number``,
    ``axis_rms_mm``, ``mean_error_mm``, ``median_error_mm``, ``max_error_mm``,
    ``rmse_error_mm``, ``sd_error_mm`` (n - 1), ``min_error_mm``, ``mean_error_systematic_mm``,
    ``mean_error_targeted_mm``, ``tracked_lateral_span_mm``, ``tracked_axial_span_mm``,
    ``true_span_mm``, ``true_lateral_span_mm``.

    How far the fulcrum moved is the largest distance between two of its positions. For the
    sliding-window tracker it is taken perpendicular to the session's mean probe axis
    (``tracked_lateral_span_mm``): along the axis (``tracked_axial_span_mm``) a window of a
    probe pivoting by a few degrees determines the fulcrum badly, and that wander, not motion,
    dominates the 3D span. The true fulcrum's (synthetic sessions) is given in 3D and sideways.
    """
    nan = float("nan")
    rows = []
    for r, key in zip(results, sessions_of(results), strict=True):
        norm = r.sites["error_norm_mm"].to_numpy(dtype=np.float64)
        kind = r.sites["kind"].astype(str).to_numpy()
        stats = _stats(norm)
        sd_iid = r.fulcrum_sd_iid_lower_bound_mm
        sd_serial = r.fulcrum_sd_serial_mm
        ev = r.eigenvalues
        rows.append(
            {
                "patient": r.patient_id,
                "session": key.name,
                "file": r.file_name,
                "n_samples": r.n_samples,
                "duration_s": r.duration_s,
                "n_sites": int(norm.size),
                "n_targeted": int((kind == "targeted").sum()),
                "fulcrum_x_mm": float(r.fulcrum_mm[0]),
                "fulcrum_y_mm": float(r.fulcrum_mm[1]),
                "fulcrum_z_mm": float(r.fulcrum_mm[2]),
                "fulcrum_sd_serial_x_mm": float(sd_serial[0]),
                "fulcrum_sd_serial_y_mm": float(sd_serial[1]),
                "fulcrum_sd_serial_z_mm": float(sd_serial[2]),
                "fulcrum_sd_iid_lower_bound_x_mm": float(sd_iid[0]),
                "fulcrum_sd_iid_lower_bound_y_mm": float(sd_iid[1]),
                "fulcrum_sd_iid_lower_bound_z_mm": float(sd_iid[2]),
                "condition_number": float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf"),
                "axis_rms_mm": r.rms_mm,
                **stats,
                "mean_error_systematic_mm": _stats(norm[kind == "systematic"])["mean_error_mm"],
                "mean_error_targeted_mm": _stats(norm[kind == "targeted"])["mean_error_mm"],
                "tracked_lateral_span_mm": r.tracked.lateral_span_mm if r.tracked else nan,
                "tracked_axial_span_mm": r.tracked.axial_span_mm if r.tracked else nan,
                "true_span_mm": r.truth.span_mm if r.truth else nan,
                "true_lateral_span_mm": r.truth.lateral_span_mm if r.truth else nan,
            }
        )
    columns = [
        "patient", "session", "file", "n_samples", "duration_s", "n_sites", "n_targeted",
        "fulcrum_x_mm", "fulcrum_y_mm", "fulcrum_z_mm",
        "fulcrum_sd_serial_x_mm", "fulcrum_sd_serial_y_mm", "fulcrum_sd_serial_z_mm",
        "fulcrum_sd_iid_lower_bound_x_mm", "fulcrum_sd_iid_lower_bound_y_mm",
        "fulcrum_sd_iid_lower_bound_z_mm",
        "condition_number", "axis_rms_mm",
        "mean_error_mm", "median_error_mm", "max_error_mm",
        "rmse_error_mm", "sd_error_mm", "min_error_mm",
        "mean_error_systematic_mm", "mean_error_targeted_mm",
        "tracked_lateral_span_mm", "tracked_axial_span_mm",
        "true_span_mm", "true_lateral_span_mm",
    ]  # fmt: skip
    return pd.DataFrame(rows, columns=columns)


def cohort_summary(
    results: Sequence[PatientResult],
    failed: Sequence[FailedSession] = (),
) -> pd.DataFrame:
    """The cohort's headline numbers as rows ``metric, value, unit``.

    Metrics: ``n_sessions``, ``n_analysed`` (sessions), ``n_patients`` (distinct patient ids
    among the analysed sessions: a patient with two sessions counts once), ``n_failed``,
    ``n_sites``, ``mean_error_mm`` (mean of |eps| over every core of the cohort: the paper's
    7.5 mm), ``median_error_mm``, ``max_error_mm``, ``rmse_error_mm``, ``sd_error_mm``
    (n - 1), ``min_error_mm`` (over every core), ``mean_of_patient_means_mm``,
    ``min_patient_mean_mm``, ``max_patient_mean_mm`` (means per session),
    ``max_tracked_lateral_span_mm``,
    ``n_patients_tracked_lateral_span_over_20mm`` (tracked, sideways: perpendicular to the mean
    probe axis), and for synthetic cohorts ``max_true_span_mm`` and
    ``n_patients_true_span_over_20mm`` (span: how far the fulcrum moved in a session).
    """
    sites = site_table(results)
    norm = sites["error_norm_mm"].to_numpy(dtype=np.float64)
    per_patient = patient_table(results)
    means = per_patient["mean_error_mm"].to_numpy(dtype=np.float64)
    means = means[np.isfinite(means)]
    tracked = per_patient["tracked_lateral_span_mm"].to_numpy(dtype=np.float64)
    true = per_patient["true_span_mm"].to_numpy(dtype=np.float64)
    stats = _stats(norm)

    def _max(a: np.ndarray) -> float:
        a = a[np.isfinite(a)]
        return float(a.max()) if a.size else float("nan")

    rows: list[tuple[str, float, str]] = [
        ("n_sessions", float(len(results) + len(failed)), "count"),
        ("n_analysed", float(len(results)), "count"),
        ("n_patients", float(len({r.patient_id for r in results})), "count"),
        ("n_failed", float(len(failed)), "count"),
        ("n_sites", float(norm.size), "count"),
        ("mean_error_mm", stats["mean_error_mm"], "mm"),
        ("median_error_mm", stats["median_error_mm"], "mm"),
        ("max_error_mm", stats["max_error_mm"], "mm"),
        ("rmse_error_mm", stats["rmse_error_mm"], "mm"),
        ("sd_error_mm", stats["sd_error_mm"], "mm"),
        ("min_error_mm", stats["min_error_mm"], "mm"),
        ("mean_of_patient_means_mm", float(means.mean()) if means.size else float("nan"), "mm"),
        ("min_patient_mean_mm", float(means.min()) if means.size else float("nan"), "mm"),
        ("max_patient_mean_mm", float(means.max()) if means.size else float("nan"), "mm"),
        ("max_tracked_lateral_span_mm", _max(tracked), "mm"),
        (
            "n_patients_tracked_lateral_span_over_20mm",
            float((tracked > SPAN_THRESHOLD_MM).sum()),
            "count",
        ),
    ]
    if np.isfinite(true).any():
        rows += [
            ("max_true_span_mm", _max(true), "mm"),
            ("n_patients_true_span_over_20mm", float((true > SPAN_THRESHOLD_MM).sum()),
             "count"),
        ]  # fmt: skip
    return pd.DataFrame(rows, columns=["metric", "value", "unit"])


#: What a spreadsheet reads as the start of a formula (OWASP, "CSV Injection").
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_NUMBER = re.compile(r"[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?")


def csv_safe(frame: pd.DataFrame, *, verbatim: Sequence[str] = ()) -> pd.DataFrame:
    """``frame`` with every text cell that a spreadsheet would run as a formula neutralised.

    A text cell that begins with ``=``, ``+``, ``-``, ``@``, tab or carriage return gets a single
    quote in front (``=HYPERLINK(...)`` becomes ``'=HYPERLINK(...)``), as OWASP recommends, so
    that Excel, LibreOffice or Google Sheets show it as text instead of evaluating it. Numbers
    stay numbers: numeric columns are untouched, and so is a text cell that is a plain number
    (``-5``, ``+1.5e3``), which a spreadsheet reads as that number and nothing else.
    ``verbatim`` columns hold only the package's own labels, never a file's text (Table 1's
    step directions ``+x``, ``-z``), and are left as they are.
    """
    text = [c for c in _text_columns(frame) if c not in verbatim]
    if not text:
        return frame
    out = frame.copy()
    for c in text:
        out[c] = out[c].map(_csv_cell)
    return out


def _text_columns(frame: pd.DataFrame) -> list[str]:
    return [
        c for c in frame.columns
        if frame[c].dtype == object or pd.api.types.is_string_dtype(frame[c].dtype)
    ]  # fmt: skip


def _csv_cell(value: object) -> object:
    if isinstance(value, str) and value.startswith(_FORMULA_START) and not _NUMBER.fullmatch(value):
        return "'" + value
    return value


def csv_text(
    frame: pd.DataFrame, *, float_format: str | None = "%.10g", verbatim: Sequence[str] = ()
) -> str:
    """``frame`` as CSV text: no index, ``\\n`` line ends, formulas neutralised (:func:`csv_safe`).

    ``float_format`` as for :meth:`pandas.DataFrame.to_csv` (``None``: shortest round trip);
    ``verbatim`` as for :func:`csv_safe`.
    A text cell holding a carriage return, which the writer would leave unquoted under ``\\n``
    row ends and readers take for the end of a row, makes the rows end with ``\\r\\n`` (RFC
    4180), under which the writer quotes it. Every CSV the package writes goes through this
    function (or :func:`write_csv`).
    """
    safe = csv_safe(frame, verbatim=verbatim)
    has_cr = any(
        safe[c].map(lambda v: isinstance(v, str) and "\r" in v).any() for c in _text_columns(safe)
    )
    return safe.to_csv(
        index=False, float_format=float_format, lineterminator="\r\n" if has_cr else "\n"
    )


def write_csv(
    frame: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    float_format: str | None = "%.10g",
    verbatim: Sequence[str] = (),
) -> Path:
    """Write ``frame`` as CSV (:func:`csv_text`, 10 significant digits) to ``path`` atomically."""
    target = Path(path)
    text = csv_text(frame, float_format=float_format, verbatim=verbatim)
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="")
    return target
