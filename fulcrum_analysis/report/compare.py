"""Two finished reports side by side: their cohort statistics and per-patient means, with the
differences (``fulcrum-analysis compare A B``; evo's ``evo_res`` is the model).

Only what each report wrote is read (its ``summary.json``): no recording is opened. A number one
report has and the other has not (a definition added since, a patient in one cohort only) is
shown with the other side empty, never dropped.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report.cohort import GENERATOR

__all__ = ["ReportComparison", "compare_reports", "read_summary"]


def read_summary(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``summary.json`` of a report written by ``fulcrum-analysis report`` (or ``demo``, or
    the reproduction of ``reports/``).

    Raises
    ------
    InvalidInputError
        ``out_dir`` is not such a report (no ``summary.json``, not JSON, another generator).
    """
    d = Path(out_dir)
    path = d / "summary.json"
    if not d.is_dir():
        raise InvalidInputError("is not a directory: expected a report directory", path=d)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidInputError(
            "holds no summary.json: expected a report written by `fulcrum-analysis report`",
            path=d,
        ) from None
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError included
        raise InvalidInputError(f"does not read as JSON ({err})", path=path) from None
    from fulcrum_analysis.report.reproduce import GENERATOR as REPRODUCED  # reports/

    if not isinstance(doc, dict) or doc.get("generator") not in (GENERATOR, REPRODUCED):
        raise InvalidInputError(
            f"was not written by `{GENERATOR}` (its 'generator' is neither {GENERATOR!r} nor "
            f"{REPRODUCED!r})",
            path=path,
        )
    return doc


def _unit(name: str) -> str:
    if name.startswith("n_"):
        return "count"
    return "mm" if "_mm" in name else ""


def _cohort_numbers(cohort: dict[str, Any]) -> dict[str, float]:
    """The cohort's numbers by name: the scalars of ``summary.json``'s ``cohort``, each
    interval as its two ends (``..._ci95_low``, ``..._ci95_high``), and each fulcrum
    definition's numbers as ``<definition>.<name>``."""
    out: dict[str, float] = {}

    def take(prefix: str, block: dict[str, Any]) -> None:
        for key, value in block.items():
            if isinstance(value, bool):
                continue
            if isinstance(value, (int, float)):
                out[prefix + key] = float(value)
            elif isinstance(value, list) and len(value) == 2 and key.endswith("_ci95"):
                low, high = value
                out[prefix + key + "_low"] = math.nan if low is None else float(low)
                out[prefix + key + "_high"] = math.nan if high is None else float(high)

    take("", cohort)
    for definition, block in (cohort.get("definitions") or {}).items():
        if isinstance(block, dict):
            take(f"{definition}.", block)
    return out


@dataclass(frozen=True)
class ReportComparison:
    """Two reports' numbers side by side.

    Attributes
    ----------
    a, b
        The two report directories.
    cohort
        One row per cohort number: ``metric``, ``unit``, ``a``, ``b``, ``b_minus_a`` (empty
        where either side has none).
    patients
        One row per patient (by patient id, in A's order then B's new ones): ``patient``,
        ``a_mean_error_mm``, ``b_mean_error_mm``, ``b_minus_a_mm``.
    """

    a: Path
    b: Path
    cohort: pd.DataFrame
    patients: pd.DataFrame

    def __repr__(self) -> str:
        """One line: the two reports and how many numbers and patients are compared."""
        return (
            f"ReportComparison(a={os.fspath(self.a)!r}, b={os.fspath(self.b)!r}, "
            f"{len(self.cohort)} cohort numbers, {len(self.patients)} patients)"
        )

    def to_frame(self) -> pd.DataFrame:
        """Both tables as one long table (``table`` is ``cohort`` or ``patient``)."""
        cohort = self.cohort.assign(table="cohort").rename(columns={"metric": "name"})
        patients = self.patients.rename(
            columns={"patient": "name", "a_mean_error_mm": "a", "b_mean_error_mm": "b",
                     "b_minus_a_mm": "b_minus_a"}
        ).assign(table="patient", unit="mm")  # fmt: skip
        frame = pd.concat([cohort, patients], ignore_index=True)
        return frame[["table", "name", "unit", "a", "b", "b_minus_a"]]


def _patient_means(doc: dict[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for p in doc.get("patients") or []:
        if isinstance(p, dict) and "patient" in p:
            key = str(p["patient"])
            if key in out:  # two sessions of one patient: tell them apart by session
                key = f"{key} ({p.get('session', '?')})"
            value = p.get("mean_error_mm")
            out[key] = math.nan if value is None else float(value)
    return out


def compare_reports(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> ReportComparison:
    """Put the cohort statistics and per-patient mean ``|eps|`` of two reports side by side.

    Raises
    ------
    InvalidInputError
        Either directory is not a report (see :func:`read_summary`).
    """
    doc_a, doc_b = read_summary(a), read_summary(b)
    ca, cb = _cohort_numbers(doc_a.get("cohort") or {}), _cohort_numbers(doc_b.get("cohort") or {})
    names = [*ca, *(k for k in cb if k not in ca)]
    nan = math.nan
    cohort = pd.DataFrame(
        {
            "metric": names,
            "unit": [_unit(n.rsplit(".", 1)[-1]) for n in names],
            "a": [ca.get(n, nan) for n in names],
            "b": [cb.get(n, nan) for n in names],
        }
    )
    cohort["b_minus_a"] = cohort["b"] - cohort["a"]
    pa, pb = _patient_means(doc_a), _patient_means(doc_b)
    ids = [*pa, *(k for k in pb if k not in pa)]
    patients = pd.DataFrame(
        {
            "patient": ids,
            "a_mean_error_mm": [pa.get(k, nan) for k in ids],
            "b_mean_error_mm": [pb.get(k, nan) for k in ids],
        }
    )
    patients["b_minus_a_mm"] = patients["b_mean_error_mm"] - patients["a_mean_error_mm"]
    return ReportComparison(Path(a), Path(b), cohort, patients)
