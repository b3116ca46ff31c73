"""Cohort statistics of the report: the mean tip error with a 95 % interval, under every definition.

The cores of a patient are not independent (one anatomy, one fulcrum fit), so every interval
treats *patients* as the independent units (:func:`fulcrum_analysis.cohort_interval`, method
:data:`~fulcrum_analysis.core.interval.DEFAULT_METHOD`: the cluster-robust t interval of the
pooled mean, chosen by its coverage; a resampled method uses seed :data:`BOOTSTRAP_SEED`).
Sessions that carry one patient id are one patient here.

:func:`interval_table` has one row per fulcrum definition
(:data:`~fulcrum_analysis.analysis.FULCRUM_DEFINITIONS`) and group: ``all`` (every core),
``systematic``, ``targeted``, ``systematic - targeted`` (the difference of the two pooled means,
the patients resampled once for both) and each site label. Its ``group == "all"`` rows are the
sensitivity table: how much the cohort mean depends on which samples A is fitted on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from fulcrum_analysis.analysis import CROSS_VARIANTS, FULCRUM_DEFINITIONS
from fulcrum_analysis.core.interval import (
    CONFIDENCE,
    DEFAULT_METHOD,
    INTERVAL_METHODS,
    CohortInterval,
    cohort_interval,
)
from fulcrum_analysis.report.patient import PatientResult
from fulcrum_analysis.sites import site_kind, site_sort_key

__all__ = [
    "BOOTSTRAP_SEED",
    "INTERVAL_COLUMNS",
    "PAPER_MEAN_ERROR_MM",
    "cross_variant_label",
    "cross_variant_summary",
    "definition_errors",
    "interval_summary",
    "interval_table",
]

#: Seed of every resampled cohort interval of the report.
BOOTSTRAP_SEED = 0
#: The paper's cohort mean tip error (§2.3, Fig. 8), mm.
PAPER_MEAN_ERROR_MM = 7.5
#: Columns of :func:`interval_table`.
INTERVAL_COLUMNS: tuple[str, ...] = (
    "definition", "group", "n_patients", "n_cores", "mean_error_mm",
    "ci95_low_mm", "ci95_high_mm", "method", "n_resamples", "note",
)  # fmt: skip
_DIFFERENCE = "systematic - targeted"


def definition_errors(results: Sequence[PatientResult], *, variants: bool = False) -> pd.DataFrame:
    """|eps| of every core under every definition, one row each.

    Columns: ``patient``, ``definition``, ``site``, ``kind``, ``error_norm_mm``. A definition a
    session could not compute contributes no row for that session. ``variants``: the other
    choices of what ``cross`` leaves out (:data:`~fulcrum_analysis.analysis.CROSS_VARIANTS`,
    the analysis JSON's ``cross_variants``) instead of the definitions.
    """
    rows: list[dict[str, Any]] = []
    key = "cross_variants" if variants else "definitions"
    names = tuple(CROSS_VARIANTS) if variants else FULCRUM_DEFINITIONS
    for r in results:
        defs = r.analysis_json.get(key) or {}
        for name in names:
            d = defs.get(name)
            if not d or d.get("reason") is not None:
                continue
            for s in d["sites"]:
                rows.append(
                    {
                        "patient": r.patient_id,
                        "definition": name,
                        "site": s["site"],
                        "kind": site_kind(s["site"]),
                        "error_norm_mm": float(s["error_norm_mm"]),
                    }
                )
    return pd.DataFrame(rows, columns=["patient", "definition", "site", "kind", "error_norm_mm"])


def _per_patient(frame: pd.DataFrame, patients: Sequence[str]) -> list[np.ndarray]:
    groups = {
        str(p): g["error_norm_mm"].to_numpy(dtype=np.float64) for p, g in frame.groupby("patient")
    }
    return [groups.get(p, np.zeros(0)) for p in patients]


def _row(definition: str, group: str, ci: CohortInterval | None, note: str = "") -> dict:
    if ci is None:
        return {
            "definition": definition, "group": group, "n_patients": 0, "n_cores": 0,
            "mean_error_mm": np.nan, "ci95_low_mm": np.nan, "ci95_high_mm": np.nan,
            "method": "", "n_resamples": None, "note": note,
        }  # fmt: skip
    return {
        "definition": definition,
        "group": group,
        "n_patients": ci.n_patients,
        "n_cores": ci.n_cores,
        "mean_error_mm": ci.estimate,
        "ci95_low_mm": np.nan if ci.low is None else ci.low,
        "ci95_high_mm": np.nan if ci.high is None else ci.high,
        "method": ci.method if ci.low is not None else "",
        "n_resamples": ci.n_resamples,
        "note": note if ci.low is not None else (note or "fewer than 2 patients: no interval"),
    }


def interval_table(
    results: Sequence[PatientResult],
    *,
    seed: int = BOOTSTRAP_SEED,
    method: str = DEFAULT_METHOD,
) -> pd.DataFrame:
    """Cohort mean |eps| with its interval over patients, per definition and group.

    Parameters
    ----------
    results
        The analysed sessions.
    seed
        Seed of a resampled method (each row uses it, so rows are reproducible one by one).
    method
        A key of :data:`~fulcrum_analysis.core.interval.INTERVAL_METHODS`.

    Returns
    -------
    DataFrame
        Columns :data:`INTERVAL_COLUMNS`; lengths in mm. For ``systematic - targeted`` the
        mean is the difference of the pooled means. A definition no session could compute has
        one ``all`` row with NaN numbers and a ``note``. ``n_resamples`` is empty for a method
        that does not resample.
    """

    def ci(data: list[np.ndarray], minus: list[np.ndarray] | None = None) -> CohortInterval:
        return cohort_interval(data, CONFIDENCE, method, minus=minus, seed=seed)

    errors = definition_errors(results)
    patients = list(dict.fromkeys(r.patient_id for r in results))
    rows = []
    for name in FULCRUM_DEFINITIONS:
        e = errors[errors["definition"] == name]
        if e.empty:
            rows.append(_row(name, "all", None, "not computed for any session"))
            continue
        n_missing = len(set(patients) - set(e["patient"].astype(str)))
        note = f"{n_missing} patient(s) could not compute it" if n_missing else ""
        rows.append(_row(name, "all", ci(_per_patient(e, patients)), note))
        by_kind = {k: _per_patient(e[e["kind"] == k], patients) for k in ("systematic", "targeted")}
        for kind, data in by_kind.items():
            if any(a.size for a in data):
                rows.append(_row(name, kind, ci(data)))
        if all(any(a.size for a in v) for v in by_kind.values()):
            sys_, tgt = by_kind["systematic"], by_kind["targeted"]
            if any(a.size and b.size for a, b in zip(sys_, tgt, strict=True)):
                rows.append(_row(name, _DIFFERENCE, ci(sys_, tgt)))
        for label in sorted(set(e["site"].astype(str)), key=site_sort_key):
            data = _per_patient(e[e["site"] == label], patients)
            rows.append(_row(name, label, ci(data)))
    table = pd.DataFrame(rows, columns=list(INTERVAL_COLUMNS))
    table["n_resamples"] = table["n_resamples"].astype("Int64")
    return table


def _ci(row: pd.Series) -> list[float] | None:
    lo, hi = float(row["ci95_low_mm"]), float(row["ci95_high_mm"])
    return [lo, hi] if np.isfinite(lo) and np.isfinite(hi) else None


def _method_entry(table: pd.DataFrame, name: str) -> dict[str, Any]:
    """How the intervals of ``table`` were made: asked of ``name``; ``methods_used`` lists what
    the rows' ``method`` column says (a studentized interval of fewer than
    :data:`~fulcrum_analysis.core.interval.MIN_STUDENTIZED_PATIENTS` patients is a t interval)."""
    method = INTERVAL_METHODS[name]
    resamples = [int(n) for n in table["n_resamples"].dropna()]
    return {
        "method": name,
        "methods_used": sorted({str(m) for m in table["method"] if m}),
        "description": method.description,
        "clusters": "patients (every core of a patient counts with it)",
        "statistic": "pooled mean |eps| over the cores",
        "confidence": CONFIDENCE,
        "n_resamples": max(resamples) if resamples else None,
        "seed": BOOTSTRAP_SEED if resamples else None,
        "decimals": method.decimals,
        "coverage": method.coverage,
    }


def interval_summary(
    table: pd.DataFrame, primary: str = "all", method: str = DEFAULT_METHOD
) -> dict[str, Any]:
    """The ``summary.json`` entries of :func:`interval_table` (merged into ``cohort``).

    Returns
    -------
    dict
        ``mean_error_mm_ci95`` (the primary definition's ``[lo, hi]``),
        ``systematic_minus_targeted_mm`` and its ``_ci95``, ``interval`` (how the intervals
        were made, with ``method`` the one :func:`interval_table` was asked for: its name,
        description and measured coverage, the methods the rows name, confidence, and the
        resamples and seed where a row was resampled, else null) and ``definitions``: per
        definition its ``mean_error_mm``,
        ``mean_error_mm_ci95``, ``n_patients``, ``n_cores``, systematic / targeted means
        with intervals, and ``note``.
    """

    def pick(definition: str, group: str) -> pd.Series | None:
        hit = table[(table["definition"] == definition) & (table["group"] == group)]
        return None if hit.empty else hit.iloc[0]

    definitions: dict[str, Any] = {}
    for name in FULCRUM_DEFINITIONS:
        row = pick(name, "all")
        if row is None:
            continue
        mean = float(row["mean_error_mm"])
        entry: dict[str, Any] = {
            "mean_error_mm": mean if np.isfinite(mean) else None,
            "mean_error_mm_ci95": _ci(row),
            "n_patients": int(row["n_patients"]),
            "n_cores": int(row["n_cores"]),
        }
        for group, key in (("systematic", "systematic"), ("targeted", "targeted"),
                           (_DIFFERENCE, "systematic_minus_targeted")):  # fmt: skip
            g = pick(name, group)
            if g is not None:
                entry[f"{key}_mm"] = float(g["mean_error_mm"])
                entry[f"{key}_mm_ci95"] = _ci(g)
        entry["note"] = str(row["note"])
        definitions[name] = entry
    primary_row = pick(primary, "all")
    diff = pick(primary, _DIFFERENCE)
    return {
        "mean_error_mm_ci95": None if primary_row is None else _ci(primary_row),
        "systematic_minus_targeted_mm": None if diff is None else float(diff["mean_error_mm"]),
        "systematic_minus_targeted_mm_ci95": None if diff is None else _ci(diff),
        "interval": _method_entry(table, method),
        "definitions": definitions,
    }


def cross_variant_label(name: str) -> str:
    """How a :data:`~fulcrum_analysis.analysis.CROSS_VARIANTS` name is shown: ``cross, window
    only ±30 s`` (the window's half-width; the core's hold is not left out)."""
    half_s, whole_hold = CROSS_VARIANTS[name]
    return f"cross, {'hold and ' if whole_hold else 'window only '}±{half_s:g} s"


def cross_variant_summary(
    results: Sequence[PatientResult], *, seed: int = BOOTSTRAP_SEED, method: str = DEFAULT_METHOD
) -> dict[str, dict[str, Any]]:
    """The cohort mean |eps| under each other choice of what ``cross`` leaves out.

    The sensitivity table's rows below ``cross``: per name of
    :data:`~fulcrum_analysis.analysis.CROSS_VARIANTS`, its ``label``
    (:func:`cross_variant_label`), ``mean_error_mm`` (the pooled mean over the cores of the
    sessions' ``cross_variants``, ``None`` if no session computed it), ``mean_error_mm_ci95``
    (the interval of :func:`interval_table`, ``method`` over patients), ``n_patients`` and
    ``n_cores``.
    """
    errors = definition_errors(results, variants=True)
    patients = list(dict.fromkeys(r.patient_id for r in results))
    out: dict[str, dict[str, Any]] = {}
    for name in CROSS_VARIANTS:
        e = errors[errors["definition"] == name]
        data = _per_patient(e, patients)
        ci = cohort_interval(data, CONFIDENCE, method, seed=seed) if len(e) else None
        row = _row(name, "all", ci)
        mean = float(row["mean_error_mm"])
        out[name] = {
            "label": cross_variant_label(name),
            "mean_error_mm": mean if np.isfinite(mean) else None,
            "mean_error_mm_ci95": _ci(pd.Series(row)),
            "n_patients": int(row["n_patients"]),
            "n_cores": int(row["n_cores"]),
        }
    return out
