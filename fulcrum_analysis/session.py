"""The typed record of one session: what every loader returns and every analysis takes.

All arrays are in the API's units (mm, s); conversions from the file's metres happen in
:mod:`fulcrum_analysis.io`. Arrays are made read-only on construction so that a ``Session`` is
really immutable and can be shared between threads and analyses without copies.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import KW_ONLY, InitVar, dataclass, field
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis._text import summary_html, summary_repr
from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.sites import check_site, site_kind

__all__ = [
    "AXIS_NORM_TOLERANCE",
    "EVENT_GAP_MIN_S",
    "EVENT_GAP_PERIODS",
    "BiopsyEvent",
    "SalvageReport",
    "Session",
    "TruthSeries",
    "patient_id_problem",
    "seal",
]


def patient_id_problem(patient_id: str) -> str | None:
    """What is wrong with a patient id (metadata ``patient_id``), or ``None`` if it is one.

    The one rule for ids, used by ``validate`` (which refuses such an id) and by every loader
    (a session whose id breaks it is named after its file, as one without an id), and the
    ``"pattern": "\\S"`` of ``data_schema/session-metadata.schema.json``: an id is a pseudonym
    with at least one character that is not white space. Empty or blank (``"   "``) ids are not
    ids. Anything else is kept as it is (``CON``, an id with control characters or a
    bidirectional override): what shows an id escapes it
    (:func:`fulcrum_analysis._text.printable`), and what makes a file name of it sanitises it.
    """
    if not patient_id.strip():
        return "metadata patient_id is empty, expected a pseudonym"
    return None


#: How far from 1 the norm of a probe axis may be (numerical noise of a quaternion rotation).
AXIS_NORM_TOLERANCE = 1e-6
#: A biopsy event's nearest pose sample may be at most
#: ``max(EVENT_GAP_PERIODS * median sample period, EVENT_GAP_MIN_S)`` away from the event;
#: farther (an event in a gap of the pose stream, or outside the recorded poses), the pose at
#: the core is unknown and the session is refused rather than given a pose seconds away.
EVENT_GAP_PERIODS = 2.0
#: The floor of that limit, s (so that a high sample rate does not make it uselessly tight).
EVENT_GAP_MIN_S = 0.05


@dataclass(frozen=True)
class BiopsyEvent:
    """One biopsy core, taken at ``stamp_ns`` at ``site``."""

    stamp_ns: int
    site: str

    def __post_init__(self) -> None:
        check_site(self.site)

    @property
    def kind(self) -> str:
        """``"systematic"`` or ``"targeted"``."""
        return site_kind(self.site)


@dataclass(frozen=True, eq=False)
class TruthSeries:
    """A ground-truth stream written by the simulator (e.g. the true fulcrum).

    Attributes
    ----------
    stamp_ns : (m,) int64
        Sample stamps, ns.
    values : (m, k) float64
        Values, in the API's units (points in mm).
    """

    stamp_ns: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp_ns", _frozen(self.stamp_ns, np.int64))
        object.__setattr__(self, "values", _frozen(self.values, np.float64))
        if self.values.ndim != 2 or self.values.shape[0] != self.stamp_ns.shape[0]:
            raise SessionFormatError(
                f"truth series: values of shape {self.values.shape} do not match "
                f"{self.stamp_ns.shape[0]} stamps"
            )

    def __reduce__(self) -> tuple[type[TruthSeries], tuple[np.ndarray, np.ndarray]]:
        # through the constructor, so that the unpickled arrays are read-only again
        return (TruthSeries, (self.stamp_ns, self.values))


@dataclass(frozen=True)
class SalvageReport:
    """What a salvaging read (``read_session(..., salvage=True)``) recovered and lost.

    Attributes
    ----------
    damage : tuple of str
        What was found wrong with the file, in file order (empty: nothing).
    chunks_read : int
        Chunks read whole, CRC-valid.
    chunks_lost : int
        Chunks damaged, cut off, or listed by the summary and never reached.
    chunks_listed : int or None
        Chunks the file's summary lists (None without a usable summary).
    samples : int
        Pose samples recovered.
    samples_listed : int or None
        Pose messages the summary's statistics list (None without them).
    events : int
        Biopsy events recovered.
    events_listed : int or None
        Biopsy event messages the summary lists.
    start_ns, end_ns : int
        Stamps of the first and last pose sample recovered, ns.
    lost_ns : tuple of (int, int)
        Log-time ranges of the lost chunks whose headers (or index) say, ns.
    bytes_skipped : int
        Bytes of the data section no complete record was read from.
    """

    damage: tuple[str, ...]
    chunks_read: int
    chunks_lost: int
    chunks_listed: int | None
    samples: int
    samples_listed: int | None
    events: int
    events_listed: int | None
    start_ns: int
    end_ns: int
    lost_ns: tuple[tuple[int, int], ...] = ()
    bytes_skipped: int = 0

    @property
    def lost_anything(self) -> bool:
        """Whether anything was found wrong or left out."""
        return bool(
            self.damage
            or self.chunks_lost
            or self.bytes_skipped
            or (self.samples_listed is not None and self.samples < self.samples_listed)
            or (self.events_listed is not None and self.events < self.events_listed)
        )

    def summary(self) -> str:
        """One line: what was recovered, what was lost, the first damage found."""

        def of(n: int, listed: int | None) -> str:
            return f"{n:,}" if listed is None or listed == n else f"{n:,} of {listed:,}"

        def n_(k: int, what: str) -> str:
            return f"{k:,} {what}" if k == 1 else f"{k:,} {what}s"

        chunks = of(self.chunks_read, self.chunks_listed or self.chunks_read + self.chunks_lost)
        span = (self.end_ns - self.start_ns) * 1e-9
        text = (
            f"recovered {chunks} chunks, {of(self.samples, self.samples_listed)} pose samples "
            f"(0 to {span:.3f} s), {of(self.events, self.events_listed)} biopsy events"
        )
        if not self.lost_anything:
            return text + "; nothing lost"
        lost = [n_(self.chunks_lost, "chunk")] if self.chunks_lost else []
        if self.samples_listed is not None and self.samples < self.samples_listed:
            lost.append(n_(self.samples_listed - self.samples, "pose sample"))
        if self.events_listed is not None and self.events < self.events_listed:
            lost.append(n_(self.events_listed - self.events, "biopsy event"))
        if self.bytes_skipped:
            lost.append(n_(self.bytes_skipped, "damaged byte"))
        ranges = ", ".join(
            f"{(a - self.start_ns) * 1e-9:.3f} to {(b - self.start_ns) * 1e-9:.3f} s"
            for a, b in self.lost_ns[:3]
        )
        more = f" (+{len(self.lost_ns) - 3} more)" if len(self.lost_ns) > 3 else ""
        when = f" (log time {ranges}{more})" if ranges else ""
        first = f"; first damage: {self.damage[0]}" if self.damage else ""
        return f"{text}; lost {', '.join(lost) or 'nothing read'}{when}{first}"


def _frozen(a: npt.ArrayLike, dtype: type) -> np.ndarray:
    """``a`` as a read-only array of ``dtype``: a copy, unless nothing can write ``a`` (see
    :func:`seal`), as the loaders hand their arrays over."""
    if isinstance(a, np.ndarray) and a.dtype == dtype and _sealed(a):
        return a
    arr: np.ndarray = np.array(a, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr


def seal(a: np.ndarray) -> np.ndarray:
    """Make ``a`` and every array it is a view of read-only; return ``a``.

    A :class:`Session` takes a sealed array as it is instead of copying it: whoever seals an
    array hands it over and keeps no writable reference to its memory.
    """
    arr: object = a
    while isinstance(arr, np.ndarray):
        arr.setflags(write=False)
        arr = arr.base
    return a


def _sealed(a: np.ndarray) -> bool:
    arr: object = a
    while isinstance(arr, np.ndarray):
        if arr.flags.writeable:
            return False
        arr = arr.base
    return arr is None or isinstance(arr, bytes)


@fill_doc
@dataclass(frozen=True, eq=False)
class Session:
    """One patient's procedure (or one lab experiment).

    Every session is checked once, on construction: the shapes, finite values, strictly
    increasing stamps, unit axes (within :data:`AXIS_NORM_TOLERANCE`), events in time order
    and near a pose sample (a :class:`~fulcrum_analysis.errors.SessionFormatError` naming the
    file otherwise); what analyses a session trusts its arrays (the core's ``trusted=True``).
    ``_read_checked=True`` is for the readers' mapping (``build_session`` of
    ``io/_mapping.py``, every loader's), which has refused, with messages naming the topic and
    the message, non-finite poses, stamps out of order, quaternions off unit length and events
    out of order: those checks are not made again (the shapes, the tip's finiteness and the
    events' gaps still are).

    Attributes
    ----------
    stamp_ns : (n,) int64
        Sample stamps (message header stamps), ns, strictly increasing.
    wrist_mm : (n, 3) float64
        Wrist centre W in the robot base frame, mm.
    %(unit_axis)s
    tip_mm : (n, 3) float64
        Measured tip T, mm.
    events : tuple of BiopsyEvent
        Biopsy cores in time order, each with a pose sample within
        ``max(EVENT_GAP_PERIODS * median sample period, EVENT_GAP_MIN_S)`` of its stamp.
    metadata : mapping of str to str
        The ``fulcrum_analysis.session`` metadata record.
    truth : mapping of str to TruthSeries
        Ground truth by topic name (empty unless the loader was asked for it).
    source_path : str or None
        The file the session was read from, if any (used to name it in messages).
    salvage : SalvageReport or None
        What a salvaging read recovered and lost (None: the file was read whole, unsalvaged).
    notes : tuple of str
        What the reader decided about the recording and the user should know, one line each
        (e.g. analysed as a lab recording for want of biopsy events); the command line prints
        each as ``note: ...``.
    """

    stamp_ns: npt.NDArray[np.int64]
    wrist_mm: npt.NDArray[np.float64]
    axis: npt.NDArray[np.float64]
    tip_mm: npt.NDArray[np.float64]
    events: tuple[BiopsyEvent, ...] = ()
    metadata: Mapping[str, str] = field(default_factory=dict)
    truth: Mapping[str, TruthSeries] = field(default_factory=dict)
    source_path: str | None = None
    salvage: SalvageReport | None = None
    notes: tuple[str, ...] = ()
    _: KW_ONLY  # what follows is the readers' (io/_mapping's build_session), never positional
    _read_checked: InitVar[bool] = False

    def __post_init__(self, _read_checked: bool) -> None:
        for name, dtype in (
            ("stamp_ns", np.int64),
            ("wrist_mm", np.float64),
            ("axis", np.float64),
            ("tip_mm", np.float64),
        ):
            object.__setattr__(self, name, _frozen(getattr(self, name), dtype))
        object.__setattr__(self, "events", tuple(self.events))
        object.__setattr__(self, "notes", tuple(self.notes))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        object.__setattr__(self, "truth", MappingProxyType(dict(self.truth)))
        self._check(_read_checked)

    def _fail(self, message: str) -> SessionFormatError:
        return SessionFormatError(message, path=self.source_path)

    def _check(self, read_checked: bool = False) -> None:
        """Every check of the class docstring; ``read_checked``: not those the reader made."""
        n = self.stamp_ns.shape[0]
        if self.stamp_ns.ndim != 1 or n == 0:
            raise self._fail(
                f"a session needs at least one sample, got stamps of shape {self.stamp_ns.shape}"
            )
        for name in ("wrist_mm", "axis", "tip_mm"):
            arr = getattr(self, name)
            if arr.shape != (n, 3):
                raise self._fail(f"{name} has shape {arr.shape}, expected ({n}, 3)")
            if read_checked and name != "tip_mm":  # the reader's tip may be derived: checked
                continue
            with np.errstate(all="ignore"):  # one pass; the (n, 3) mask only if it fails
                if np.isfinite(arr.sum()):
                    continue
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise self._fail(
                    f"{name} is not finite (NaN or Inf) at sample {i} "
                    f"of {n} ({int(bad.sum())} such samples)"
                )
        if not read_checked:
            self._check_order()
        self._check_event_gaps()

    def _check_order(self) -> None:
        """Stamps strictly increasing, unit axes, events in time order."""
        n = self.n_samples
        if n > 1:
            steps = np.diff(self.stamp_ns)
            if (steps <= 0).any():
                i = int(np.flatnonzero(steps <= 0)[0]) + 1
                raise self._fail(f"stamps are not strictly increasing at sample {i}")
        norm_err = np.abs(np.sqrt(np.einsum("ij,ij->i", self.axis, self.axis)) - 1.0)
        if (norm_err > AXIS_NORM_TOLERANCE).any():
            i = int(np.argmax(norm_err))
            raise self._fail(
                f"probe axis is not a unit vector at sample {i} (norm off by {norm_err[i]:.3g})"
            )
        stamps = [e.stamp_ns for e in self.events]
        if stamps != sorted(stamps):
            raise self._fail("biopsy events are not in time order")

    def _check_event_gaps(self) -> None:
        if not self.events:
            return
        period_s = float(np.median(np.diff(self.stamp_ns))) * 1e-9 if self.n_samples > 1 else 0.0
        limit_s = max(EVENT_GAP_PERIODS * period_s, EVENT_GAP_MIN_S)
        ev = np.array([e.stamp_ns for e in self.events], dtype=np.int64)
        gap_s = np.abs(self.stamp_ns[self.event_indices()] - ev).astype(np.float64) * 1e-9
        bad = gap_s > limit_s
        if not bad.any():
            return
        k = int(np.flatnonzero(bad)[0])
        event = self.events[k]
        t = (event.stamp_ns - self.start_ns) * 1e-9
        if event.stamp_ns < self.start_ns or event.stamp_ns > int(self.stamp_ns[-1]):
            where = f"is outside the recorded poses (0 to {self.duration_s:.6g} s)"
        else:
            where = "falls in a gap of the pose stream"
        raise self._fail(
            f"biopsy event {event.site} at t = {t:.6g} s {where}: its nearest pose sample is "
            f"{gap_s[k]:.3g} s away, more than the {limit_s:.3g} s allowed "
            f"(max({EVENT_GAP_PERIODS:g} x median sample period, {EVENT_GAP_MIN_S:g} s)); "
            "the pose at the core is unknown"
        )

    def __reduce__(self) -> tuple[type[Session], tuple[object, ...]]:
        # a mappingproxy cannot be pickled: rebuild from plain dicts, so that a Session can come
        # back from a worker process (or a Dask executor) and is checked and read-only again
        return (
            Session,
            (self.stamp_ns, self.wrist_mm, self.axis, self.tip_mm, self.events,
             dict(self.metadata), dict(self.truth), self.source_path, self.salvage, self.notes),
        )  # fmt: skip

    # -- derived views -------------------------------------------------------------------

    @property
    def n_samples(self) -> int:
        """Number of pose samples."""
        return int(self.stamp_ns.shape[0])

    @property
    def start_ns(self) -> int:
        """Stamp of the first sample, ns: the origin of every ``t_s``."""
        return int(self.stamp_ns[0])

    @property
    def t_s(self) -> npt.NDArray[np.float64]:
        """(n,) sample times, s, from the first sample."""
        return (self.stamp_ns - self.start_ns).astype(np.float64) * 1e-9

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.stamp_ns[-1] - self.stamp_ns[0]) * 1e-9

    @property
    def probe_length_mm(self) -> npt.NDArray[np.float64]:
        """(n,) wrist-to-tip distance ``norm(T - W)``, mm."""
        return np.linalg.norm(self.tip_mm - self.wrist_mm, axis=1)

    @property
    def patient_id(self) -> str:
        """The pseudonym in the metadata, or the file's stem, or ``"unknown"``.

        A metadata ``patient_id`` that is not an id (:func:`patient_id_problem`: empty, blank)
        counts as absent.
        """
        pid = self.metadata.get("patient_id")
        if pid is not None and patient_id_problem(pid) is None:
            return pid
        if self.source_path:
            from pathlib import Path

            return Path(self.source_path).stem
        return "unknown"

    def _summary_rows(self) -> list[tuple[str, object]]:
        return [
            ("patient_id", self.patient_id),
            ("file", self.source_path or "–"),
            ("samples", self.n_samples),
            ("duration_s", f"{self.duration_s:.1f}"),
            ("events", len(self.events)),
            ("source", self.metadata.get("source", "–")),
            ("truth", ", ".join(sorted(self.truth)) or "–"),
        ]

    def __repr__(self) -> str:
        """One line: id, file, samples, duration, events (not the arrays)."""
        return summary_repr("Session", self._summary_rows())

    def _repr_html_(self) -> str:
        """Jupyter: the same as a small table."""
        return summary_html("Session", self._summary_rows())

    @property
    def event_t_s(self) -> npt.NDArray[np.float64]:
        """(k,) event times, s, from the first sample."""
        return np.array(
            [(e.stamp_ns - self.start_ns) * 1e-9 for e in self.events], dtype=np.float64
        )

    def event_indices(self) -> npt.NDArray[np.intp]:
        """(k,) index of the pose sample nearest to each event's stamp."""
        ev = np.array([e.stamp_ns for e in self.events], dtype=np.int64)
        if ev.size == 0:
            return np.zeros(0, dtype=np.intp)
        right = np.clip(np.searchsorted(self.stamp_ns, ev), 1, self.n_samples - 1)
        left = right - 1
        if self.n_samples == 1:
            return np.zeros(ev.size, dtype=np.intp)
        take_left = (ev - self.stamp_ns[left]) <= (self.stamp_ns[right] - ev)
        return np.where(take_left, left, right).astype(np.intp)
