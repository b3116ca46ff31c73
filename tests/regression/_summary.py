"""Per-patient summary of a simulated session: the numbers the regression file pins.

Used by ``tests/regression/`` (the check and the script that regenerates
``tests/regression/default_cohort.json``); test code, so it lives here, not in the package.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.core.moving import diameter_mm
from fulcrum_analysis.session import Session

__all__ = ["cohort_summary", "session_summary"]


def session_summary(session: Session) -> dict[str, Any]:
    """The fixed-fulcrum analysis of a simulated session, with its ground truth.

    Returns
    -------
    dict
        ``patient_id``, ``n_samples``, ``duration_s``, ``n_events``, ``mean_error_mm`` and
        ``max_error_mm`` (``|eps|`` at the biopsy sites, mm), ``fulcrum_mm`` (fitted A, mm),
        ``true_fulcrum_span_mm`` (largest distance between two points of the true fulcrum's
        trajectory, mm; needs ``session.truth["fulcrum"]``), ``true_fulcrum_range_mm`` (per-axis
        min and max of that trajectory, mm), ``definition_mean_error_mm`` (the mean ``|eps|``
        at the sites under each fulcrum definition, None where it cannot be computed),
        ``n_holds`` (locked holds detected) and ``n_events_in_hold``; with the simulator's
        ``truth["locked"]``, ``hold_precision`` and ``hold_recall`` of the detected holds.
    """
    analysis = analyze_session(session)
    out: dict[str, Any] = {
        "patient_id": session.patient_id,
        "n_samples": session.n_samples,
        "duration_s": round(session.duration_s, 6),
        "n_events": len(session.events),
        "mean_error_mm": analysis.mean_error_norm_mm,
        "max_error_mm": analysis.max_error_norm_mm,
        "fulcrum_mm": [float(v) for v in analysis.fit.fulcrum_mm],
        "definition_mean_error_mm": {
            name: d.mean_error_norm_mm for name, d in analysis.definitions.items()
        },
        "n_holds": 0 if analysis.holds is None else analysis.holds.n,
        "n_events_in_hold": sum(s.in_hold for s in analysis.sites),
    }
    locked = session.truth.get("locked")
    if locked is not None and analysis.holds is not None and locked.values.shape[0]:
        at = np.searchsorted(session.stamp_ns, locked.stamp_ns)
        truth_mask, found = locked.values[:, 0] == 1.0, analysis.holds.mask[at]
        hits = int(np.count_nonzero(found & truth_mask))
        out["hold_precision"] = hits / max(int(found.sum()), 1)
        out["hold_recall"] = hits / max(int(truth_mask.sum()), 1)
    truth = session.truth.get("fulcrum")
    if truth is not None:
        values = truth.values
        out["true_fulcrum_span_mm"] = diameter_mm(values)
        out["true_fulcrum_range_mm"] = [
            [float(v) for v in values.min(axis=0)],
            [float(v) for v in values.max(axis=0)],
        ]
    return out


def cohort_summary(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Cohort statistics of per-patient :func:`session_summary` dicts."""
    means = np.array([s["mean_error_mm"] for s in summaries])
    spans = np.array([s.get("true_fulcrum_span_mm", np.nan) for s in summaries])
    out: dict[str, Any] = {
        "n_patients": len(summaries),
        "mean_error_mm": float(means.mean()),
        "patient_mean_error_min_mm": float(means.min()),
        "patient_mean_error_max_mm": float(means.max()),
        "n_true_fulcrum_span_over_20mm": int((spans > 20.0).sum()),
    }
    names = summaries[0].get("definition_mean_error_mm", {}) if summaries else {}
    out["definition_mean_error_mm"] = {}
    for name in names:  # patients have equal numbers of cores: the mean of their means
        v = [s["definition_mean_error_mm"][name] for s in summaries]
        out["definition_mean_error_mm"][name] = (
            float(np.mean(v)) if all(x is not None for x in v) else None
        )
    return out
