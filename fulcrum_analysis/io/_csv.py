"""A CSV of poses (and one of events) as streams for the mapping: what every loader reads
from a ``.csv`` file.

The columns are specified in ``data_schema/README.md`` ("CSV input"): ``t``; ``wx wy wz`` (the
wrist centre W); ``qx qy qz qw`` (the probe frame's orientation, its ``--probe-axis`` along the
probe) or ``ux uy uz`` (the probe axis itself); optionally ``tx ty tz`` (the measured tip). An
events CSV has ``t`` and ``site``. Cells are parsed by pandas' C reader and checked column by
column with numpy; a bad cell is reported with its line number (the header is line 1).
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass

import numpy as np
import pandas as pd

from fulcrum_analysis.errors import SessionFormatError, UnknownSiteError
from fulcrum_analysis.io import _cdr
from fulcrum_analysis.io._digest import read_hashed
from fulcrum_analysis.io._format import (
    CSV_TIME_UNITS,
    CSV_UNITS,
    METADATA_NAME,
    axis_to_quaternion,
)
from fulcrum_analysis.io._mapping import PointStream, PoseStream, Streams
from fulcrum_analysis.sites import check_site

__all__ = ["CSV_TIME_UNITS", "CSV_UNITS", "CsvFormat", "read_csv_streams"]

_W = ("wx", "wy", "wz")
_Q = ("qx", "qy", "qz", "qw")
_U = ("ux", "uy", "uz")
_T = ("tx", "ty", "tz")


@dataclass(frozen=True)
class CsvFormat:
    """Units of a CSV of poses.

    Attributes
    ----------
    units : {"m", "mm"}
        Unit of the position columns (W and the tip).
    time_unit : {"s", "ms", "ns"}
        Unit of the ``t`` column.
    """

    units: str = "m"
    time_unit: str = "s"


#: Columns of a CSV of poses or of events (data_schema/README.md, CSV input).
_KNOWN = frozenset({"t", *_W, *_Q, *_U, *_T, "site"})
#: A header line longer than this is not a CSV of poses (it is read first, by itself).
_MAX_HEADER_BYTES = 1 << 16
#: Columns besides the known ones a CSV may have (ignored); more is not a CSV of poses.
MAX_UNKNOWN_COLUMNS = 64


def _header(path: str, data: bytes) -> list[str]:
    """The column names of line 1 of the file's bytes ``data``, checked in bounded time and
    memory before pandas sees them (pandas would build a column per name before any check: a
    million names, a gigabyte)."""
    cut = data.find(b"\n", 0, _MAX_HEADER_BYTES + 1)
    raw = data[: cut + 1] if cut >= 0 else data[: _MAX_HEADER_BYTES + 1]
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise SessionFormatError("line 1: is UTF-16 text; save the CSV as UTF-8", path=path)
    if len(raw) > _MAX_HEADER_BYTES:
        raise SessionFormatError(
            f"line 1: the header line is longer than {_MAX_HEADER_BYTES:,} bytes: not a CSV of "
            "poses (see data_schema/README.md, CSV input)",
            path=path,
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise SessionFormatError(
            f"line 1: byte {raw[err.start]:#04x} at offset {err.start} is not UTF-8; save the "
            "CSV as UTF-8",
            path=path,
        ) from None
    names = [c.strip().strip('"').strip() for c in text.rstrip("\r\n").split(",")]
    unknown = [c for c in names if c not in _KNOWN]
    if len(unknown) > MAX_UNKNOWN_COLUMNS:
        raise SessionFormatError(
            f"line 1: {len(names):,} columns, {len(unknown):,} of them unknown "
            f"({', '.join(unknown[:3])}, ...): more than {MAX_UNKNOWN_COLUMNS} unknown columns "
            "is not a CSV of poses (see data_schema/README.md, CSV input)",
            path=path,
        )
    return names


def _table(path: str, data: bytes, required: tuple[str, ...], what: str) -> pd.DataFrame:
    if data:
        _header(path, data)
    try:
        frame = pd.read_csv(
            io.BytesIO(data),
            dtype=str,
            keep_default_na=False,
            skip_blank_lines=False,
            skipinitialspace=True,
        )
    except FileNotFoundError:
        raise
    except pd.errors.EmptyDataError:
        raise SessionFormatError(
            f"is empty: expected a header line ({', '.join(required)}) and one row per {what}",
            path=path,
        ) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        text = str(err).strip().splitlines()[0]
        raise SessionFormatError(f"is not a readable CSV: {text}", path=path) from err
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in required if c not in frame.columns]
    if missing:
        raise SessionFormatError(
            f"line 1: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(columns found: {', '.join(frame.columns)}); see data_schema/README.md, CSV input",
            path=path,
        )
    # trailing blank lines are fine, blank lines inside are not
    blank = (frame[list(required)] == "").all(axis=1).to_numpy()
    last = len(blank) - int(np.argmin(blank[::-1])) if (~blank).any() else 0
    frame = frame.iloc[:last]
    if frame.empty:
        raise SessionFormatError(
            f"holds a header and no data (line 1 only): expected one row per {what}", path=path
        )
    return frame


def _numbers(frame: pd.DataFrame, columns: tuple[str, ...], path: str) -> np.ndarray:
    out = np.empty((len(frame), len(columns)), dtype=np.float64)
    for j, name in enumerate(columns):
        cells = frame[name]
        values = pd.to_numeric(cells, errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SessionFormatError(
                f"line {i + 2}, column {name}: {cells.iloc[i]!r} is not a finite number",
                path=path,
            )
        out[:, j] = values
    return out


def _stamps(frame: pd.DataFrame, path: str, unit: str) -> np.ndarray:
    cells = frame["t"]
    if unit == "ns":  # integers, exactly (a float64 holds 1.7e18 ns to within 256 ns only)
        ok = cells.str.fullmatch(r"[+-]?[0-9]+").to_numpy(dtype=bool)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise SessionFormatError(
                f"line {i + 2}, column t: {cells.iloc[i]!r} is not an integer number of ns",
                path=path,
            )
        digits = cells.str.lstrip("+-").str.lstrip("0").str.len().to_numpy()
        big = np.flatnonzero(digits >= 19)  # 9.2e18 fits in 19 digits, not all of them do
        for i in big.tolist():
            if not -(2**63) <= int(cells.iloc[i]) < 2**63:
                raise SessionFormatError(
                    f"line {i + 2}, column t: {cells.iloc[i]!r} ns is beyond the range of a "
                    "stamp (a signed 64-bit number of ns)",
                    path=path,
                )
        return cells.astype(np.int64).to_numpy()
    t = _numbers(frame, ("t",), path)[:, 0]
    scale = CSV_TIME_UNITS[unit]
    beyond = np.flatnonzero(np.abs(t) >= 2.0**63 / scale)  # no overflow: t may be 1e308
    if beyond.size:  # ns read as s would wrap around (and warn): say which unit fits
        i = int(beyond[0])
        fits = [u for u, f in CSV_TIME_UNITS.items() if f < scale and abs(t[i]) < 2.0**63 / f]
        hint = f"; is t in {fits[0]} (--time-unit {fits[0]})?" if fits else ""
        raise SessionFormatError(
            f"line {i + 2}, column t: {cells.iloc[i]!r} {unit} is beyond the range of a stamp "
            f"(a signed 64-bit number of ns){hint}",
            path=path,
        )
    return np.round(t * scale).astype(np.int64)


#: What a pose log's sample rate and length can be, to catch a ``t`` column read in the wrong
#: ``--time-unit`` (s, ms and ns are 1000 and 10**6 times apart, so a wrong unit moves both far
#: out of it). Real trackers and robots log at 20-60 Hz (optical, electromagnetic) to 1-2 kHz
#: (robot controllers, motion capture), rarely 8 kHz, for minutes to a few hours: none comes
#: near these bounds, ten times or more away. ms read as s make 100-1000 Hz 0.1-1 Hz (below 2 Hz)
#: and two minutes 33 h (beyond 24 h); s read as ms make 100-1000 Hz 100 kHz-1 MHz (above
#: 20 kHz). The rate is that of the median step (a pause does not lower it).
PLAUSIBLE_RATE_HZ = (2.0, 20_000.0)
#: The longest plausible pose log, s (see :data:`PLAUSIBLE_RATE_HZ`).
PLAUSIBLE_DURATION_S = 24 * 3600.0
#: The rate a log most likely has, to choose between units that both make it plausible.
_TYPICAL_RATE_HZ = 100.0


def _span(seconds: float) -> str:
    for unit, size in (("h", 3600.0), ("min", 60.0), ("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if seconds >= size or unit == "us":
            return f"{seconds / size:.3g} {unit}"
    raise AssertionError  # pragma: no cover


def _hz(hz: float) -> str:
    for unit, size in (("MHz", 1e6), ("kHz", 1e3), ("Hz", 1.0)):
        if hz >= size or unit == "Hz":
            return f"{hz / size:.3g} {unit}"
    raise AssertionError  # pragma: no cover


def _plausible(rate_hz: float, duration_s: float) -> bool:
    low, high = PLAUSIBLE_RATE_HZ
    return low <= rate_hz <= high and duration_s <= PLAUSIBLE_DURATION_S


def time_unit_note(stamp: np.ndarray, unit: str, path: str) -> str | None:
    """A note if the rate (median step) and duration ``t`` read in ``unit`` imply are not a
    tracker's or robot's (:data:`PLAUSIBLE_RATE_HZ`, :data:`PLAUSIBLE_DURATION_S`), naming the
    unit that makes them plausible; None for a plausible log or fewer than two rows."""
    if stamp.size < 2:
        return None
    duration_s = float(stamp[-1] - stamp[0]) * 1e-9
    rate_hz = 1e9 / float(np.median(np.diff(stamp)))
    if _plausible(rate_hz, duration_s):
        return None
    here = CSV_TIME_UNITS[unit]
    fits = [
        (abs(np.log(rate_hz * here / size / _TYPICAL_RATE_HZ)), other)
        for other, size in CSV_TIME_UNITS.items()
        if other != unit and _plausible(rate_hz * here / size, duration_s * size / here)
    ]
    likely = (
        f"t is likely in {min(fits)[1]} (--time-unit {min(fits)[1]})"
        if fits
        else "no --time-unit makes it one"
    )
    low, high = PLAUSIBLE_RATE_HZ
    return (
        f"{path}: t read in {unit} (--time-unit {unit}) spans {_span(duration_s)} at "
        f"{_hz(rate_hz)} (median step), not a tracker's or robot's log ({_hz(low)} to "
        f"{_hz(high)}, at most {_span(PLAUSIBLE_DURATION_S)}): {likely}"
    )


def _check_order(stamp: np.ndarray, cells: pd.Series, path: str) -> None:
    bad = np.flatnonzero(np.diff(stamp) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise SessionFormatError(
            f"line {i + 2}: time {cells.iloc[i]} is not after line {i + 1}'s "
            f"{cells.iloc[i - 1]}: rows must be in strictly increasing time order",
            path=path,
        )


def read_csv_streams(
    path: str | os.PathLike[str],
    fmt: CsvFormat,
    *,
    events: str | os.PathLike[str] | None = None,
) -> Streams:
    """The streams of a CSV of poses (and of an events CSV), ready for the mapping.

    Parameters
    ----------
    path : path-like
        The poses CSV.
    fmt : CsvFormat
        Units of its columns.
    events : path-like, optional
        The events CSV (``t`` in the same time unit, ``site``).

    Returns
    -------
    Streams
        A pose stream (quaternions; from ``ux uy uz`` the shortest rotation taking +z to u), a
        tip stream if the tip columns are there, the events; the metadata record absent (the
        patient id is inferred from the file name, the source is ``clinical`` with events and
        ``lab`` without).

    Raises
    ------
    SessionFormatError
        Empty file, header only, missing columns, a cell that is not a number, time not
        strictly increasing, an unknown site: each naming the line.
    """
    spath = os.fspath(path)
    data = read_hashed(spath)  # one read (and the report's digest from it: io/_digest)
    names = set(_header(spath, data)) if data else set()
    orient = _U if set(_U) <= names and not set(_Q) <= names else _Q
    frame = _table(spath, data, ("t", *_W, *orient), "pose")
    del data
    stamp = _stamps(frame, spath, fmt.time_unit)
    _check_order(stamp, frame["t"], spath)
    scale = CSV_UNITS[fmt.units]
    wrist = _numbers(frame, _W, spath) * scale
    rot = _numbers(frame, orient, spath)
    if orient == _U:
        norm = np.linalg.norm(rot, axis=1)
        if (norm < 1e-12).any():
            i = int(np.flatnonzero(norm < 1e-12)[0])
            raise SessionFormatError(
                f"line {i + 2}: the probe axis (ux, uy, uz) is zero", path=spath
            )
        rot = axis_to_quaternion(rot / norm[:, None])
    frame_id = "robot_base"
    streams = Streams(spath, {}, [], has_metadata=False)
    implausible = time_unit_note(stamp, fmt.time_unit, spath)
    if implausible is not None:
        streams.notes.append(implausible)
    streams.pose = PoseStream("poses", stamp, wrist, rot, {frame_id})
    if set(_T) <= set(frame.columns):
        tip = _numbers(frame, _T, spath) * scale
        streams.tip = PointStream("tip", stamp.copy(), tip, {frame_id})
    if events is not None:
        epath = os.fspath(events)
        ev = _table(epath, read_hashed(epath), ("t", "site"), "biopsy core")
        ev_stamp = _stamps(ev, epath, fmt.time_unit)
        sites = [str(s).strip() for s in ev["site"]]
        for i, site in enumerate(sites):
            try:
                check_site(site)
            except UnknownSiteError as err:
                raise UnknownSiteError(f"line {i + 2}: {err.message}", path=epath) from None
        order = np.arange(len(sites), dtype=np.int64)
        streams.events = [(order, _cdr.DecodedEvents(ev_stamp, tuple(sites)))]
    else:
        streams.metadata = [(METADATA_NAME, {"source": "lab"})]  # no cores: not clinical
    return streams
