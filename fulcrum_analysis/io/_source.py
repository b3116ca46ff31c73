"""Step 1 of reading, the **source**: which container a recording is, and its raw payloads.

A source knows its topics (name, message type, serialisation, count) and hands the payloads of
the topics the caller wants to a sink as :class:`RawBatch` objects: ``(k, P)`` byte arrays of
equal-length payloads with their place among the topic's messages and their log times. It
decodes nothing (that is the codec's step, :data:`fulcrum_analysis.io._cdr.CODECS`) and checks
nothing but the container (the mapping's step, :mod:`fulcrum_analysis.io._mapping`).

Containers: our MCAP reader (:mod:`fulcrum_analysis.io.mcap`, any ROS 2 MCAP file); rosbag2
folders (``metadata.yaml`` with sqlite3 or mcap storage) and ROS 1 ``.bag`` files through the raw
readers of ``rosbags`` (bytes per message; the only per-message Python work is collecting them).
"""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import CorruptFileError, FulcrumAnalysisError, MissingFileError
from fulcrum_analysis.io._digest import hashing_file_for
from fulcrum_analysis.io._ros1 import check_md5sums, inflate, walk_chunks
from fulcrum_analysis.io._rosbag2 import (
    check_inflated_size,
    check_type_hashes,
    checked_count,
    inflation_budget,
    stored_definitions,
)
from fulcrum_analysis.io.mcap import (
    McapChannel,
    McapReader,
    McapSalvage,
    McapScan,
    McapSchema,
    MessageBatch,
    rows_at,
)

__all__ = [
    "RawBatch",
    "Source",
    "SourceScan",
    "Topic",
    "is_recording",
    "open_source",
]

ProgressCallback = Callable[[int, int], None]
#: Payloads of a rosbags source are handed on in batches of at most this many messages per
#: topic (peak memory: the bytes objects of one batch).
_BATCH = 1 << 16


@dataclass(frozen=True)
class Topic:
    """One topic (an MCAP channel, a rosbag connection).

    Attributes
    ----------
    id : int
        Channel or connection id.
    topic : str
        Topic name.
    type_name : str
        Message type as recorded (``pkg/msg/Type`` or ROS 1 ``pkg/Type``); empty if none.
    encoding : str
        Serialisation of the payloads: ``cdr``, ``ros1``, or whatever the file says.
    count : int or None
        Messages on the topic, if the container says before reading.
    metadata : mapping of str to str
        Channel metadata (MCAP).
    """

    id: int
    topic: str
    type_name: str
    encoding: str
    count: int | None = None
    metadata: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class RawBatch:
    """Payloads of one topic with one length.

    Attributes
    ----------
    topic_id : int
        The :attr:`Topic.id`.
    index : (k,) int64
        Position of each message among the topic's messages, in file order.
    log_time : (k,) int64
        Log (receive) times, ns.
    data : (k, P) uint8
        Payloads.
    """

    topic_id: int
    index: npt.NDArray[np.int64]
    log_time: npt.NDArray[np.int64]
    data: npt.NDArray[np.uint8]


@dataclass
class SourceScan:
    """What reading a source found besides the payloads.

    Attributes
    ----------
    topics : dict of int to Topic
        Every topic of the recording.
    metadata : list of (str, dict)
        Metadata records (MCAP), in file order.
    has_metadata : bool
        Whether the container can hold our metadata record at all (MCAP: yes; bags: no).
    """

    topics: dict[int, Topic]
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    has_metadata: bool = True


WantedFn = Callable[[Topic], bool]
SinkFn = Callable[[RawBatch], None]


class Source:
    """A recording opened for reading (a context manager)."""

    #: What the container is, for ``info``: ``mcap``, ``rosbag2 (sqlite3)``, ...
    kind = ""

    def __init__(self, path: str) -> None:
        self.path = path

    def __enter__(self) -> Source:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the file."""

    def known_topics(self) -> dict[int, Topic] | None:
        """The topics, if known before reading (a summary or an index); None otherwise."""
        return None

    def read(
        self, wanted: WantedFn, sink: SinkFn, *, progress: ProgressCallback | None = None
    ) -> SourceScan:
        """Hand the payloads of every topic ``wanted`` says yes to to ``sink``, in file order.

        Parameters
        ----------
        wanted
            Called once per topic, before any of its payloads.
        sink
            Called with the :class:`RawBatch` objects of the wanted topics.
        progress
            Called with (work done, work in total) in the source's own unit.
        """
        raise NotImplementedError


# -- MCAP: our own reader -----------------------------------------------------------------------


class McapSource(Source):
    """An MCAP file (ours, rosbag2's, ``mcap_ros2``'s, ...), read by :class:`McapReader`."""

    kind = "mcap"

    def __init__(self, path: str, *, salvage: bool = False) -> None:
        super().__init__(path)
        self.reader = McapReader(path, salvage=salvage)
        self.salvage: McapSalvage | None = None  # what a salvaging read found, once read
        #: decompress and CRC-check every chunk as :meth:`read` walks the file (``validate``:
        #: the container checked in the pass that reads the session)
        self.check_chunks = False
        self.scan: McapScan | None = None  # the walk of :meth:`read`, once it completed

    def close(self) -> None:
        self.reader.close()

    def _topic(
        self, ch: McapChannel, schema: McapSchema | None, counts: Mapping[int, int]
    ) -> Topic:
        return Topic(
            ch.id,
            ch.topic,
            schema.name if schema is not None else "",
            ch.message_encoding if schema is not None else "",
            self.reader.message_count_hint(ch.id),  # a forged 2**40 is no hint
            ch.metadata,
        )

    def known_topics(self) -> dict[int, Topic] | None:
        if not self.reader.channels:
            return None
        stats = self.reader.statistics
        counts = dict(stats.channel_message_counts) if stats is not None else {}
        return {
            cid: self._topic(ch, self.reader.schemas.get(ch.schema_id), counts)
            for cid, ch in self.reader.channels.items()
        }

    def read(
        self, wanted: WantedFn, sink: SinkFn, *, progress: ProgressCallback | None = None
    ) -> SourceScan:
        stats = self.reader.statistics
        counts = dict(stats.channel_message_counts) if stats is not None else {}

        def want(ch: McapChannel, schema: McapSchema | None) -> bool:
            return wanted(self._topic(ch, schema, counts))

        def put(b: MessageBatch) -> None:
            sink(RawBatch(b.channel_id, b.index, b.log_time.astype(np.int64), b.data))

        scan = self.reader.scan(want, put, check_chunks=self.check_chunks, progress=progress)
        self.scan = scan
        self.salvage = scan.salvage
        topics = {
            cid: self._topic(ch, scan.schemas.get(ch.schema_id), counts)
            for cid, ch in scan.channels.items()
        }
        return SourceScan(topics, list(scan.metadata))


# -- rosbags: rosbag2 folders and ROS 1 bags ---------------------------------------------------


@contextmanager
def _rosbags_errors(path: str, what: str) -> Iterator[None]:
    """Errors of rosbags (and of sqlite, yaml, lz4, zstd under it) as one-line errors."""
    try:
        yield
    except FulcrumAnalysisError:
        raise
    except FileNotFoundError as err:
        raise MissingFileError("does not exist", path=path) from err
    except Exception as err:  # rosbags' own errors and whatever its storage layers let through
        lines = str(err).strip().splitlines()
        text = lines[0] if lines else type(err).__name__
        raise CorruptFileError(f"not a readable {what}: {text}", path=path) from err


class _RosbagsSource(Source):
    """Shared reading of the rosbags readers: bytes per message, gathered into batches."""

    what = ""

    def __init__(self, path: str) -> None:
        super().__init__(path)
        with _rosbags_errors(path, self.what):
            self.reader = self._open(Path(path))
            self.reader.open()

    def _open(self, path: Path) -> Any:
        raise NotImplementedError

    def _encoding(self, conn: Any) -> str:
        raise NotImplementedError

    def close(self) -> None:
        with _rosbags_errors(self.path, self.what):
            self.reader.close()

    def known_topics(self) -> dict[int, Topic]:
        return {
            c.id: Topic(c.id, c.topic, c.msgtype, self._encoding(c), int(c.msgcount))
            for c in self.reader.connections
        }

    def read(
        self, wanted: WantedFn, sink: SinkFn, *, progress: ProgressCallback | None = None
    ) -> SourceScan:
        topics = self.known_topics()
        conns = [c for c in self.reader.connections if wanted(topics[c.id])]
        total = sum(topics[c.id].count or 0 for c in conns)
        bulk = False
        if conns:
            with _rosbags_errors(self.path, self.what):
                bulk = self._bulk(conns, sink)
        if conns and not bulk:
            pending: dict[int, tuple[list[bytes], list[int]]] = {c.id: ([], []) for c in conns}
            done = dict.fromkeys(pending, 0)
            seen = 0
            with _rosbags_errors(self.path, self.what):
                for conn, log_time, raw in self.reader.messages(connections=conns):
                    data, times = pending[conn.id]
                    data.append(raw)
                    times.append(log_time)
                    if len(data) >= _BATCH:
                        done[conn.id] = _flush(conn.id, data, times, done[conn.id], sink)
                        seen += _BATCH
                        if progress is not None:
                            progress(seen, total)
            for cid, (data, times) in pending.items():
                done[cid] = _flush(cid, data, times, done[cid], sink)
        if progress is not None:
            progress(total, total)
        return SourceScan(topics, [], has_metadata=False)

    def _bulk(self, conns: list[Any], sink: SinkFn) -> bool:
        """Read the payloads of ``conns`` without rosbags' per-message iteration, if this
        container allows it (False: use :meth:`read`'s generic path)."""
        return False


def _flush(
    cid: int, data: Sequence[bytes], times: Sequence[int] | np.ndarray, start: int, sink: SinkFn
) -> int:
    """Hand ``data`` on as batches of equal length; empty the lists; the next message index."""
    n = len(data)
    if not n:
        return start
    lengths = np.fromiter(map(len, data), dtype=np.int64, count=n)
    log = np.array(times, dtype=np.int64)
    index = np.arange(start, start + n, dtype=np.int64)
    for size in np.unique(lengths).tolist():
        if lengths[0] == size and (lengths == size).all():
            rows = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(n, size)
            sink(RawBatch(cid, index, log, rows))
            break
        sel = np.flatnonzero(lengths == size)
        joined = b"".join([data[i] for i in sel.tolist()])
        rows = np.frombuffer(joined, dtype=np.uint8).reshape(sel.size, size)
        sink(RawBatch(cid, index[sel], log[sel], rows))
    if isinstance(data, list) and isinstance(times, list):
        data.clear()
        times.clear()
    return start + n


class Rosbag2Source(_RosbagsSource):
    """A rosbag2 folder (``metadata.yaml``; sqlite3 or mcap storage)."""

    what = "rosbag2 folder"

    def __init__(self, path: str) -> None:
        super().__init__(path)
        try:
            with _rosbags_errors(path, self.what):
                for storage in getattr(self.reader.storage, "storages", None) or []:
                    if getattr(storage, "dbconn", None) is not None:
                        _check_rows(storage.dbconn, Path(storage.path))
                if self.compression == "message":  # each message measured before inflated
                    self._measure_messages()
        except BaseException:
            self.close()
            raise

    def _open(self, path: Path) -> Any:
        storage = _storage_of(path / "metadata.yaml")
        self.kind = f"rosbag2 ({storage})" if storage else "rosbag2"
        meta = _metadata_of(path / "metadata.yaml")
        names = meta.get("relative_file_paths") or []
        self.data_files = [path / Path(str(n)).name for n in names if isinstance(n, str)]
        mode = str(meta.get("compression_mode") or "").lower()
        self.compression = mode if mode in ("file", "message") else ""
        self.budget = inflation_budget(self.data_files, bool(self.compression))
        if self.compression == "file":  # rosbags inflates each file whole when it opens
            left = self.budget
            for file in self.data_files:
                if file.is_file():
                    with file.open("rb") as f:
                        left -= check_inflated_size(f, left, file, "the compressed data file")
        return _rosbag2_reader(path)

    def _measure_messages(self) -> None:
        left = self.budget
        for storage in self.reader.storage.storages:
            file = Path(storage.path)
            db = getattr(storage, "dbconn", None)
            if db is not None:
                rows = db.execute("SELECT id, data FROM messages")
            else:
                rows = ((n, raw) for n, (_, _, raw) in enumerate(storage.messages([])))
            for n, raw in rows:
                left -= check_inflated_size(raw, left, file, f"message {n}")

    def _encoding(self, conn: Any) -> str:
        return str(getattr(conn.ext, "serialization_format", "cdr"))

    def known_topics(self) -> dict[int, Topic]:
        meta = Path(self.path) / "metadata.yaml"
        return {
            c.id: Topic(
                c.id, c.topic, c.msgtype, self._encoding(c),
                checked_count(c.msgcount, c.topic, meta, self.budget),
            )
            for c in self.reader.connections
        }  # fmt: skip

    def counted_topics(self) -> dict[str, int] | None:
        """Messages per topic the data files hold, counted (not ``metadata.yaml``'s counts):
        the rows of each sqlite3 file's ``messages`` table, an mcap file's message indexes or
        records; None if a storage is of another kind."""
        from rosbags.rosbag2.storage_mcap import McapReader as RosbagsMcap

        counts: dict[str, int] = {}
        for storage in getattr(self.reader.storage, "storages", None) or []:
            db = getattr(storage, "dbconn", None)
            if db is not None:
                rows = list(
                    db.execute(
                        "SELECT topics.name, count(*) FROM messages JOIN topics "
                        "ON messages.topic_id = topics.id GROUP BY topics.name"
                    )
                )
            elif isinstance(storage, RosbagsMcap):
                with McapReader(str(storage.path)) as reader:
                    scan = reader.scan()
                rows = [(scan.channels[c].topic, n) for c, n in scan.message_counts.items()]
            else:
                return None
            for name, n in rows:
                counts[str(name)] = counts.get(str(name), 0) + int(n)
        return counts

    def _bulk(self, conns: list[Any], sink: SinkFn) -> bool:
        stored: dict[str, tuple[str, str]] = {}
        for storage in getattr(self.reader.storage, "storages", None) or []:
            if getattr(storage, "dbconn", None) is not None:
                stored.update(stored_definitions(storage.dbconn))
        check_type_hashes(conns, self.path, stored)
        # uncompressed storage: sqlite3 read with SQL aggregates, mcap with our own reader
        from rosbags.rosbag2.storage_mcap import McapReader as RosbagsMcap

        storages = getattr(self.reader.storage, "storages", None) or []
        compressed = getattr(self.reader, "compression_mode", "") not in ("", "none", None)
        if storages and not compressed:
            if all(isinstance(s, RosbagsMcap) for s in storages):
                return self._bulk_mcap([Path(s.path) for s in storages], conns, sink)
            if all(hasattr(s, "open_fully") for s in storages):
                done = {c.id: 0 for c in conns}
                for storage in storages:
                    _read_sqlite(storage.dbconn, conns, done, sink)
                return True
        for storage in storages:  # rosbags' own reading needs its storage opened in full
            if hasattr(storage, "open_fully"):
                storage.open_fully()
        return False

    def _bulk_mcap(self, files: list[Path], conns: list[Any], sink: SinkFn) -> bool:
        # mcap storage: our own MCAP reader on each file (CRCs checked, chunks in bulk), its
        # channels matched to rosbags' connections by topic, message numbers carried on
        by_topic = {c.topic: c.id for c in conns}
        done = dict.fromkeys(by_topic.values(), 0)
        for file in files:
            for cid, n in _read_mcap_file(file, by_topic, done, sink).items():
                done[cid] += n
        return True


def _read_mcap_file(
    file: Path, by_topic: Mapping[str, int], first: Mapping[int, int], sink: SinkFn
) -> dict[int, int]:
    """Hand on the payloads of the topics ``by_topic`` of one MCAP file of a rosbag2 folder,
    numbered from ``first[connection]``; the number of messages of each."""
    ids: dict[int, int] = {}
    counts: dict[int, int] = {}

    def want(ch: McapChannel, schema: McapSchema | None) -> bool:
        if ch.topic in by_topic:
            ids[ch.id] = by_topic[ch.topic]
        return ch.topic in by_topic

    def put(b: MessageBatch) -> None:
        cid = ids[b.channel_id]
        if b.index.size:
            counts[cid] = max(counts.get(cid, 0), int(b.index.max()) + 1)
        sink(RawBatch(cid, b.index + first[cid], b.log_time.astype(np.int64), b.data))

    with McapReader(os.fspath(file)) as reader:
        reader.scan(want, put)
    return counts


#: Rows of a rosbag2 ``messages`` table read per query (a range of ``id``).
_SQL_ROWS = 1 << 16


def _read_sqlite(db: Any, conns: list[Any], done: dict[int, int], sink: SinkFn) -> None:
    """Hand on the payloads of the connections ``conns`` of one rosbag2 sqlite3 file (an apsw
    connection), numbered on from ``done[connection]``, in rosbags' order (log time, then
    ``id``).

    SQLite builds one Python object per value it returns, so the common case returns a few per
    query: in ranges of ``id``, a first pass concatenates each topic's log times as text, a
    second its payloads as one blob with their shortest and longest length (both scans in
    ``id`` order: rosbags' order whenever the log times grow with ``id``, which the first pass
    checks). A topic whose log times do not grow with ``id`` (or are not integers) is read
    row by row in rosbags' order, and so is a range of rows of several lengths.
    """
    tids: dict[int, int] = {}  # connection -> topic_id in this file
    for conn in conns:
        found = [r[0] for r in db.execute("SELECT id FROM topics WHERE name = ?", (conn.topic,))]
        if found:
            tids[conn.id] = int(found[0])
    if not tids:
        return
    ((encoding,),) = list(db.execute("PRAGMA encoding"))
    if encoding != "UTF-8":  # blobs concatenated as text would be re-encoded: row by row
        for cid, tid in tids.items():
            done[cid] += _read_sqlite_rows(db, tid, cid, done[cid], sink)
        return
    where = "FROM messages NOT INDEXED WHERE id BETWEEN ? AND ?"
    mine = "FILTER (WHERE topic_id = {})"
    times = ", ".join(f"group_concat(timestamp, ',') {mine.format(t)}" for t in tids.values())
    # per connection: the ranges ((first id, last id), log times) that hold its messages
    ranges: dict[int, list[tuple[tuple[int, int], npt.NDArray[np.int64]]]] = {
        cid: [] for cid in tids
    }
    by_rows: set[int] = set()  # connections read row by row
    for a, b in _id_ranges(db):
        ((*texts,),) = list(db.execute(f"SELECT {times} {where}", (a, b)))
        for cid, text in zip(tids, texts, strict=True):
            if text is not None and cid not in by_rows:
                log = _int_list(text)
                if log is None:  # a log time is not an integer
                    by_rows.add(cid)
                else:
                    ranges[cid].append(((a, b), log))
    for cid, parts in ranges.items():
        log = np.concatenate([r[1] for r in parts]) if parts else np.zeros(0, np.int64)
        if log.size > 1 and not (log[1:] >= log[:-1]).all():
            by_rows.add(cid)  # not in id order: rosbags' order is another
    for cid in by_rows:
        done[cid] += _read_sqlite_rows(db, tids[cid], cid, done[cid], sink)
        del ranges[cid]
    here: dict[tuple[int, int], dict[int, npt.NDArray[np.int64]]] = {}  # range -> cid -> log
    for cid, parts in ranges.items():
        for span, log in parts:
            here.setdefault(span, {})[cid] = log
    for a, b in sorted(here):
        cids = list(here[a, b])
        cols = ", ".join(
            f"CAST(group_concat(data, '') {mine.format(tids[c])} AS BLOB), "
            f"min(length(data)) {mine.format(tids[c])}, max(length(data)) {mine.format(tids[c])}"
            for c in cids
        )
        ((*got,),) = list(db.execute(f"SELECT {cols} {where}", (a, b)))
        for k, cid in enumerate(cids):
            blob, short, long = got[3 * k : 3 * k + 3]
            log = here[a, b][cid]
            n = log.size
            index = np.arange(done[cid], done[cid] + n, dtype=np.int64)
            if blob is not None and short == long and len(blob) == n * short:
                rows = np.frombuffer(blob, dtype=np.uint8).reshape(n, short)
                sink(RawBatch(cid, index, log, rows))
            else:  # payloads of several lengths: one by one, split by length
                query = f"SELECT data {where} AND topic_id = ? ORDER BY id"
                cur = db.execute(query, (a, b, tids[cid]))
                data = [row[0] for row in cur]
                if len(data) != n:
                    raise ValueError("message rows without a log time (NULL) or changing")
                _flush(cid, data, log, done[cid], sink)
            done[cid] += n


def _id_ranges(db: Any) -> Iterator[tuple[int, int]]:
    """The ranges (first, last) of :data:`_SQL_ROWS` ids that hold messages (each start found
    in the table's b-tree: gaps between ids cost nothing)."""
    query = "SELECT min(id) FROM messages WHERE id > ?"
    ((a,),) = list(db.execute("SELECT min(id) FROM messages"))
    while a is not None:
        b = min(int(a) + _SQL_ROWS - 1, 2**63 - 1)
        yield int(a), b
        ((a,),) = list(db.execute(query, (b,))) if b < 2**63 - 1 else [(None,)]


def _int_list(text: str) -> npt.NDArray[np.int64] | None:
    """The integers of SQLite's ``group_concat(integer, ',')``; None if they do not parse."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns, and stops, at what it cannot parse
        try:
            out = np.fromstring(text, dtype=np.int64, sep=",")
        except (ValueError, DeprecationWarning):
            return None
    return out if out.size == text.count(",") + 1 else None


def _read_sqlite_rows(db: Any, tid: int, cid: int, first: int, sink: SinkFn) -> int:
    """The rows of one topic in rosbags' order, fetched one by one (and handed on in batches)."""
    cur = db.execute(
        "SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY timestamp, id", (tid,)
    )
    done = first
    while block := list(itertools.islice(cur, _BATCH)):
        times, data = zip(*block, strict=True)
        done = _flush(cid, data, times, done, sink)
    return done - first


def _rosbag2_reader(path: Path) -> Any:
    """rosbags' rosbag2 reader, whose sqlite3 storage opens without counting the messages.

    rosbags' sqlite3 storage counts every topic's messages when it opens (a join over the
    whole table and a second scan: as long as our whole read of the topic), for counts the
    reader takes from ``metadata.yaml`` anyway. Here it checks the tables as rosbags does (with
    its errors), and :meth:`open_fully` runs rosbags' own open before rosbags' per-message
    reading (compressed bags).
    """
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.reader import DirectoryReader
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    class QuickSqlite3(Sqlite3Reader):
        complete = False

        def _open(self) -> None:
            if self.complete:
                super()._open()
                return
            assert self.dbconn is not None  # open() connects, then calls _open()
            found = self.dbconn.execute(
                "SELECT count(*) FROM sqlite_master "
                "WHERE type='table' AND name IN ('messages', 'topics')"
            ).fetchone()
            if found is None or found[0] != 2:
                raise ReaderError(f"Cannot open database {self.path} or database missing tables.")

        def open_fully(self) -> None:
            if not self.complete:
                self.complete = True
                self._open()

    class QuickDirectory(DirectoryReader):
        STORAGE_PLUGINS = MappingProxyType(
            {**DirectoryReader.STORAGE_PLUGINS, "sqlite3": QuickSqlite3}
        )

    class QuickReader(Reader):
        STORAGE_PLUGINS = MappingProxyType({**Reader.STORAGE_PLUGINS, "dir": QuickDirectory})

    return QuickReader(path)


def _metadata_of(metadata: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of a ``metadata.yaml`` ({} if it does not parse:
    rosbags says why when it opens the folder)."""
    import yaml

    try:
        doc = yaml.safe_load(metadata.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
    except Exception:
        return {}
    return info if isinstance(info, dict) else {}


def _check_rows(db: Any, file: Path) -> None:
    """Refuse a ``messages`` row whose data is not bytes (NULL, text, a number) or whose
    timestamp is not a number (NULL, text, a blob): rosbag2 writes a blob and an integer in
    each (a real timestamp is read as rosbags reads it)."""
    bad = db.execute(
        "SELECT id, typeof(timestamp), typeof(data) FROM messages WHERE typeof(data) != 'blob' "
        "OR typeof(timestamp) NOT IN ('integer', 'real') LIMIT 1"
    ).fetchone()
    if bad is not None:
        row, stamp, data = bad
        which, kind = ("data", data) if data != "blob" else ("timestamp", stamp)
        want = "the message's bytes (a blob)" if which == "data" else "an integer of ns"
        raise CorruptFileError(
            f"table messages, row id {row}: its {which} is {kind.upper()}, not {want}; the "
            "database is damaged",
            path=file,
        )


def _storage_of(metadata: Path) -> str:
    """The ``storage_identifier`` of a rosbag2 ``metadata.yaml`` (``sqlite3``, ``mcap``)."""
    for line in metadata.read_text(encoding="utf-8", errors="replace").splitlines():
        key, _, value = line.strip().partition(":")
        if key == "storage_identifier":
            return value.strip().strip("'\"")
    return ""


_INDEX_ENTRY = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")])


def _fast_ros1_reader(path: Path) -> Any:
    """rosbags' ROS 1 reader, reading each chunk's index as one numpy array.

    rosbags builds one Python tuple per message of the index at open (about 5 us a message, as
    long as deserialising it); here :meth:`read_index_data` keeps each index record's entries
    as one array, so ``indexes[conn]`` is a list of ``(chunk position, entries)``. Everything
    else (the bag header, connections, chunk infos, chunk records, decompressors) is rosbags'.
    """
    from rosbags.rosbag1 import Reader
    from rosbags.rosbag1.reader import Header, ReaderError, RecordType, read_uint32

    class HashedPath(type(path)):  # type: ignore[misc]
        """The bag's path, opened through the digest of a hashing block (io/_digest)."""

        def open(self, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            f = super().open(mode, *args, **kwargs)
            return hashing_file_for(os.fspath(self), f) if mode == "rb" else f

    class FastIndexReader(Reader):
        def __init__(self, path: Path) -> None:
            super().__init__(path)
            self.path = HashedPath(self.path)

        def read_index_data(self, pos: int, indexes: dict[int, list[Any]]) -> None:
            bio = self.bio
            if bio is None:
                raise ReaderError("Rosbag is not open.")
            header = Header.read(bio, RecordType.IDXDATA)
            conn = header.get_uint32("conn")
            count = header.get_uint32("count")
            size = read_uint32(bio)
            if size != count * _INDEX_ENTRY.itemsize:
                raise ReaderError(f"index data of {size} bytes for {count} entries")
            raw = bio.read(size)
            if len(raw) != size:
                raise ReaderError("index data record is truncated")
            indexes[conn].append((pos, np.frombuffer(raw, dtype=_INDEX_ENTRY)))

    return FastIndexReader(path)


class Ros1Source(_RosbagsSource):
    """A ROS 1 ``.bag`` file."""

    kind = "ros1 bag"
    what = "ROS 1 bag"

    def __init__(self, path: str) -> None:
        super().__init__(path)
        try:  # the chunks rosbags' index lists must be every chunk of the file (io._ros1)
            listed = [int(info.pos) for info in getattr(self.reader, "chunk_infos", [])]
            heads = walk_chunks(path, listed, self.reader.bio)  # the reader's open file
            self.chunk_heads = {c.pos: c for c in heads}
        except BaseException:
            self.close()
            raise

    def _open(self, path: Path) -> Any:
        return _fast_ros1_reader(path)

    def _encoding(self, conn: Any) -> str:
        return "ros1"

    def _index(self, cid: int) -> npt.NDArray[np.int64]:
        """(time ns, chunk position, offset) of each message of a connection, in time order."""
        parts = [
            np.column_stack(
                [
                    e["sec"].astype(np.int64) * 1_000_000_000 + e["nsec"],
                    np.full(e.size, pos, dtype=np.int64),
                    e["offset"].astype(np.int64),
                ]
            )
            for pos, e in self.reader.indexes.get(cid, [])
        ]
        table = np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)
        return table[np.argsort(table[:, 0], kind="stable")]  # rosbags' order: by time

    def span_ns(self, cid: int) -> tuple[int, int] | None:
        """Log time of a connection's first and last message, from the index (None if empty)."""
        times = self._index(cid)[:, 0]
        return (int(times[0]), int(times[-1])) if times.size else None

    def known_topics(self) -> dict[int, Topic]:
        return {
            c.id: Topic(c.id, c.topic, c.msgtype, "ros1", int(self._index(c.id).shape[0]))
            for c in self.reader.connections
        }

    def chunk_info_counts(self) -> dict[int, int]:
        """Messages per connection the index section's chunk info records list (what rosbags'
        ``topics`` counts); :meth:`known_topics` counts the index data records' entries, one
        per message, which the reading follows."""
        counts: dict[int, int] = {}
        for info in getattr(self.reader, "chunk_infos", []):
            for cid, n in info.connection_counts.items():
                counts[int(cid)] = counts.get(int(cid), 0) + int(n)
        return counts

    def _bulk(self, conns: list[Any], sink: SinkFn) -> bool:
        # each chunk is decompressed once (by rosbags' decompressor) and its message records
        # are framed with numpy at the index's offsets, instead of one record parsed per message
        reader = self.reader
        check_md5sums(conns, self.path)
        entries = []
        for conn in conns:
            index = self._index(conn.id)
            number = np.arange(index.shape[0], dtype=np.int64)
            entries.append(np.column_stack([np.full_like(number, conn.id), number, index]))
        table = np.concatenate(entries) if entries else np.zeros((0, 5), np.int64)
        table = table[np.lexsort((table[:, 4], table[:, 3]))]  # by chunk, then offset
        cuts = np.flatnonzero(np.diff(table[:, 3])) + 1
        for part in np.split(table, cuts):
            if not part.size:
                continue
            head = self.chunk_heads[int(part[0, 3])]
            reader.bio.seek(head.data_pos)
            raw = inflate(head, reader.bio.read(head.data_size), self.path)
            buf = np.frombuffer(raw, dtype=np.uint8)
            start, size = _ros1_records(buf, part[:, 4], part[:, 0], int(part[0, 3]))
            for cid in np.unique(part[:, 0]).tolist():
                mine = part[:, 0] == cid
                _gather(cid, buf, start[mine], size[mine], part[mine, 1], part[mine, 2], sink)
        return True


def _u32_at(buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    if at.size and (int(at.min()) < 0 or int(at.max()) + 4 > buf.size):
        raise ValueError("a record runs past the end of its chunk")
    return buf[at[:, None] + np.arange(4)].copy().view("<u4")[:, 0].astype(np.int64)


def _ros1_records(
    buf: npt.NDArray[np.uint8], offset: npt.NDArray[np.int64], conn: npt.NDArray[np.int64], at: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Where the payload of each message record at ``offset`` in a ROS 1 chunk is, and its size.

    A record is ``header_len u32 | header | data_len u32 | data``; the header is fields
    ``len u32 | name=value``. Each record's ``op`` must be 2 (message data) and its ``conn``
    the one the index names; a connection record (op 7) in the way is stepped over, as rosbags
    does.
    """
    pos = offset.copy()
    for _ in range(8):
        head = _u32_at(buf, pos)
        end = pos + 4 + head
        op = np.full(pos.size, -1, dtype=np.int64)
        cid = np.full(pos.size, -1, dtype=np.int64)
        field = pos + 4
        for _ in range(16):  # a message header has 3 fields (op, conn, time); allow more
            live = field < end
            if not live.any():
                break
            flen = np.where(live, _u32_at(buf, np.where(live, field, 0)), 0)
            name = buf[np.minimum(field[:, None] + 4 + np.arange(5), buf.size - 1)]
            is_op = live & (name[:, :3] == np.frombuffer(b"op=", np.uint8)).all(axis=1)
            is_conn = live & (name == np.frombuffer(b"conn=", np.uint8)).all(axis=1)
            op = np.where(is_op, buf[np.minimum(field + 7, buf.size - 1)], op)
            cid = np.where(is_conn, _u32_at(buf, np.where(is_conn, field + 9, 0)), cid)
            field = np.where(live, field + 4 + flen, field)
        size = _u32_at(buf, end)
        skip = op == 7
        if not skip.any():
            break
        pos = np.where(skip, end + 4 + size, pos)
    bad = (op != 2) | (cid != conn) | (end + 4 + size > buf.size)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"the index points at offset {int(offset[i])} of the chunk at {at}, which holds no "
            f"message of connection {int(conn[i])}"
        )
    return end + 4, size


def _gather(
    cid: int,
    buf: npt.NDArray[np.uint8],
    start: npt.NDArray[np.int64],
    size: npt.NDArray[np.int64],
    number: npt.NDArray[np.int64],
    log_time: npt.NDArray[np.int64],
    sink: SinkFn,
) -> None:
    """Hand the payloads ``buf[start:start + size]`` on as batches of equal length (a strided
    view of the chunk when the records are at a constant stride, the usual chunk)."""
    for length in np.unique(size).tolist():
        sel = np.flatnonzero(size == length)
        rows = rows_at(buf, start[sel].astype(np.intp), int(length))
        sink(RawBatch(cid, number[sel], log_time[sel], rows))


def is_recording(path: Path) -> bool:
    """Whether ``path`` is a recording: ``*.mcap``, ``*.bag``, a rosbag2 folder, a PLUS
    sequence metafile (``*.mha``, ``*.mhd``: a tracked tool's poses) or ``*.csv`` (a CSV of
    poses, read by :mod:`fulcrum_analysis.io._csv`)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix.lower() in (".mcap", ".bag", ".mha", ".mhd", ".csv")


def open_source(path: str | os.PathLike[str], *, salvage: bool = False) -> Source:
    """Open a recording as the source its kind needs.

    A directory is a rosbag2 folder, a ``.bag`` file a ROS 1 bag, anything else MCAP (whose
    reader says clearly when it is not). ``salvage``: read the complete chunks of a damaged
    MCAP file (:class:`~fulcrum_analysis.io.mcap.McapSalvage`); bags are read as they are.

    Raises
    ------
    MissingFileError
        No such file or folder.
    CorruptFileError
        The container does not read.
    """
    spath = os.fspath(path)
    p = Path(spath)
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise CorruptFileError(
                "is a directory without metadata.yaml: expected a rosbag2 folder or a file",
                path=spath,
            )
        return Rosbag2Source(spath)
    if p.suffix.lower() == ".bag" and p.is_file():
        return Ros1Source(spath)
    return McapSource(spath, salvage=salvage)
