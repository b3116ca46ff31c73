"""The per-session result records of a report, and reading a finished report back from them.

Beside ``patients/<session>.json`` (the ``analyze --json`` document, unchanged), a report writes
``results/<session>.json`` for each analysed session and ``results/failed-NN.json`` for each
session that could not be analysed: everything :func:`~fulcrum_analysis.report.cohort.write_report`
draws a report from (the :class:`~fulcrum_analysis.report.patient.PatientResult` or
:class:`~fulcrum_analysis.report.patient.FailedSession`), versioned by ``schema_version``
(:data:`RESULTS_SCHEMA_VERSION`; schema ``data_schema/result-record.schema.json``).

A record is kept apart from ``summary.json``, whose numbers are the report's headline: a
record holds the subsampled arrays of the figures (probe axes, fulcrum paths), kilobytes per
session, and one file per session keeps a record readable on its own. The analysis document is
not repeated: ``analysis`` names the ``patients/`` file that holds it.

Numbers are written as JSON numbers with Python's shortest round-trip representation, so that
reading a record back gives the same float64 values bit for bit; JSON has no NaN nor infinity,
which are written as the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``.

:func:`read_results` reads a finished report back into the objects it was drawn from, in the
report's order; :func:`~fulcrum_analysis.report.cohort.redraw_report` writes a new report from
them without reading a recording.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from fulcrum_analysis.core.fulcrum import DEFAULT_FULCRUM_ESTIMATOR
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report._outdir import GENERATOR
from fulcrum_analysis.report.patient import (
    SITE_COLUMNS,
    FailedSession,
    PatientOptions,
    PatientResult,
    Trajectory,
)

__all__ = [
    "RESULTS_DIR",
    "RESULTS_SCHEMA_VERSION",
    "ReadBack",
    "check_recordings",
    "read_report_records",
    "read_results",
    "record_of",
    "record_text",
]

#: The version of the result records' layout (``schema_version``); a reader refuses others.
RESULTS_SCHEMA_VERSION = "1"
#: The folder of a report that holds the result records.
RESULTS_DIR = "results"

_TEXT_COLUMNS = ("patient", "site", "kind")
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}

Outcome = PatientResult | FailedSession


# -- writing ---------------------------------------------------------------------------------


def _num(x: float) -> float | str:
    v = float(x)
    if math.isfinite(v):
        return v
    return "NaN" if math.isnan(v) else ("Infinity" if v > 0 else "-Infinity")


def _array(a: npt.ArrayLike) -> Any:
    """A float array as nested lists of :func:`_num`."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        return _num(float(arr))
    return [_array(x) for x in arr] if arr.ndim > 1 else [_num(x) for x in arr]


def _trajectory_record(tr: Trajectory | None) -> dict[str, Any] | None:
    if tr is None:
        return None
    return {
        "t_s": _array(tr.t_s),
        "fulcrum_mm": _array(tr.fulcrum_mm.reshape(-1, 3)),
        "sd_mm": None if tr.sd_mm is None else _array(tr.sd_mm.reshape(-1, 3)),
        "span_mm": _num(tr.span_mm),
        "lateral_span_mm": _num(tr.lateral_span_mm),
        "axial_span_mm": _num(tr.axial_span_mm),
        "path_mm": None if tr.path_mm is None else _num(tr.path_mm),
        "lateral_path_mm": None if tr.lateral_path_mm is None else _num(tr.lateral_path_mm),
    }


def record_of(
    outcome: Outcome,
    *,
    position: int,
    outcomes: int,
    session: str | None,
    title: str,
    options: PatientOptions,
) -> dict[str, Any]:
    """The result record of one outcome of a report (``data_schema/result-record.schema.json``).

    ``position`` is its place among the report's ``outcomes`` (analysed and failed, in input
    order), ``session`` its output name (``NN-<id>``; ``None`` for a failed session), ``title``
    and ``options`` the report's.
    """
    head: dict[str, Any] = {
        "schema_version": RESULTS_SCHEMA_VERSION,
        "report": {
            "title": title,
            "position": position,
            "outcomes": outcomes,
            "estimator": options.estimator,
            "window_s": options.window_s,
            "kinematic_sd": options.kinematic_sd,
        },
        "ok": outcome.ok,
        "file_name": outcome.file_name,
        "sha256": outcome.sha256,
    }
    if isinstance(outcome, FailedSession):
        return {**head, "error": outcome.error}
    r = outcome
    s = r.sites
    return {
        **head,
        "session": session,
        "analysis": f"patients/{session}.json",
        "patient_id": r.patient_id,
        "source": r.source,
        "n_samples": int(r.n_samples),
        "duration_s": _num(r.duration_s),
        "fulcrum_mm": _array(r.fulcrum_mm),
        "fulcrum_cov_mm2": _array(r.fulcrum_cov_mm2),
        "fulcrum_cov_serial_mm2": (
            None if r.fulcrum_cov_serial_mm2 is None else _array(r.fulcrum_cov_serial_mm2)
        ),
        "eigenvalues": _array(r.eigenvalues),
        "rms_mm": _num(r.rms_mm),
        "sites": {
            c: [str(v) for v in s[c]] if c in _TEXT_COLUMNS else _array(s[c].to_numpy())
            for c in SITE_COLUMNS
        },
        "event_t_s": _array(r.event_t_s),
        "lines": {
            "t_s": _array(r.lines_t_s),
            "wrist_mm": _array(r.lines_wrist_mm.reshape(-1, 3)),
            "axis": _array(r.lines_axis.reshape(-1, 3)),
            "length_mm": _array(r.lines_length_mm),
        },
        "tracked": _trajectory_record(r.tracked),
        "truth": _trajectory_record(r.truth),
        "notes": list(r.notes),
        "budget_row": r.budget_row,
    }


def record_text(record: dict[str, Any]) -> str:
    """A record as the text of its file (strict JSON: no NaN token)."""
    return json.dumps(record, indent=1, allow_nan=False) + "\n"


# -- reading ---------------------------------------------------------------------------------


class _Malformed(Exception):
    """What is wrong with a record (turned into an InvalidInputError naming its file)."""


def _float(x: Any, what: str) -> float:
    if isinstance(x, str) and x in _NONFINITE:
        return _NONFINITE[x]
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise _Malformed(f"{what}: expected a number, got {type(x).__name__}")
    return float(x)


def _floats(x: Any, what: str, shape: tuple[int | None, ...]) -> npt.NDArray[np.float64]:
    """A nested list of numbers as a float64 array of ``shape`` (``None``: any length)."""

    def conv(v: Any, depth: int) -> Any:
        if depth == len(shape):
            return _float(v, what)
        if not isinstance(v, list):
            raise _Malformed(f"{what}: expected an array of {len(shape)} dimension(s)")
        return [conv(e, depth + 1) for e in v]

    out = np.array(conv(x, 0), dtype=np.float64)
    if len(shape) > 1 and out.size == 0:
        out = out.reshape(0, *(n or 0 for n in shape[1:]))
    if out.ndim != len(shape) or any(
        n is not None and m != n for m, n in zip(out.shape, shape, strict=True)
    ):
        want = "x".join("k" if n is None else str(n) for n in shape)
        raise _Malformed(f"{what}: expected shape ({want}), got {out.shape}")
    return out


def _get(doc: dict[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    if key not in doc:
        raise _Malformed(f"no {key!r}")
    v = doc[key]
    if not isinstance(v, kind) or (isinstance(v, bool) and kind is int):
        raise _Malformed(f"{key!r}: unexpected {type(v).__name__}")
    return v


def _trajectory(doc: Any, what: str) -> Trajectory | None:
    if doc is None:
        return None
    if not isinstance(doc, dict):
        raise _Malformed(f"{what}: expected an object or null")
    t = _floats(_get(doc, "t_s", list), f"{what}.t_s", (None,))
    m = t.shape[0]
    sd = doc.get("sd_mm")

    def opt(key: str) -> float | None:
        return None if doc.get(key) is None else _float(doc[key], f"{what}.{key}")

    return Trajectory(
        t_s=t,
        fulcrum_mm=_floats(_get(doc, "fulcrum_mm", list), f"{what}.fulcrum_mm", (m, 3)),
        sd_mm=None if sd is None else _floats(sd, f"{what}.sd_mm", (m, 3)),
        span_mm=_float(doc.get("span_mm"), f"{what}.span_mm"),
        lateral_span_mm=_float(doc.get("lateral_span_mm"), f"{what}.lateral_span_mm"),
        axial_span_mm=_float(doc.get("axial_span_mm"), f"{what}.axial_span_mm"),
        path_mm=opt("path_mm"),
        lateral_path_mm=opt("lateral_path_mm"),
    )


def _sites(doc: Any) -> pd.DataFrame:
    if not isinstance(doc, dict):
        raise _Malformed("'sites': expected an object of columns")
    cols: dict[str, Any] = {}
    for c in SITE_COLUMNS:
        v = _get(doc, c, list)
        if c in _TEXT_COLUMNS:
            if not all(isinstance(e, str) for e in v):
                raise _Malformed(f"sites.{c}: expected strings")
            cols[c] = list(v)
        else:
            cols[c] = _floats(v, f"sites.{c}", (None,))
    if len({len(v) for v in cols.values()}) > 1:
        raise _Malformed("'sites': columns of different lengths")
    return pd.DataFrame(cols, columns=list(SITE_COLUMNS))


def _outcome(doc: Any, analysis_json: dict[str, Any] | None) -> Outcome:
    if not isinstance(doc, dict):
        raise _Malformed("expected a JSON object")
    ok = _get(doc, "ok", bool)
    file_name = _get(doc, "file_name", str)
    sha = _get(doc, "sha256", str)
    if not ok:
        return FailedSession(file_name, sha, _get(doc, "error", str))
    n_lines = len(_get(_get(doc, "lines", dict), "t_s", list))
    lines = doc["lines"]
    serial = doc.get("fulcrum_cov_serial_mm2")
    budget = doc.get("budget_row")
    if budget is not None and not isinstance(budget, dict):
        raise _Malformed("'budget_row': expected an object or null")
    notes = _get(doc, "notes", list)
    if not all(isinstance(n, str) for n in notes):
        raise _Malformed("'notes': expected strings")
    return PatientResult(
        patient_id=_get(doc, "patient_id", str),
        file_name=file_name,
        sha256=sha,
        source=_get(doc, "source", str),
        n_samples=_get(doc, "n_samples", int),
        duration_s=_float(doc.get("duration_s"), "duration_s"),
        fulcrum_mm=_floats(doc.get("fulcrum_mm"), "fulcrum_mm", (3,)),
        fulcrum_cov_mm2=_floats(doc.get("fulcrum_cov_mm2"), "fulcrum_cov_mm2", (3, 3)),
        eigenvalues=_floats(doc.get("eigenvalues"), "eigenvalues", (3,)),
        rms_mm=_float(doc.get("rms_mm"), "rms_mm"),
        sites=_sites(doc.get("sites")),
        lines_wrist_mm=_floats(lines.get("wrist_mm"), "lines.wrist_mm", (n_lines, 3)),
        lines_axis=_floats(lines.get("axis"), "lines.axis", (n_lines, 3)),
        lines_length_mm=_floats(lines.get("length_mm"), "lines.length_mm", (n_lines,)),
        event_t_s=_floats(_get(doc, "event_t_s", list), "event_t_s", (None,)),
        tracked=_trajectory(doc.get("tracked"), "tracked"),
        truth=_trajectory(doc.get("truth"), "truth"),
        notes=tuple(notes),
        analysis_json=dict(analysis_json or {}),
        fulcrum_cov_serial_mm2=(
            None if serial is None else _floats(serial, "fulcrum_cov_serial_mm2", (3, 3))
        ),
        lines_t_s=_floats(lines.get("t_s"), "lines.t_s", (n_lines,)),
        budget_row=budget,
    )


@dataclass(frozen=True)
class ReadBack:
    """A finished report read back from its records.

    Attributes
    ----------
    outcomes
        The analysed and failed sessions, in the report's order.
    records
        The record file of each outcome.
    title
        The report's title.
    options
        The estimator and tracker window the sessions were analysed with (and the
        ``--kinematic-sd`` file named, if any), as the provenance describes them.
    """

    outcomes: tuple[Outcome, ...]
    records: tuple[Path, ...]
    title: str
    options: PatientOptions


def _load_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise InvalidInputError(f"cannot read the file: {err.strerror or err}", path=path) from None
    except UnicodeDecodeError:
        raise InvalidInputError("malformed result record: not UTF-8 text", path=path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InvalidInputError(
            f"malformed result record: not JSON ({err.msg} at line {err.lineno})", path=path
        ) from None


def read_report_records(out_dir: str | os.PathLike[str]) -> ReadBack:
    """Read the records of a finished report (:func:`read_results`, with the report's title and
    options).

    Raises
    ------
    InvalidInputError
        See :func:`read_results`.
    """
    out = Path(out_dir)
    summary = out / "summary.json"
    try:
        doc = json.loads(summary.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        doc = None
    if not isinstance(doc, dict) or doc.get("generator") != GENERATOR:
        raise InvalidInputError(
            "is not a fulcrum-analysis report (no summary.json written by it)", path=out
        )
    folder = out / RESULTS_DIR
    files = sorted(folder.glob("*.json")) if folder.is_dir() else []
    if not files:
        raise InvalidInputError(
            f"holds no result records ({RESULTS_DIR}/*.json): a report written before "
            "they were, or not one; write it again with `fulcrum-analysis report`",
            path=out,
        )
    placed: dict[int, tuple[Outcome, Path, dict[str, Any]]] = {}
    total = None
    for path in files:
        rec = _load_json(path)
        version = rec.get("schema_version") if isinstance(rec, dict) else None
        if version != RESULTS_SCHEMA_VERSION:
            raise InvalidInputError(
                f"result record of schema version {version!r}: this fulcrum-analysis reads "
                f"version {RESULTS_SCHEMA_VERSION!r}; write the report again with "
                "`fulcrum-analysis report`",
                path=path,
            )
        try:
            head = _get(rec, "report", dict)
            position = _get(head, "position", int)
            n = _get(head, "outcomes", int)
            analysis = None
            if rec.get("ok") is True:
                name = _get(rec, "analysis", str)
                target = (out / name).resolve()
                if not target.is_relative_to((out / "patients").resolve()):
                    raise _Malformed(f"'analysis': {name!r} is not under patients/")
                analysis = _load_json(target)
                if not isinstance(analysis, dict):
                    raise _Malformed(f"{name}: expected a JSON object")
            outcome = _outcome(rec, analysis)
        except _Malformed as err:
            raise InvalidInputError(f"malformed result record: {err}", path=path) from None
        if (total is not None and n != total) or position in placed or not 0 <= position < n:
            raise InvalidInputError(
                f"malformed result record: position {position} of {n} does not fit the "
                f"other records of {folder}",
                path=path,
            )
        total = n
        placed[position] = (outcome, path, head)
    if len(placed) != total:
        raise InvalidInputError(
            f"holds {len(placed)} result record(s) of the {total} the report was drawn from",
            path=folder,
        )
    ordered = [placed[k] for k in range(len(placed))]
    provenance = doc.get("provenance")
    inputs = provenance.get("inputs") if isinstance(provenance, dict) else None
    if inputs != [{"file": o.file_name, "sha256": o.sha256} for o, _, _ in ordered]:
        raise InvalidInputError(
            f"the result records of {folder} are not those of its summary.json (its "
            "provenance's inputs name other files or digests): write the report again with "
            "`fulcrum-analysis report`",
            path=out,
        )
    head = ordered[0][2]
    try:
        window = head.get("window_s")
        options = PatientOptions(
            estimator=head.get("estimator", DEFAULT_FULCRUM_ESTIMATOR),
            window_s=None if window is None else _float(window, "report.window_s"),
            kinematic_sd=head.get("kinematic_sd"),
        )
        title = _get(head, "title", str)
    except (_Malformed, InvalidInputError) as err:
        raise InvalidInputError(
            f"malformed result record: report: {getattr(err, 'message', err)}", path=ordered[0][1]
        ) from None
    return ReadBack(
        outcomes=tuple(o for o, _, _ in ordered),
        records=tuple(p for _, p, _ in ordered),
        title=title,
        options=options,
    )


def read_results(out_dir: str | os.PathLike[str]) -> list[Outcome]:
    """The analysed and failed sessions a finished report was drawn from, in its order.

    Reads ``results/*.json`` (and each analysed session's ``patients/<session>.json``) of the
    report ``out_dir``: the same :class:`PatientResult` and :class:`FailedSession` objects, with
    the same numbers, that :func:`~fulcrum_analysis.report.cohort.report_cohort` drew the report
    from; no recording is read. :func:`~fulcrum_analysis.report.cohort.redraw_report` redraws the
    report from them (its title, options and kinematic budget too);
    ``write_report(read_results(out), new)`` draws a report of the same sessions with the
    default title and options.

    Raises
    ------
    InvalidInputError
        If ``out_dir`` is not a report (no ``summary.json`` written by ``report``) or holds no
        result records, if a record is of another ``schema_version`` or malformed (the error
        names the file), if records are missing, or if they are not those its ``summary.json``
        lists (``provenance.inputs``: the files and their SHA-256, in order).
    """
    return list(read_report_records(out_dir).outcomes)


def check_recordings(read_back: ReadBack, paths: Sequence[Path]) -> None:
    """Raise :class:`InvalidInputError` unless ``paths`` are the recordings the report was drawn
    from, each with the SHA-256 its record holds (each file is read once, for its digest)."""
    from fulcrum_analysis.io.session_io import file_sha256

    by_name = {p.name: p for p in paths}
    named = {o.file_name for o in read_back.outcomes}
    for p in paths:
        if p.name not in named:
            raise InvalidInputError(
                "is not among the recordings the report was drawn from: report these "
                "recordings again without --from-results",
                path=p,
            )
    for o, rec in zip(read_back.outcomes, read_back.records, strict=True):
        named_path = by_name.get(o.file_name)
        if named_path is None:
            raise InvalidInputError(
                f"the recording {o.file_name} of {rec} is not among the recordings named",
                path=paths[0].parent if paths else None,
            )
        if file_sha256(named_path) != o.sha256:
            raise InvalidInputError(
                f"SHA-256 differs from the one recorded in {rec}: the recording changed "
                "since the report; report it again without --from-results",
                path=named_path,
            )
