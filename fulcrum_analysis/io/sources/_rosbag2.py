"""The rosbag2 source: a folder of ``metadata.yaml`` and its data files (sqlite3 or mcap storage).

Opened by rosbags' reader (its sqlite3 storage opened without counting every message), after
the checks of :mod:`fulcrum_analysis.io._rosbag2` (counts, type hashes, what compressed data
may inflate to) and a look at every ``messages`` row's types. Uncompressed storage is read in
bulk: sqlite3 by SQL aggregates (a few Python objects per query, not one per message), mcap by
our own MCAP reader; compressed storage through rosbags' per-message iteration.
"""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io._rosbag2 import (
    check_inflated_size,
    check_type_hashes,
    checked_count,
    inflation_budget,
    stored_definitions,
)
from fulcrum_analysis.io.mcap import McapChannel, McapReader, McapSchema, MessageBatch
from fulcrum_analysis.io.sources._protocol import RawBatch, SinkFn, Topic
from fulcrum_analysis.io.sources._rosbags import _BATCH, _flush, _rosbags_errors, _RosbagsSource

__all__ = ["Rosbag2Source"]


class Rosbag2Source(_RosbagsSource):
    """A rosbag2 folder (``metadata.yaml``; sqlite3 or mcap storage)."""

    what = "rosbag2 folder"

    @classmethod
    def recognises(cls, path: Path) -> bool:
        """A directory with a ``metadata.yaml``."""
        return path.is_dir() and (path / "metadata.yaml").is_file()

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
