"""The ROS 1 source: a ``.bag`` file, opened by rosbags' ROS 1 reader and read in bulk.

Before anything is believed, the chunks the bag's index lists are checked against those the
file holds (:func:`fulcrum_analysis.io._ros1.walk_chunks`), and the md5sum of each connection
read against its type. Each chunk is then inflated once (within the decompression budget) and
its message records framed with numpy at the offsets of the index, instead of one record parsed
per message; the index itself is read as one numpy array per index record.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.io._digest import hashing_file_for
from fulcrum_analysis.io._ros1 import check_md5sums, inflate, walk_chunks
from fulcrum_analysis.io.mcap import rows_at
from fulcrum_analysis.io.sources._protocol import RawBatch, SinkFn, Topic
from fulcrum_analysis.io.sources._rosbags import _RosbagsSource

__all__ = ["Ros1Source"]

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

    @classmethod
    def recognises(cls, path: Path) -> bool:
        """A file named ``*.bag``."""
        return path.suffix.lower() == ".bag" and path.is_file()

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

    def _count(self, cid: int) -> int:
        """Messages of a connection by its index (the entries of :meth:`_index`, not sorted)."""
        return sum(int(e.size) for _, e in self.reader.indexes.get(cid, []))

    def span_ns(self, cid: int) -> tuple[int, int] | None:
        """Log time of a connection's first and last message, from the index (None if empty):
        the least and the greatest of its entries' times (not sorted)."""
        times = [
            e["sec"].astype(np.int64) * 1_000_000_000 + e["nsec"]
            for _, e in self.reader.indexes.get(cid, [])
            if e.size
        ]
        if not times:
            return None
        return min(int(t.min()) for t in times), max(int(t.max()) for t in times)

    def known_topics(self) -> dict[int, Topic]:
        return {
            c.id: Topic(c.id, c.topic, c.msgtype, "ros1", self._count(c.id))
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
