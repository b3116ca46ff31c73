"""Describing and checking MCAP files: what ``fulcrum-analysis info`` and ``validate`` print.

:func:`describe_file` works on any MCAP file (a session or not); :func:`validate_file` checks
a file against the session format of ``data_schema/README.md`` and collects every problem it
finds instead of stopping at the first one where it can.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.errors import CorruptFileError, FulcrumAnalysisError
from fulcrum_analysis.io._format import LoadOptions, is_csv
from fulcrum_analysis.io._mapping import read_streams
from fulcrum_analysis.io._plus import is_plus_file, plus_transforms
from fulcrum_analysis.io.mcap import McapAttachmentInfo, McapSalvage, McapScan
from fulcrum_analysis.io.session_io import (
    FORMAT_VERSION,
    FRAME_ID,
    METADATA_NAME,
    LoadedSession,
    SessionTopics,
    load_session,
    parse_probe_length_m,
    session_of_streams,
)
from fulcrum_analysis.io.sources import McapSource, Ros1Source, Rosbag2Source, Source, open_source
from fulcrum_analysis.session import SalvageReport, patient_id_problem

__all__ = [
    "METADATA_SOURCES",
    "ChannelSummary",
    "FileDescription",
    "ValidationResult",
    "check_metadata",
    "describe_file",
    "validate_file",
]

#: Allowed values of the ``source`` metadata key.
METADATA_SOURCES = ("clinical", "synthetic", "lab")


@dataclass(frozen=True)
class ChannelSummary:
    """One channel of a file.

    Attributes
    ----------
    id : int
        Channel id.
    topic : str
        Topic name.
    schema_name : str
        Message type (empty for a schemaless channel).
    schema_encoding : str
        E.g. ``ros2msg`` (empty for a schemaless channel).
    message_encoding : str
        E.g. ``cdr``.
    message_count : int
        Messages on the channel.
    start_ns, end_ns : int or None
        Log time of the channel's first and last message, ns (None without messages).
    """

    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    message_count: int
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def rate_hz(self) -> float | None:
        """Mean message rate over the channel's own time span (None below two messages)."""
        if self.message_count < 2 or self.start_ns is None or self.end_ns is None:
            return None
        if self.end_ns == self.start_ns:
            return None
        return (self.message_count - 1) / ((self.end_ns - self.start_ns) * 1e-9)


@dataclass(frozen=True)
class FileDescription:
    """What is in an MCAP file.

    Attributes
    ----------
    path : str
        The file.
    size_bytes : int
        File size.
    profile, library : str
        Header fields.
    channels : tuple of ChannelSummary
        By channel id.
    schema_count : int
        Schemas defined.
    message_count : int
        Messages on all channels.
    start_ns, end_ns : int or None
        Log time of the first and last message, ns (None without messages).
    chunk_count : int
        Chunks.
    compressions : mapping of str to int
        Chunks per compression (``none`` for uncompressed).
    metadata : tuple of (str, mapping)
        Metadata records (name, key/value pairs), in file order.
    attachments : tuple of McapAttachmentInfo
        Attachments (name, media type, times, size).
    has_summary : bool
        Whether the file has a summary section.
    salvage : McapSalvage or None
        With ``describe_file(..., salvage=True)``: what was damaged and left out.
    inferred : tuple of str
        Metadata keys a loader infers because the container cannot hold our metadata record
        (bags): the patient id from the file or folder name, the source ``clinical``.
    count_note : str or None
        Where the message counts come from when what the file's own metadata claims (an MCAP
        summary's statistics, a rosbag2 ``metadata.yaml``, a ROS 1 index's chunk infos) differs
        from what was counted, with the claimed numbers; None when they agree.
    """

    path: str
    size_bytes: int
    profile: str
    library: str
    channels: tuple[ChannelSummary, ...]
    schema_count: int
    message_count: int
    start_ns: int | None
    end_ns: int | None
    chunk_count: int
    compressions: Mapping[str, int]
    metadata: tuple[tuple[str, Mapping[str, str]], ...]
    attachments: tuple[McapAttachmentInfo, ...]
    has_summary: bool
    salvage: McapSalvage | None = None
    inferred: tuple[str, ...] = ()
    count_note: str | None = None

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message (log time), s; 0 without messages."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9


def describe_file(path: str | os.PathLike[str], *, salvage: bool = False) -> FileDescription:
    """Describe any MCAP file: header, channels with types and counts, times, metadata.

    Parameters
    ----------
    path : path-like
        The file.
    salvage : bool
        Describe what the complete chunks of a damaged MCAP file hold (``salvage`` of the
        result then says what was wrong and what was left out) instead of refusing it.

    Raises
    ------
    MissingFileError, CorruptFileError
        No such file; not MCAP, truncated or corrupt.
    """
    spath = os.fspath(path)
    if is_plus_file(spath):
        return _describe_plus(spath)
    source = open_source(spath, salvage=salvage)
    if not isinstance(source, McapSource):
        with source:
            return _describe_bag(source)
    with source:
        reader = source.reader
        scan = reader.scan()
        size = reader.size
    channels = []
    for cid in sorted(scan.channels):
        ch = scan.channels[cid]
        schema = scan.schemas.get(ch.schema_id)
        channels.append(
            ChannelSummary(
                id=cid,
                topic=ch.topic,
                schema_name=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                message_encoding=ch.message_encoding,
                message_count=scan.message_counts.get(cid, 0),
                start_ns=scan.channel_times.get(cid, (None, None))[0],
                end_ns=scan.channel_times.get(cid, (None, None))[1],
            )
        )
    return FileDescription(
        path=spath,
        size_bytes=size,
        profile=scan.profile,
        library=scan.library,
        channels=tuple(channels),
        schema_count=len(scan.schemas),
        message_count=scan.message_count,
        start_ns=scan.message_start_time,
        end_ns=scan.message_end_time,
        chunk_count=scan.chunk_count,
        compressions=dict(scan.compressions),
        metadata=tuple((name, dict(values)) for name, values in scan.metadata),
        attachments=tuple(scan.attachments),
        has_summary=scan.has_summary,
        salvage=scan.salvage,
        count_note=None if scan.salvage is not None else _statistics_note(scan),
    )


#: Disagreeing counts named in a count note (the rest are counted).
_NOTE_ITEMS = 4


def _count_note(found_in: str, claimed_in: str, items: list[str]) -> str | None:
    """One line: the counts shown are ``found_in``'s, ``claimed_in``'s ``items`` differ."""
    if not items:
        return None
    more = len(items) - _NOTE_ITEMS
    shown = items[:_NOTE_ITEMS] + ([f"and {more} more"] if more > 0 else [])
    return f"from {found_in}, not {claimed_in}, whose numbers differ: {', '.join(shown)}"


def _statistics_note(scan: McapScan) -> str | None:
    """The summary's Statistics record against what the data section holds (its message
    indexes, or its chunks' records): a forger's or a buggy writer's counts are not printed as
    fact (a CRC-checked summary listing more than the data section holds is refused)."""
    stats = scan.statistics
    if stats is None:
        return None

    def topic(cid: int) -> str:
        ch = scan.channels.get(cid)
        return ch.topic if ch is not None else f"channel {cid}"

    items = []
    listed = stats.channel_message_counts
    if listed:  # an empty map: the statistic is not available (the MCAP specification)
        for cid in sorted(set(listed) | set(scan.message_counts)):
            want, got = listed.get(cid, 0), scan.message_counts.get(cid, 0)
            if want != got:
                items.append(f"{topic(cid)} {want:,} ({got:,} found)")
    if not items and stats.message_count != scan.message_count:
        items.append(f"{stats.message_count:,} messages ({scan.message_count:,} found)")
    if stats.chunk_count != scan.chunk_count:
        items.append(f"{stats.chunk_count:,} chunks ({scan.chunk_count:,} found)")
    return _count_note("the data section", "the summary's statistics", items)


def _describe_plus(path: str) -> FileDescription:
    """A PLUS sequence metafile: each transform of its header as a channel (no image read)."""
    transforms = plus_transforms(path)
    channels = tuple(
        ChannelSummary(
            id=i + 1,
            topic=f"{name}Transform",
            schema_name=f"4x4 transform, mm ({ok:,} of {n:,} frames OK)",
            schema_encoding="",
            message_encoding="",
            message_count=n,
            start_ns=first,
            end_ns=last,
        )
        for i, (name, n, ok, first, last) in enumerate(transforms)
    )
    starts = [c.start_ns for c in channels if c.start_ns is not None]
    ends = [c.end_ns for c in channels if c.end_ns is not None]
    return FileDescription(
        path=path,
        size_bytes=os.path.getsize(path),
        profile="PLUS sequence metafile (header only)",
        library="",
        channels=channels,
        schema_count=0,
        message_count=sum(c.message_count for c in channels),
        start_ns=min(starts) if starts else None,
        end_ns=max(ends) if ends else None,
        chunk_count=0,
        compressions={},
        metadata=(),
        attachments=(),
        has_summary=True,
        inferred=("patient_id", "source"),
    )


def _describe_bag(source: Source) -> FileDescription:
    """A rosbag2 folder or a ROS 1 bag, described from its index (no message is read)."""
    p = Path(source.path)
    files = [f for f in p.iterdir() if f.is_file()] if p.is_dir() else [p]
    topics = source.known_topics() or {}
    note = None
    if isinstance(source, Rosbag2Source):
        # the data files counted, not metadata.yaml believed
        found = source.counted_topics()
        if found is not None:
            listed: dict[str, int] = {}
            for t in topics.values():
                listed[t.topic] = listed.get(t.topic, 0) + (t.count or 0)
            per_topic = Counter(t.topic for t in topics.values())
            one = {name for name, k in per_topic.items() if k == 1}  # a connection each
            note = _count_note(
                "the data files",
                "metadata.yaml",
                [
                    f"{name} {listed.get(name, 0):,} ({found.get(name, 0):,} found)"
                    for name in sorted(set(listed) | set(found))
                    if listed.get(name, 0) != found.get(name, 0)
                ],
            )
            topics = {
                i: replace(t, count=found.get(t.topic, 0)) if t.topic in one else t
                for i, t in topics.items()
            }
    elif isinstance(source, Ros1Source):
        # the index data (an entry per message, which the reading follows) against the counts
        # of the chunk infos
        infos = source.chunk_info_counts()
        note = _count_note(
            "the index data",
            "the index's chunk infos",
            [
                f"{t.topic} {infos.get(i, 0):,} ({t.count or 0:,} found)"
                for i, t in sorted(topics.items())
                if infos.get(i, 0) != (t.count or 0)
            ],
        )
    reader = getattr(source, "reader", None)
    count = sum(t.count or 0 for t in topics.values())
    start = int(reader.start_time) if reader is not None and count else None
    # rosbags' end time is one past the last message's
    end = int(reader.end_time) - 1 if reader is not None and count else None
    # a ROS 1 bag's index has every message's log time: each topic's span, hence its rate
    span = getattr(source, "span_ns", lambda cid: None)
    channels = tuple(
        ChannelSummary(
            id=t.id,
            topic=t.topic,
            schema_name=t.type_name,
            schema_encoding="ros1msg" if t.encoding == "ros1" else "ros2msg",
            message_encoding=t.encoding,
            message_count=t.count or 0,
            start_ns=None if (s := span(t.id)) is None else s[0],
            end_ns=None if s is None else s[1],
        )
        for t in sorted(topics.values(), key=lambda t: t.id)
    )
    return FileDescription(
        path=source.path,
        size_bytes=sum(f.stat().st_size for f in files),
        profile=source.kind,
        library="",
        channels=channels,
        schema_count=len({t.type_name for t in topics.values()}),
        message_count=count,
        start_ns=start,
        end_ns=end,
        chunk_count=0,
        compressions={},
        metadata=(),
        attachments=(),
        has_summary=True,
        inferred=("patient_id", "source"),
        count_note=note,
    )


def check_metadata(metadata: Mapping[str, str] | None) -> list[str]:
    """Problems of a ``fulcrum_analysis.session`` record against its rules.

    The rules are those of ``data_schema/session-metadata.schema.json``: ``format_version``
    "1", a ``patient_id`` with a visible character (:func:`~fulcrum_analysis.session.
    patient_id_problem`), ``source`` one of clinical/synthetic/lab,
    ``probe_length_m`` (if present) a positive number, every value a string.

    Parameters
    ----------
    metadata : mapping of str to str, or None
        The record (None: the file has none).

    Returns
    -------
    list of str
        One message per problem; empty if the record is valid.
    """
    if metadata is None:
        return [f"no {METADATA_NAME} metadata record (format_version, patient_id, source)"]
    problems = []
    for key in ("format_version", "patient_id", "source"):
        if key not in metadata:
            problems.append(f"metadata {METADATA_NAME} has no {key}")
    for key, value in metadata.items():
        if not isinstance(value, str):
            problems.append(f"metadata {key} is {value!r}, expected a string")
    version = metadata.get("format_version")
    if version is not None and version != FORMAT_VERSION:
        problems.append(f"metadata format_version is {version!r}, expected {FORMAT_VERSION!r}")
    pid = metadata.get("patient_id")
    pid_problem = patient_id_problem(pid) if isinstance(pid, str) else None
    if pid_problem is not None:  # the rule the loaders follow: one rule for ids
        problems.append(pid_problem)
    source = metadata.get("source")
    if source is not None and source not in METADATA_SOURCES:
        problems.append(
            f"metadata source is {source!r}, expected one of {', '.join(METADATA_SOURCES)}"
        )
    length = metadata.get("probe_length_m")
    if length is not None:
        if parse_probe_length_m(length) is None:
            problems.append(
                f"metadata probe_length_m is {length!r}, expected a positive number of metres"
            )
    return problems


@dataclass(frozen=True)
class ValidationResult:
    """The outcome of :func:`validate_file`.

    Attributes
    ----------
    path : str
        The file.
    problems : tuple of str
        What is wrong (empty if the file is a valid session).
    frame_id : str or None
        The ``header.frame_id`` of the pose (and tip) messages, if the session could be read.
    inferred : tuple of str
        Metadata keys inferred (a bag has no metadata record).
    salvage : SalvageReport or None
        With ``options.salvage``: what was recovered and lost (the session checked is what
        was recovered; the damage is a note, not a problem).
    reader_notes : tuple of str
        The reader's notes on the session (:attr:`~fulcrum_analysis.session.Session.notes`:
        e.g. read as a lab recording for want of biopsy events).
    """

    path: str
    problems: tuple[str, ...]
    frame_id: str | None = None
    inferred: tuple[str, ...] = ()
    salvage: SalvageReport | None = None
    reader_notes: tuple[str, ...] = ()

    @property
    def notes(self) -> tuple[str, ...]:
        """Remarks that are not problems: a base frame not named ``robot_base``, metadata
        inferred (a bag has no metadata record)."""
        notes = []
        if self.frame_id is not None and self.frame_id != FRAME_ID:
            notes.append(f"frame {self.frame_id!r}, not {FRAME_ID}")
        if self.inferred:
            notes.append(f"inferred: {', '.join(self.inferred)}")
        if self.salvage is not None and self.salvage.lost_anything:
            notes.append(f"salvaged: {self.salvage.summary()}")
        notes.extend(self.reader_notes)
        return tuple(notes)

    @property
    def ok(self) -> bool:
        """True if no problem was found."""
        return not self.problems


@fill_doc
def validate_file(
    path: str | os.PathLike[str],
    *,
    topics: SessionTopics | None = None,
    options: LoadOptions | None = None,
) -> ValidationResult:
    """Check a file against the session format; never raises for bad data.

    Checks the container (magic, footer, every chunk's CRC, the data-section and summary
    CRCs), then loads the session as :func:`~fulcrum_analysis.io.read_session` would (topics,
    types, finite values, unit quaternions, stamp order, tip stamps, site labels, probe length,
    positions in metres, one frame, a pose sample near every biopsy event), then the
    ``fulcrum_analysis.session`` metadata record against its JSON Schema's rules. A base frame
    with another name than ``robot_base`` is allowed: it is a note, not a problem.

    Parameters
    ----------
    path : path-like
        The file.
    %(topics)s
    %(load_options)s

    Returns
    -------
    ValidationResult
    """
    spath = os.fspath(path)
    problems: list[str] = []
    if is_csv(spath) or is_plus_file(spath):  # no container of ours: the session it loads
        return _validate_bag(spath, topics, options)
    options = options or LoadOptions()
    if topics is not None:
        options = replace(options, topics=topics)
    # one pass (issue 23): the walk that reads the session also decompresses and CRC-checks
    # every chunk; only a session that fails to load before that walk completed (a missing or
    # mistyped topic) has its container walked after, to put a damaged container first
    failure: FulcrumAnalysisError | None = None
    loaded: LoadedSession | None = None
    try:
        with open_source(spath, salvage=options.salvage) as source:
            if not isinstance(source, McapSource):
                return _validate_bag(spath, topics, options, source)
            source.check_chunks = True
            try:
                streams = read_streams(source, options)
                loaded = session_of_streams(streams, source, options)[0]
            except CorruptFileError:
                raise
            except FulcrumAnalysisError as err:
                failure = err
            scan = source.scan or source.reader.scan(check_chunks=True)
    except FulcrumAnalysisError as err:
        return ValidationResult(spath, (err.message,))
    except OSError as err:
        return ValidationResult(spath, (err.strerror or str(err),))
    records = [dict(values) for name, values in scan.metadata if name == METADATA_NAME]
    merged: dict[str, str] | None = None
    if records:
        merged = {}
        for r in records:
            merged.update(r)
    if len(records) > 1:
        problems.append(f"{len(records)} {METADATA_NAME} metadata records, expected one")
    frame: str | None = None
    report: SalvageReport | None = None
    reader_notes: tuple[str, ...] = ()
    if loaded is not None:
        session, frame, _ = loaded
        report, reader_notes = session.salvage, session.notes
    if failure is not None:
        problems.append(failure.message)
    problems.extend(check_metadata(merged))
    return ValidationResult(
        spath, tuple(problems), frame, salvage=report, reader_notes=reader_notes
    )


def _validate_bag(
    path: str,
    topics: SessionTopics | None,
    options: LoadOptions | None,
    source: Source | None = None,
) -> ValidationResult:
    """A bag, a CSV or a PLUS file: the session as the loader sees it, with the metadata it
    infers noted (``source``: the bag already open, read from there)."""
    try:
        if source is None:
            session, frame, inferred = load_session(path, topics=topics, options=options)
        else:
            assert options is not None  # validate_file made them
            streams = read_streams(source, options)
            session, frame, inferred = session_of_streams(streams, source, options)[0]
    except FulcrumAnalysisError as err:
        return ValidationResult(path, (err.message,))
    problems = tuple(check_metadata(session.metadata))
    return ValidationResult(path, problems, frame, inferred, reader_notes=session.notes)
