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
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report._outdir import GENERATOR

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

    def number(value: object) -> float:
        if value is None:
            return math.nan  # undetermined: shown empty, never dropped
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"expected a number, got {value!r}")
        return float(value)

    def take(prefix: str, block: dict[str, Any]) -> None:
        for key, value in block.items():
            if key.endswith("_ci95"):
                low, high = (None, None) if value is None else value
                out[prefix + key + "_low"] = number(low)
                out[prefix + key + "_high"] = number(high)
            elif value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)):
                out[prefix + key] = number(value)

    take("", cohort)
    for definition, block in (cohort.get("definitions") or {}).items():
        take(f"{definition}.", block)
    return out


def _how(doc: dict[str, Any]) -> dict[str, str]:
    """What made a report's numbers: the package's version, the fulcrum fit, the moving
    fulcrum's window, the interval's method and confidence."""
    prov, interval = doc.get("provenance") or {}, (doc.get("cohort") or {}).get("interval") or {}
    confidence = interval.get("confidence")
    return {
        "version": str(prov.get("package_version", "?")),
        "estimator": str(prov.get("estimator", "?")),
        "window (s)": str(prov.get("moving-fulcrum window (s)", "?")),
        "interval": f"{interval.get('method', '?')}"
        + ("" if confidence is None else f" {100 * float(confidence):g} %"),
    }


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
        One row per patient (by patient id, in A's order then B's new ones; a patient with
        several sessions in either report by patient and session): ``patient``,
        ``a_mean_error_mm``, ``b_mean_error_mm``, ``b_minus_a_mm``.
    how_a, how_b
        What made each report's numbers (version, fulcrum fit, window, interval method).
    """

    a: Path
    b: Path
    cohort: pd.DataFrame
    patients: pd.DataFrame
    how_a: dict[str, str]
    how_b: dict[str, str]

    def differences(self) -> list[str]:
        """What the two reports were made with that differs (``how_a`` against ``how_b``)."""
        return [k for k in self.how_a if self.how_a[k] != self.how_b.get(k)]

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


def _patient_rows(doc: dict[str, Any]) -> list[tuple[str, str, float]]:
    """(patient, session, mean |eps|) of each analysed session, in the report's order."""
    rows = []
    for p in doc.get("patients") or []:
        if isinstance(p, dict) and "patient" in p:
            value = p.get("mean_error_mm")
            if value is not None and not isinstance(value, (int, float)):
                raise ValueError(f"patient {p['patient']!r}: mean_error_mm is {value!r}")
            rows.append((str(p["patient"]), str(p.get("session", "")),
                         math.nan if value is None else float(value)))  # fmt: skip
    return rows


def _keyed(rows: list[tuple[str, str, float]], shared: set[str]) -> dict[str, float]:
    """The rows by patient; a patient with several sessions in either report (``shared``) by
    patient and session, the same key on both sides."""
    return {(f"{p} ({s})" if p in shared else p): v for p, s, v in rows}


def compare_reports(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> ReportComparison:
    """Put the cohort statistics and per-patient mean ``|eps|`` of two reports side by side.

    Raises
    ------
    InvalidInputError
        Either directory is not a report (see :func:`read_summary`).
    """
    doc_a, doc_b = read_summary(a), read_summary(b)
    ca, ra = _numbers_of(doc_a, Path(a))
    cb, rb = _numbers_of(doc_b, Path(b))
    names = [*ca, *(k for k in cb if k not in ca)]
    nan = math.nan
    cohort = pd.DataFrame(
        {
            "metric": pd.Series(names, dtype=object),
            "unit": [_unit(n.rsplit(".", 1)[-1]) for n in names],
            "a": [ca.get(n, nan) for n in names],
            "b": [cb.get(n, nan) for n in names],
        }
    )
    cohort["b_minus_a"] = cohort["b"] - cohort["a"]
    repeated = {p for rows in (ra, rb) for p, n in Counter(p for p, _, _ in rows).items() if n > 1}
    pa, pb = _keyed(ra, repeated), _keyed(rb, repeated)
    ids = [*pa, *(k for k in pb if k not in pa)]
    patients = pd.DataFrame(
        {
            "patient": ids,
            "a_mean_error_mm": [pa.get(k, nan) for k in ids],
            "b_mean_error_mm": [pb.get(k, nan) for k in ids],
        }
    )
    patients["b_minus_a_mm"] = patients["b_mean_error_mm"] - patients["a_mean_error_mm"]
    return ReportComparison(Path(a), Path(b), cohort, patients, _how(doc_a), _how(doc_b))


def _numbers_of(
    doc: dict[str, Any], out_dir: Path
) -> tuple[dict[str, float], list[tuple[str, str, float]]]:
    """The cohort numbers and the patient rows of one report; a ``summary.json`` whose
    structure is not a report's is one :class:`InvalidInputError` naming it."""
    try:
        return _cohort_numbers(doc.get("cohort") or {}), _patient_rows(doc)
    except (TypeError, ValueError, AttributeError) as err:
        raise InvalidInputError(
            f"is not a report's summary ({err})", path=out_dir / "summary.json"
        ) from None
