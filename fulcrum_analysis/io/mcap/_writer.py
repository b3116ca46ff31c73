"""The MCAP writer: a whole recording in one call, vectorised, deterministic.

:func:`write_mcap` builds every message record of a channel at once with a structured numpy
dtype, merges the channels in log-time order, cuts chunks of about ``chunk_size`` bytes, and
writes the message indexes, a summary (schemas, channels, statistics, metadata and chunk
indexes, summary offsets) and the CRCs, atomically. The same input gives the same bytes (no
clock, no randomness).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._atomic import atomic_path
from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.io.mcap._records import (
    _MSG_FIXED,
    _MSG_HEAD,
    MAGIC,
    Compression,
    Op,
    ProgressCallback,
)

__all__ = ["ChannelData", "write_mcap"]


@dataclass(frozen=True, eq=False)
class ChannelData:
    """All messages of one channel, ready to be written.

    Attributes
    ----------
    topic : str
        Channel topic.
    schema_name : str
        E.g. ``"geometry_msgs/msg/PoseStamped"``.
    schema_text : str
        The ``ros2msg`` definition.
    log_time_ns : (n,) int64
        Log times, ns (the writer merges channels in this order).
    payload : (n, P) uint8 array, or sequence of bytes
        CDR payloads (an array when they all have one length).
    metadata : mapping of str to str
        Channel metadata (``offered_qos_profiles`` for ROS 2).
    """

    topic: str
    schema_name: str
    schema_text: str
    log_time_ns: npt.NDArray[np.int64]
    payload: npt.NDArray[np.uint8] | Sequence[bytes]
    metadata: Mapping[str, str] = field(default_factory=dict)


def _s(text: str) -> bytes:
    raw = text.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def _map(d: Mapping[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(d[k]) for k in sorted(d))
    return struct.pack("<I", len(body)) + body


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _u16_u64_map(d: Mapping[int, int]) -> bytes:
    body = b"".join(struct.pack("<HQ", k, d[k]) for k in sorted(d))
    return struct.pack("<I", len(body)) + body


class _Out:
    """A file being written, with its position and running CRC."""

    def __init__(self, f: BinaryIO) -> None:
        self.f = f
        self.pos = 0
        self.crc = 0

    def write(self, data: bytes | memoryview) -> None:
        self.f.write(data)
        self.pos += len(data)
        self.crc = zlib.crc32(data, self.crc)


def _message_records(cid: int, ch: ChannelData) -> tuple[np.ndarray | list[bytes], int]:
    """Message records of one channel: a (n, R) uint8 array, or a list of bytes."""
    log = np.asarray(ch.log_time_ns, dtype=np.int64)
    n = log.shape[0]
    if isinstance(ch.payload, np.ndarray):
        p = ch.payload.shape[1]
        dt = np.dtype([*_MSG_HEAD.descr, ("data", "u1", (p,))]) if p else _MSG_HEAD
        recs = np.zeros(n, dtype=dt)
        recs["op"] = Op.MESSAGE
        recs["len"] = _MSG_FIXED + p
        recs["ch"] = cid
        recs["seq"] = np.arange(n, dtype=np.uint64).astype(np.uint32)
        recs["log"] = log.astype(np.uint64)
        recs["pub"] = log.astype(np.uint64)
        if p:
            recs["data"] = ch.payload
        return recs.view(np.uint8).reshape(n, dt.itemsize), n
    out = []
    for i, (t, data) in enumerate(zip(log.tolist(), ch.payload, strict=True)):
        out.append(_rec(Op.MESSAGE, struct.pack("<HIQQ", cid, i & 0xFFFFFFFF, t, t) + data))
    return out, n


def _fixed_bytes(
    recs: Sequence[np.ndarray | list[bytes]], chan: np.ndarray, rows: np.ndarray
) -> npt.NDArray[np.uint8]:
    """Concatenate fixed-size records (channel ``chan[i]``, row ``rows[i]``) in order."""
    k = chan.size
    if k == 0:
        return np.zeros(0, dtype=np.uint8)
    # Usual case: the channels repeat with a period (pose, tip, pose, tip, ...), possibly cut
    # anywhere by the chunk boundaries: then the chunk is a table of (k/period) rows, built by
    # copying whole records (numpy void items: one memcpy per record, not per byte).
    again = np.flatnonzero(chan == chan[0])
    period = int(again[1]) if again.size > 1 else k
    pattern = chan[:period]
    full = k // period * period
    if (
        np.unique(pattern).size == period
        and (chan[:full].reshape(-1, period) == pattern).all()
        and (chan[full:] == pattern[: k - full]).all()
    ):
        table = rows[:full].reshape(-1, period)
        srcs = [np.asarray(recs[j]) for j in pattern.tolist()]
        row = np.dtype([(f"f{i}", f"V{r.shape[1]}") for i, r in enumerate(srcs)])
        out = np.empty(table.shape[0], dtype=row)
        for i, r in enumerate(srcs):
            items = r.view(f"V{r.shape[1]}")[:, 0]
            col = table[:, i]
            if col.size and col[-1] - col[0] == col.size - 1 and (np.diff(col) == 1).all():
                out[f"f{i}"] = items[int(col[0]) : int(col[-1]) + 1]
            else:
                out[f"f{i}"] = items[col]
        tail = [srcs[i][int(rows[full + i])] for i in range(k - full)]  # a partial period
        return np.concatenate([out.view(np.uint8).reshape(-1), *tail])
    widths = np.array(
        [np.asarray(r).shape[1] if isinstance(r, np.ndarray) else 0 for r in recs],
        dtype=np.int64,
    )[chan]
    dst = np.cumsum(widths) - widths
    buf = np.empty(int(widths.sum()), dtype=np.uint8)
    for j in np.unique(chan).tolist():
        m = np.flatnonzero(chan == j)
        r = np.asarray(recs[j])
        buf[dst[m][:, None] + np.arange(r.shape[1])] = r[rows[m]]
    return buf


def _chunk_bytes(
    recs: Sequence[np.ndarray | list[bytes]],
    chan: np.ndarray,
    rows: np.ndarray,
    sizes: np.ndarray,
    usize: int,
) -> bytes:
    """The uncompressed records of one chunk, in order (channel ``chan[i]``, row ``rows[i]``)."""
    is_fixed = np.array([isinstance(r, np.ndarray) for r in recs], dtype=bool)[chan]
    base = _fixed_bytes(recs, chan[is_fixed], rows[is_fixed])
    if is_fixed.all():
        out = base.tobytes()
    else:
        # the few variable-length records (biopsy events) are spliced in where they belong
        before = np.concatenate([[0], np.cumsum(np.where(is_fixed, sizes, 0))])
        pieces: list[bytes] = []
        prev = 0
        for p in np.flatnonzero(~is_fixed).tolist():
            at = int(before[p])
            pieces.append(base[prev:at].tobytes())
            rec = recs[int(chan[p])]
            assert isinstance(rec, list)
            pieces.append(rec[int(rows[p])])
            prev = at
        pieces.append(base[prev:].tobytes())
        out = b"".join(pieces)
    assert len(out) == usize
    return out


def write_mcap(
    path: str | os.PathLike[str],
    channels: Sequence[ChannelData],
    *,
    metadata: Iterable[tuple[str, Mapping[str, str]]] = (),
    profile: str = "ros2",
    library: str = "fulcrum-analysis",
    compression: Compression = "zstd",
    chunk_size: int = 4 * 1024 * 1024,
    progress: ProgressCallback | None = None,
) -> None:
    """Write an MCAP file atomically (temporary name in the same directory, then rename).

    Parameters
    ----------
    path : path-like
        Output file.
    channels : sequence of ChannelData
        One entry per channel; schema ids and channel ids are given in this order from 1.
    metadata
        ``(name, {key: value})`` metadata records.
    profile, library : str
        Header fields.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Target uncompressed chunk size, bytes.
    progress
        Called with (chunks written, chunks in total).
    """
    if compression not in ("zstd", "lz4", "none"):
        raise SessionFormatError(f"compression={compression!r}: expected 'zstd', 'lz4' or 'none'")
    if chunk_size < 1:
        raise SessionFormatError(f"chunk_size={chunk_size}: expected a positive byte count")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        _write(f, channels, list(metadata), profile, library, compression, chunk_size, progress)
        f.flush()
        os.fsync(f.fileno())


def _compressor(compression: str) -> Callable[[bytes], bytes]:
    if compression == "zstd":
        import zstandard

        # level 1: as small as level 3 on doubles (which barely compress), twice as fast
        cctx = zstandard.ZstdCompressor(level=1)
        return cctx.compress
    if compression == "lz4":
        import lz4.frame

        return lambda b: lz4.frame.compress(b)
    return lambda b: b


def _write(
    f: BinaryIO,
    channels: Sequence[ChannelData],
    metadata: list[tuple[str, Mapping[str, str]]],
    profile: str,
    library: str,
    compression: str,
    chunk_size: int,
    progress: ProgressCallback | None,
) -> None:
    out = _Out(f)
    out.write(MAGIC)
    out.write(_rec(Op.HEADER, _s(profile) + _s(library)))

    schema_ids: dict[tuple[str, str], int] = {}
    schema_recs: list[bytes] = []
    channel_recs: list[bytes] = []
    for ch in channels:
        key = (ch.schema_name, ch.schema_text)
        if key not in schema_ids:
            schema_ids[key] = len(schema_ids) + 1
            data = ch.schema_text.encode("utf-8")
            schema_recs.append(
                _rec(
                    Op.SCHEMA,
                    struct.pack("<H", schema_ids[key])
                    + _s(ch.schema_name)
                    + _s("ros2msg")
                    + struct.pack("<I", len(data))
                    + data,
                )
            )
    for i, ch in enumerate(channels):
        sid = schema_ids[(ch.schema_name, ch.schema_text)]
        channel_recs.append(
            _rec(
                Op.CHANNEL,
                struct.pack("<HH", i + 1, sid) + _s(ch.topic) + _s("cdr") + _map(ch.metadata),
            )
        )
    for record in schema_recs + channel_recs:
        out.write(record)

    metadata_index: list[bytes] = []
    for name, values in metadata:
        at = out.pos
        rec = _rec(Op.METADATA, _s(name) + _map(values))
        out.write(rec)
        metadata_index.append(_rec(Op.METADATA_INDEX, struct.pack("<QQ", at, len(rec)) + _s(name)))

    # Every message of every channel, merged in (log_time, channel, sequence) order.
    recs: list[np.ndarray | list[bytes]] = []
    counts: list[int] = []
    for i, ch in enumerate(channels):
        r, n = _message_records(i + 1, ch)
        recs.append(r)
        counts.append(n)
    total = sum(counts)
    chan_of = np.repeat(np.arange(len(channels), dtype=np.int64), counts)
    local = (
        np.concatenate([np.arange(n, dtype=np.int64) for n in counts])
        if total
        else np.zeros(0, np.int64)
    )
    log = (
        np.concatenate([np.asarray(ch.log_time_ns, dtype=np.int64) for ch in channels])
        if total
        else np.zeros(0, np.int64)
    )
    sizes = (
        np.concatenate(
            [
                np.full(n, r.shape[1], np.int64)
                if isinstance(r, np.ndarray)
                else np.array([len(x) for x in r], dtype=np.int64)
                for r, n in zip(recs, counts, strict=True)
            ]
        )
        if total
        else np.zeros(0, np.int64)
    )
    if total and log.min() < 0:
        raise SessionFormatError("log times must be >= 0 ns (MCAP stores them as uint64)")
    order = np.lexsort((local, chan_of, log))
    sizes_o = sizes[order]
    start_o = np.cumsum(sizes_o) - sizes_o
    chunk_no = start_o // chunk_size
    bounds = (
        np.concatenate([[0], np.flatnonzero(np.diff(chunk_no)) + 1, [total]])
        if total
        else np.zeros(1, np.int64)
    )
    n_chunks = bounds.size - 1
    compress = _compressor(compression)
    comp_name = "" if compression == "none" else compression
    chunk_index_recs: list[bytes] = []
    msg_counts = dict.fromkeys(range(1, len(channels) + 1), 0)
    for c in range(n_chunks):
        a, b = int(bounds[c]), int(bounds[c + 1])
        sel = order[a:b]
        loc = start_o[a:b] - start_o[a]
        usize = int(loc[-1] + sizes_o[b - 1])
        ch_sel = chan_of[sel]
        raw = _chunk_bytes(recs, ch_sel, local[sel], sizes_o[a:b], usize)
        index_bodies: dict[int, bytes] = {}
        for j in np.unique(ch_sel).tolist():
            m = np.flatnonzero(ch_sel == j)
            pairs = np.empty((m.size, 2), dtype="<u8")
            pairs[:, 0] = log[sel[m]]
            pairs[:, 1] = loc[m]
            index_bodies[j + 1] = struct.pack("<HI", j + 1, pairs.nbytes) + pairs.tobytes()
            msg_counts[j + 1] += m.size
        data = compress(raw)
        t0, t1 = int(log[sel].min()), int(log[sel].max())
        chunk_body = (
            struct.pack("<QQQI", t0, t1, usize, zlib.crc32(raw))
            + _s(comp_name)
            + struct.pack("<Q", len(data))
        )
        chunk_start = out.pos
        # header and body written separately: no copy of the compressed data
        out.write(struct.pack("<BQ", Op.CHUNK, len(chunk_body) + len(data)) + chunk_body)
        out.write(data)
        chunk_len = out.pos - chunk_start
        index_start = out.pos
        idx_offsets: dict[int, int] = {}
        for cid in sorted(index_bodies):
            idx_offsets[cid] = out.pos
            out.write(_rec(Op.MESSAGE_INDEX, index_bodies[cid]))
        chunk_index_recs.append(
            _rec(
                Op.CHUNK_INDEX,
                struct.pack("<QQQQ", t0, t1, chunk_start, chunk_len)
                + _u16_u64_map(idx_offsets)
                + struct.pack("<Q", out.pos - index_start)
                + _s(comp_name)
                + struct.pack("<QQ", len(data), usize),
            )
        )
        if progress is not None:
            progress(c + 1, n_chunks)

    out.write(_rec(Op.DATA_END, struct.pack("<I", out.crc)))

    summary_start = out.pos
    out.crc = 0
    groups: list[tuple[int, int, int]] = []

    def group(op: int, records: Sequence[bytes]) -> None:
        if records:
            at = out.pos
            for rec in records:
                out.write(rec)
            groups.append((op, at, out.pos - at))

    group(Op.SCHEMA, schema_recs)
    group(Op.CHANNEL, channel_recs)
    stats = _rec(
        Op.STATISTICS,
        struct.pack(
            "<QHIIIIQQ",
            total,
            len(schema_recs),
            len(channel_recs),
            0,
            len(metadata),
            n_chunks,
            int(log.min()) if total else 0,
            int(log.max()) if total else 0,
        )
        + _u16_u64_map({k: v for k, v in msg_counts.items() if v}),
    )
    group(Op.STATISTICS, [stats])
    group(Op.METADATA_INDEX, metadata_index)
    group(Op.CHUNK_INDEX, chunk_index_recs)
    summary_offset_start = out.pos
    for op, at, length in groups:
        out.write(_rec(Op.SUMMARY_OFFSET, struct.pack("<BQQ", op, at, length)))
    footer_head = struct.pack("<BQQQ", Op.FOOTER, 20, summary_start, summary_offset_start)
    out.write(footer_head)
    out.write(struct.pack("<I", out.crc))
    out.write(MAGIC)
