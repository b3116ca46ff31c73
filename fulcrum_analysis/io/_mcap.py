"""A small, fast MCAP container layer: a numpy-backed record reader and a vectorised writer.

MCAP (https://mcap.dev/spec) is a sequence of records ``opcode u8 | length u64 | content``
between two magic strings. Messages usually live in compressed *chunks*; after each chunk a
writer may put one *message index* per channel (``(log_time u64, offset u64)`` pairs pointing
into the uncompressed chunk), and at the end a *summary* (schemas, channels, statistics, chunk
and metadata indexes) that a reader finds through the *footer*.

The reader here never builds a Python object per message when it can avoid it: it walks the
top-level records in file order (checking the data-section CRC on the way), decompresses one
chunk at a time (checking its CRC), finds the messages of the wanted channels through the
message indexes (or, without them, by scanning the chunk's records), and hands them on as
:class:`MessageBatch` objects, ``(k, P)`` byte arrays of equal-length payloads gathered with
numpy. Peak memory is one chunk plus the batches the caller keeps.

The writer builds every message record of a channel at once with a structured numpy dtype,
merges the channels in log-time order, cuts chunks of about ``chunk_size`` bytes, and writes
message indexes, a summary (schemas, channels, statistics, metadata and chunk indexes, summary
offsets) and the CRCs. The output depends only on its input (no clock, no randomness).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import mmap
import os
import struct
import zlib
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import BinaryIO, Literal

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._atomic import atomic_path
from fulcrum_analysis.errors import (
    CorruptFileError,
    FulcrumAnalysisError,
    MissingFileError,
    SessionFormatError,
)
from fulcrum_analysis.io._digest import HashingFile, hashing_file_for

__all__ = [
    "MAGIC",
    "ChannelData",
    "McapAttachmentInfo",
    "McapChannel",
    "McapReader",
    "McapScan",
    "McapSchema",
    "McapStatistics",
    "MessageBatch",
    "Op",
    "write_mcap",
]

MAGIC = b"\x89MCAP0\r\n"
Compression = Literal["zstd", "lz4", "none"]
ProgressCallback = Callable[[int, int], None]


class Op:
    """Record opcodes of MCAP version 0."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


# Message record: opcode, length, channel_id, sequence, log_time, publish_time (then data).
_MSG_HEAD = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)
_MSG_HEAD_SIZE = _MSG_HEAD.itemsize  # 31
_MSG_FIXED = _MSG_HEAD_SIZE - 9  # content bytes before the payload: 22
_FOOTER_SIZE = 1 + 8 + 20


# -- records as Python objects (small ones only) --------------------------------------------


@dataclass(frozen=True)
class McapSchema:
    """A Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class McapChannel:
    """A Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Mapping[str, str]


@dataclass(frozen=True)
class McapStatistics:
    """A Statistics record (times in ns)."""

    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: Mapping[int, int]


@dataclass(frozen=True)
class McapAttachmentInfo:
    """What ``info`` says about an Attachment record (its data is not kept)."""

    name: str
    media_type: str
    log_time: int
    create_time: int
    size: int


@dataclass(frozen=True, eq=False)
class MessageBatch:
    """Messages of one channel with payloads of one length, gathered from one chunk.

    Attributes
    ----------
    channel_id : int
        The channel.
    index : (k,) int64
        Position of each message among the channel's messages, in file order.
    order : (k,) int64
        Position of each message among all the wanted messages, in file order.
    sequence : (k,) uint32
        Sequence numbers.
    log_time : (k,) uint64
        Log times, ns.
    publish_time : (k,) uint64
        Publish times, ns.
    data : (k, P) uint8
        Payloads.
    """

    channel_id: int
    index: npt.NDArray[np.int64]
    order: npt.NDArray[np.int64]
    sequence: npt.NDArray[np.uint32]
    log_time: npt.NDArray[np.uint64]
    publish_time: npt.NDArray[np.uint64]
    data: npt.NDArray[np.uint8]


@dataclass(frozen=True)
class LostChunk:
    """A chunk a salvaging read could not use.

    Attributes
    ----------
    offset : int
        Where its record starts in the file.
    reason : str
        What is wrong with it (or "not reached": the data section ended before it).
    start_ns, end_ns : int or None
        The log-time range its header (or the summary's chunk index) gives, ns.
    """

    offset: int
    reason: str
    start_ns: int | None = None
    end_ns: int | None = None


@dataclass(frozen=True)
class McapSalvage:
    """What a salvaging read (``McapReader(..., salvage=True)``) found wrong and left out.

    Attributes
    ----------
    damage : tuple of str
        What was wrong, in file order (each a one-line message; the first few only).
    chunks_read : int
        Chunks read whole and CRC-valid.
    lost_chunks : tuple of LostChunk
        Chunks that were damaged, cut off, or listed by the summary and never reached.
    chunks_listed : int or None
        Chunks the file's summary lists (None without a usable summary).
    listed_counts : mapping of int to int, or None
        Messages per channel id the summary's statistics list (None without them).
    bytes_skipped : int
        Bytes of the data section that no complete record was read from.
    """

    damage: tuple[str, ...]
    chunks_read: int
    lost_chunks: tuple[LostChunk, ...]
    chunks_listed: int | None
    listed_counts: Mapping[int, int] | None
    bytes_skipped: int

    @property
    def complete(self) -> bool:
        """Whether nothing was found wrong."""
        return not self.damage and not self.lost_chunks and not self.bytes_skipped


@dataclass
class McapScan:
    """What a pass over the data section found (plus the summary, when there is one)."""

    profile: str = ""
    library: str = ""
    schemas: dict[int, McapSchema] = field(default_factory=dict)
    channels: dict[int, McapChannel] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[McapAttachmentInfo] = field(default_factory=list)
    message_counts: dict[int, int] = field(default_factory=dict)
    channel_times: dict[int, tuple[int, int]] = field(default_factory=dict)
    message_start_time: int | None = None
    message_end_time: int | None = None
    chunk_count: int = 0
    compressions: dict[str, int] = field(default_factory=dict)
    statistics: McapStatistics | None = None
    has_summary: bool = False
    data_crc_checked: bool = False
    salvage: McapSalvage | None = None

    @property
    def message_count(self) -> int:
        """Messages on all channels."""
        return sum(self.message_counts.values())


# -- parsing helpers ---------------------------------------------------------------------------


class _Cursor:
    """Reads MCAP primitive types from ``buf[pos:end]``; overruns raise CorruptFileError."""

    __slots__ = ("buf", "end", "path", "pos", "what")

    def __init__(self, buf: bytes, path: str, what: str, pos: int = 0, end: int | None = None):
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end
        self.path = path
        self.what = what

    def _take(self, n: int) -> int:
        at = self.pos
        if n < 0 or at + n > self.end:
            raise CorruptFileError(
                f"{self.what}: a field of {n} bytes runs past the end of the record "
                f"({self.end - at} bytes left); the file is corrupt",
                path=self.path,
            )
        self.pos = at + n
        return at

    def u8(self) -> int:
        return self.buf[self._take(1)]

    def u16(self) -> int:
        return int(struct.unpack_from("<H", self.buf, self._take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack_from("<I", self.buf, self._take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack_from("<Q", self.buf, self._take(8))[0])

    def raw(self, n: int) -> bytes:
        at = self._take(n)
        return bytes(self.buf[at : at + n])

    def string(self) -> str:
        raw = self.raw(self.u32())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise CorruptFileError(
                f"{self.what}: a string is not UTF-8 ({err})", path=self.path
            ) from err

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        at = self._take(n)
        sub = _Cursor(self.buf, self.path, self.what, at, at + n)  # strings stay inside the map
        out = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        return out

    def u16_u64_map(self) -> dict[int, int]:
        n = self.u32()
        at = self._take(n)
        if n % 10:
            raise CorruptFileError(
                f"{self.what}: a map of {n} bytes is not made of (u16, u64) pairs", path=self.path
            )
        arr = np.frombuffer(
            self.buf, dtype=np.dtype([("k", "<u2"), ("v", "<u8")]), count=n // 10, offset=at
        )
        return {int(k): int(v) for k, v in zip(arr["k"], arr["v"], strict=True)}


def _parse_schema(c: _Cursor) -> McapSchema:
    sid = c.u16()
    name = c.string()
    enc = c.string()
    return McapSchema(sid, name, enc, c.raw(c.u32()))


def _parse_channel(c: _Cursor) -> McapChannel:
    cid = c.u16()
    sid = c.u16()
    topic = c.string()
    enc = c.string()
    return McapChannel(cid, sid, topic, enc, c.str_map())


def _parse_statistics(c: _Cursor) -> McapStatistics:
    msg = c.u64()
    sch = c.u16()
    chn = c.u32()
    att = c.u32()
    meta = c.u32()
    chunks = c.u32()
    start = c.u64()
    end = c.u64()
    return McapStatistics(msg, sch, chn, att, meta, chunks, start, end, c.u16_u64_map())


@dataclass(frozen=True)
class _ChunkIndex:
    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


def _parse_chunk_index(c: _Cursor) -> _ChunkIndex:
    start, end, off, length = c.u64(), c.u64(), c.u64(), c.u64()
    offsets = c.u16_u64_map()
    return _ChunkIndex(start, end, off, length, offsets, c.u64(), c.string(), c.u64(), c.u64())


#: Records walked one by one before the framing scan looks for a repeating pattern of sizes.
_WALK = 16
#: Longest repeating pattern of record sizes the framing scan looks for (pose, tip, ...).
_MAX_PERIOD = 8
#: Opcodes a chunk scan parses in Python (the others are messages, or skipped).
_PARSED_OPS = np.array([Op.HEADER, Op.SCHEMA, Op.CHANNEL, Op.METADATA, Op.ATTACHMENT], np.uint8)
#: Records record() parses outside chunks (the others are skipped or handled by the walk).
_TOP_LEVEL_OPS = frozenset({Op.HEADER, Op.SCHEMA, Op.CHANNEL, Op.MESSAGE, Op.METADATA,
                            Op.ATTACHMENT})  # fmt: skip
#: Chunks smaller than this (bytes) are scanned by a Python loop, larger ones by numpy.
_SMALL_CHUNK = 2048
#: Messages of chunks read that are handed to the sink together, at most.
_STAGED = 1 << 16
#: Batches of fewer messages are merged with others before the sink sees them.
_STAGED_BELOW = 4096
#: The fields of a MessageBatch that are views of its chunk.
_BATCH_VIEWS = ("sequence", "log_time", "publish_time", "data")
#: A channel's messages in a chunk are handed on as views of it in runs at a constant stride
#: (poses and tips between biopsy events) if the runs hold this many messages on average.
_RUN_LEAST = 256
#: At most this many of them in one chunk (schema and channel ids are u16: twice 65,536 is
#: already every id defined twice); more is a corrupt or hostile chunk, not a recording.
_MAX_PARSED_RECORDS = 1 << 17
#: The chunks a reader decompresses may declare at most this many uncompressed bytes per byte
#: of the file's data section (plus :data:`DECOMPRESSION_ALLOWANCE`). Recordings of poses
#: compress 1.7:1 (bench_loader) to 2.5:1 (the simulator's sessions, with their truth topics);
#: a file claiming more is a decompression bomb, refused before anything is inflated, so that
#: a 10 MB file costs at most ~180 MB of decompressed data (benchmarks/bench_hostile.py).
MAX_COMPRESSION_RATIO = 16
#: Uncompressed bytes allowed on top of the ratio (small files of very compressible chunks).
DECOMPRESSION_ALLOWANCE = 16 << 20
#: Worker threads that decompress (and CRC-check) chunks ahead of the one being decoded
#: (zstandard, lz4 and zlib.crc32 release the GIL); 0: decompress in the reading thread.
DECOMPRESSION_THREADS = min(4, os.cpu_count() or 1)
#: At most this many chunks, and this many uncompressed bytes, are read ahead of the chunk
#: being decoded (peak memory); and at most half the file's data section in bytes, so that a
#: short session's read-ahead stays in proportion to it (a 100 k-sample file is five 4 MiB
#: chunks: one ahead, not all of them).
_AHEAD = DECOMPRESSION_THREADS + 1
_AHEAD_BYTES = 64 << 20
#: Smaller chunks are decompressed in the reading thread (a hand-over costs ~20 us).
_THREAD_MIN_BYTES = 64 << 10


def _u64_at(buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[np.uint64]:
    """Little-endian u64 at each (unaligned) offset ``at`` of ``buf`` (each ``at + 8 <= size``)."""
    if at.size == 0:
        return np.zeros(0, dtype=np.uint64)
    win = np.lib.stride_tricks.sliding_window_view(buf, 8)
    return np.ascontiguousarray(win[at]).view("<u8")[:, 0].astype(np.uint64)


def _u16_at(buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian u16 at each offset ``at`` of ``buf``."""
    return buf[at].astype(np.int64) | (buf[at + 1].astype(np.int64) << 8)


def _rows_at(buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.intp], length: int) -> np.ndarray:
    """``buf[s : s + length]`` for each of ``starts`` (in bounds), as a (k, length) array.

    Records at a constant stride (a recording's chunk: pose, tip, pose, tip, ...) give a
    strided view of ``buf``, no copy; any other layout is gathered (a copy).
    """
    k = starts.size
    if length == 0 or k == 0:
        return np.zeros((k, length), dtype=np.uint8)
    step = int(starts[1] - starts[0]) if k > 1 else length
    if step >= length and (k == 1 or (np.diff(starts) == step).all()):
        return np.lib.stride_tricks.as_strided(
            buf[int(starts[0]) :], shape=(k, length), strides=(step, 1), writeable=False
        )
    return np.lib.stride_tricks.sliding_window_view(buf, length)[starts]


def _stride_runs(off: npt.NDArray[np.int64], least: int, most: int = 16) -> list[slice] | None:
    """``off`` (increasing) cut where its stride changes, if that makes at most ``most`` runs
    of ``least`` offsets or more on average (a chunk's poses, between a few biopsy events);
    else None (a constant stride, or an irregular layout)."""
    k = off.size
    if k < 2 * least:
        return None
    d = np.diff(off)
    change = np.flatnonzero(d[1:] != d[:-1]) + 1  # d[i] != d[i - 1]
    if change.size == 0 or change.size > 2 * most:
        return None
    runs: list[slice] = []
    s = 0
    while s < k:
        if len(runs) == most:
            return None
        i = int(np.searchsorted(change, s, side="right"))  # the run's stride is d[s]
        e = int(change[i]) + 1 if i < change.size else k
        runs.append(slice(s, e))
        s = e
    return runs if k >= least * len(runs) else None


def _record_starts(data: bytes | memoryview, path: str, where: str) -> npt.NDArray[np.int64]:
    """Offsets of the records framed in ``data`` (a chunk's records), in order.

    Record framing is a chain (each record's length gives the next one's offset), so it is
    walked, but only until the sizes repeat: a recording's chunk is a few record sizes in a
    fixed pattern (pose, tip, pose, tip, ...), and a run of the pattern is then checked all at
    once against the length fields (numpy), in blocks that double while the pattern holds.
    Irregular stretches are walked record by record (a bare loop, ~5 M records/s).

    Raises
    ------
    CorruptFileError
        A record header is cut off, or a record runs past the end of ``data``.
    """
    size = len(data)
    buf = np.frombuffer(data, dtype=np.uint8)
    unpack = struct.unpack_from
    parts: list[npt.NDArray[np.int64]] = []
    walked = array("q")
    at = 0
    walk = _WALK
    while at < size:
        for _ in range(walk):
            if at >= size:
                break
            if at + 9 > size:
                raise CorruptFileError(
                    f"{where}: a record header is cut off at {at}; the chunk is corrupt", path=path
                )
            (n,) = unpack("<Q", data, at + 1)
            if n > size - at - 9:
                raise CorruptFileError(
                    f"{where}: the record at {at} claims {n} bytes, {size - at - 9} remain; "
                    "the chunk is corrupt",
                    path=path,
                )
            walked.append(at)
            at += 9 + n
        if at >= size:
            break
        sizes = [walked[i + 1] - walked[i] for i in range(len(walked) - _WALK, len(walked) - 1)]
        sizes.append(at - walked[-1])
        k = len(sizes)
        q = next((q for q in range(1, _MAX_PERIOD + 1) if sizes[q:] == sizes[:-q]), 0)
        if not q:
            walk = min(2 * walk, 4096)  # irregular: look for a pattern less and less often
            continue
        walk = _WALK
        pattern = np.array([sizes[(k + i) % q] for i in range(q)], dtype=np.int64)
        period = int(pattern.sum())
        offs = np.concatenate([[0], np.cumsum(pattern)[:-1]])
        lens = (pattern - 9).astype(np.uint64)
        got, block = 0, 64
        while True:
            fit = (size - at) // period - got
            if fit <= 0:
                break
            m = min(block, fit)
            cand = ((at + (got + np.arange(m, dtype=np.int64)) * period)[:, None] + offs).ravel()
            ok = (_u64_at(buf, cand + 1).reshape(m, q) == lens).all(axis=1)
            if ok.all():
                got, block = got + m, block * 2
                continue
            got += int(np.argmin(ok))
            break
        if got:
            parts.append(np.frombuffer(walked, dtype=np.int64).copy())
            walked = array("q")
            run = (at + np.arange(got, dtype=np.int64) * period)[:, None] + offs
            parts.append(run.ravel())
            at += got * period
    parts.append(np.frombuffer(walked, dtype=np.int64).copy())
    return np.concatenate(parts)


# -- the reader ------------------------------------------------------------------------------


def _decompress(
    compression: str, data: bytes | memoryview, size: int, path: str, where: str
) -> bytes | memoryview:
    """Decompress a chunk into at most ``size`` bytes (its header's uncompressed size).

    The cap holds whatever the compressed frame says about its own size: a frame that would
    produce more (a decompression bomb) is refused after ``size + 1`` bytes, never inflated.
    """
    try:
        if compression == "":
            out = data
        elif compression == "zstd":
            import zstandard

            # not ZstdDecompressor.decompress: it trusts the frame's content size over
            # max_output_size; a stream reader returns what is asked for and no more
            reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
            out = reader.read(size + 1)
            while 0 < len(out) <= size:
                more = reader.read(size + 1 - len(out))
                if not more:
                    break
                out += more
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        else:
            raise CorruptFileError(
                f"{where}: unsupported chunk compression {compression!r} "
                "(expected zstd, lz4 or none)",
                path=path,
            )
    except CorruptFileError:
        raise
    except Exception as err:  # zstd.ZstdError, RuntimeError of lz4, ...
        raise CorruptFileError(
            f"{where}: {compression} data does not decompress ({err}); the file is corrupt",
            path=path,
        ) from err
    if len(out) > size:
        raise CorruptFileError(
            f"{where}: {compression} data decompresses to more than the {size:,} bytes the "
            "chunk header declares; refused unread (a decompression bomb or a corrupt file)",
            path=path,
        )
    if len(out) != size:
        raise CorruptFileError(
            f"{where}: decompressed to {len(out)} bytes, the chunk "
            f"header says {size}; the file is corrupt",
            path=path,
        )
    return out


WantedFn = Callable[[McapChannel, McapSchema | None], bool]


@contextlib.contextmanager
def _unexpected_as_corrupt(path: str) -> Iterator[None]:
    """Turn a low-level failure on bytes we did not foresee into a one-line CorruptFileError.

    Every check we know of raises its own message; this is the net under them, so that a
    damaged file never reaches the user as a traceback (struct, numpy, decoding errors).
    """
    try:
        yield
    except FulcrumAnalysisError:
        raise
    except (struct.error, ValueError, IndexError, OverflowError, KeyError, TypeError) as err:
        raise CorruptFileError(
            f"the file is corrupt or not a valid MCAP file ({type(err).__name__}: {err})",
            path=path,
        ) from err


def _next_chunk(buf: npt.NDArray[np.uint8], start: int, limit: int) -> int | None:
    """The first offset in ``buf[start:limit]`` where a plausible Chunk record starts.

    Plausible: opcode 0x06, a length that fits, a compression name of 0, 3 or 4 bytes
    (none, lz4, zstd), and a compressed size that is exactly what the length leaves. Checked
    vectorised over every 0x06 byte, a block at a time.
    """
    block = 1 << 22
    at = start
    while at < limit - 49:
        stop = min(limit - 49, at + block)
        cand = np.flatnonzero(buf[at:stop] == Op.CHUNK).astype(np.int64) + at
        at = stop
        if cand.size == 0:
            continue
        n = _u64_at(buf, cand + 1)
        room = (limit - cand - 9).astype(np.uint64)
        ok = (n >= 40) & (n <= room)
        slen = _u16_at(buf, cand + 37) | (_u16_at(buf, cand + 39) << 16)
        ok &= (slen == 0) | (slen == 3) | (slen == 4)
        cand, n, slen = cand[ok], n[ok], slen[ok]
        if cand.size == 0:
            continue
        clen = _u64_at(buf, cand + 41 + slen)
        ok = clen == n - (40 + slen).astype(np.uint64)
        hits = cand[ok]
        for q in hits.tolist():
            name = bytes(buf[q + 41 : q + 41 + int(_u16_at(buf, np.array([q + 37]))[0])])
            if name in (b"", b"lz4", b"zstd"):
                return int(q)
    return None


def _with_salvage_hint(
    err: CorruptFileError, path: str, f: BinaryIO | None = None
) -> CorruptFileError:
    """``err``, saying what ``--salvage`` would recover from the file (when it would).

    ``f``: the refused reader's open file, walked again by the salvaging reader without
    opening the file a second time (a hashed file is read once into memory, for the walk and
    the digest alike).
    """
    try:
        with McapReader(path, salvage=True, _file=f) as r:
            scan = r.scan()
    except FulcrumAnalysisError:
        return err
    sv = scan.salvage
    if sv is None or scan.message_count == 0:
        return err
    k = sv.chunks_read
    listed = f" of {k + len(sv.lost_chunks)}" if sv.lost_chunks else ""
    tops = sorted(scan.message_counts.items(), key=lambda kv: -kv[1])[:3]
    per = ", ".join(
        f"{n:,} on {scan.channels[cid].topic if cid in scan.channels else cid}" for cid, n in tops
    )
    span = ""
    if scan.message_start_time is not None and scan.message_end_time is not None:
        span = f" over {(scan.message_end_time - scan.message_start_time) * 1e-9:.3f} s"
    hinted = CorruptFileError(
        f"{err.message}; --salvage would recover {k} complete chunk{'s' * (k != 1)}{listed}: "
        f"{scan.message_count:,} messages ({per}){span} of log time",
        path=err.path or path,
    )
    hinted.__cause__ = err
    return hinted


class McapReader:
    """Reads one MCAP file: header, summary, and the messages of the channels asked for.

    Parameters
    ----------
    path : path-like
        The file.
    validate_crcs : bool
        Check chunk, data-section and summary CRCs (when the writer stored them).

    Raises
    ------
    MissingFileError
        The file does not exist.
    CorruptFileError
        Not an MCAP file, truncated, or a CRC does not match.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        validate_crcs: bool = True,
        salvage: bool = False,
        _file: BinaryIO | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.validate_crcs = validate_crcs
        self.salvage = salvage
        self.damage: list[str] = []  # what a salvaging open found wrong
        self._owns = _file is None  # a reader handed an open file leaves it open
        if _file is not None:
            self._f: BinaryIO = _file
            _file.seek(0)
        else:
            try:
                # read through the digest of a hashing(path) block, if any (io/_digest.py)
                self._f = hashing_file_for(self.path, open(self.path, "rb"))  # type: ignore[assignment]
            except FileNotFoundError as err:
                raise MissingFileError("does not exist", path=self.path) from err
            except IsADirectoryError as err:
                raise CorruptFileError(
                    "is a directory, expected an MCAP file", path=self.path
                ) from err
        try:
            with _unexpected_as_corrupt(self.path):
                self._open()
        except CorruptFileError as err:
            if salvage or not getattr(err, "salvageable", True):
                self.close()
                raise
            hinted = _with_salvage_hint(err, self.path, self._f)
            self.close()
            raise hinted from err.__cause__
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> McapReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file (a hashed one once its digest is complete: io/_digest.py)."""
        if not self._owns:
            return
        if isinstance(self._f, HashingFile) and not self._f.closed:
            with contextlib.suppress(OSError):
                self._f.hexdigest()
        self._f.close()

    def _fail(self, message: str) -> CorruptFileError:
        return CorruptFileError(message, path=self.path)

    def _open(self) -> None:
        f = self._f
        self.size = os.fstat(f.fileno()).st_size
        head = f.read(8)
        if not head:
            err = self._fail("file is empty: expected an MCAP file")
            err.salvageable = False  # type: ignore[attr-defined]
            raise err
        if head != MAGIC:
            err = self._fail(
                f"not an MCAP file: it starts with {head[:8]!r}, expected the MCAP magic {MAGIC!r}"
            )
            err.salvageable = False  # type: ignore[attr-defined]
            raise err
        self.schemas: dict[int, McapSchema] = {}
        self.channels: dict[int, McapChannel] = {}
        self.statistics: McapStatistics | None = None
        self.chunk_indexes: list[_ChunkIndex] = []
        self.metadata_index: list[tuple[int, int, str]] = []
        self.summary_verified = False
        if not self.salvage:
            self._open_summary()
            return
        try:
            self._open_summary()
        except CorruptFileError as err:  # the data section may still hold complete chunks
            self.damage.append(err.message)
            self.schemas, self.channels, self.statistics = {}, {}, None
            self.chunk_indexes, self.metadata_index = [], []
            self.summary_verified = self.has_summary = False
            self.summary_start = 0
            footer = self.size - _FOOTER_SIZE - 8
            f.seek(max(footer, 0))
            intact = f.read(_FOOTER_SIZE + 8)
            closed = len(intact) == _FOOTER_SIZE + 8 and intact[-8:] == MAGIC
            self.footer_offset = footer if closed and intact[0] == Op.FOOTER else self.size
            self.data_end = self.footer_offset

    def _open_summary(self) -> None:
        f = self._f
        if self.size < 8 + _FOOTER_SIZE + 8:
            raise self._fail(
                f"file is truncated: {self.size} bytes, too short for an MCAP file with a footer"
            )
        f.seek(self.size - _FOOTER_SIZE - 8)
        tail = f.read(_FOOTER_SIZE + 8)
        if tail[-8:] != MAGIC or tail[0] != Op.FOOTER:
            raise self._fail(
                "file is truncated (or was not closed by its writer): no MCAP footer and "
                "closing magic at the end"
            )
        summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
        self.footer_offset = self.size - _FOOTER_SIZE - 8
        self.summary_start = summary_start
        self.summary_offset_start = summary_offset_start
        self.has_summary = summary_start != 0
        if summary_start and not (8 <= summary_start <= self.footer_offset):
            raise self._fail(
                f"footer points to a summary at offset {summary_start}, outside "
                f"the file of {self.size} bytes; the file is corrupt"
            )
        end = self.footer_offset
        f.seek(summary_start if summary_start else end)
        summary = f.read(end - summary_start) if summary_start else b""
        if self.validate_crcs and summary_crc:
            crc = zlib.crc32(tail[: 1 + 8 + 16], zlib.crc32(summary))
            if crc != summary_crc:
                raise self._fail(
                    f"summary CRC mismatch (stored {summary_crc:#010x}, computed "
                    f"{crc:#010x}); the file is corrupt"
                )
        self.summary_verified = bool(self.validate_crcs and summary_crc and summary_start)
        self._parse_summary(summary)
        self.data_end = summary_start if summary_start else self.footer_offset

    def _parse_summary(self, buf: bytes) -> None:
        pos = 0
        while pos < len(buf):
            if pos + 9 > len(buf):
                raise self._fail("summary section ends inside a record header")
            op = buf[pos]
            (n,) = struct.unpack_from("<Q", buf, pos + 1)
            c = _Cursor(
                buf,
                self.path,
                f"summary record at offset {self.summary_start + pos}",
                pos + 9,
                pos + 9 + n,
            )
            if c.end > len(buf):
                raise self._fail("summary section ends inside a record; the file is corrupt")
            if op == Op.SCHEMA:
                s = _parse_schema(c)
                self.schemas[s.id] = s
            elif op == Op.CHANNEL:
                ch = _parse_channel(c)
                self.channels[ch.id] = ch
            elif op == Op.STATISTICS:
                self.statistics = _parse_statistics(c)
            elif op == Op.CHUNK_INDEX:
                self.chunk_indexes.append(_parse_chunk_index(c))
            elif op == Op.METADATA_INDEX:
                self.metadata_index.append((c.u64(), c.u64(), c.string()))
            pos = c.end

    @property
    def decompression_budget(self) -> int:
        """Most uncompressed bytes this file's chunks may inflate to, in all (see
        :data:`MAX_COMPRESSION_RATIO`)."""
        return MAX_COMPRESSION_RATIO * max(0, self.data_end - 8) + DECOMPRESSION_ALLOWANCE

    def message_count_hint(self, channel_id: int) -> int | None:
        """The summary's message count of a channel, if the file can hold that many messages.

        For pre-allocation only: a count no file within :attr:`decompression_budget` could
        hold (a forged Statistics record claiming 2**40 messages) gives None, not terabytes.
        """
        if self.statistics is None:
            return None
        n = self.statistics.channel_message_counts.get(channel_id, 0)
        return n if n <= (self.decompression_budget + self.size) // _MSG_HEAD_SIZE else None

    # -- the data section walk -------------------------------------------------------------

    def scan(
        self,
        wanted: WantedFn | None = None,
        sink: Callable[[MessageBatch], None] | None = None,
        *,
        check_chunks: bool = False,
        progress: ProgressCallback | None = None,
    ) -> McapScan:
        """Walk the data section in file order.

        Parameters
        ----------
        wanted
            Called once per channel with the channel and its schema (None if schemaless or
            undefined): whether to hand its messages to ``sink`` (none if omitted).
        sink
            Called with every :class:`MessageBatch` of a wanted channel.
        check_chunks
            Decompress and CRC-check every chunk, even those the message indexes show hold
            nothing wanted.
        progress
            Called with (bytes read, bytes in the data section).

        Returns
        -------
        McapScan
            Records found and counts; the summary's statistics if any.
        """
        walk = _Walk(self, wanted, sink, progress)
        walk.check_chunks = check_chunks
        try:
            with _unexpected_as_corrupt(self.path):
                return walk.run_salvage() if self.salvage else walk.run()
        except CorruptFileError as err:
            if self.salvage or not getattr(err, "salvageable", True):
                raise
            raise _with_salvage_hint(err, self.path, self._f) from err.__cause__


class _RunningCrc:
    """The CRC of the data section, record after record, on a thread of its own when the walk
    has workers (zlib.crc32 releases the GIL): handed a megabyte or more at a time, in order."""

    def __init__(self, crc: int, threaded: bool) -> None:
        self.crc = crc
        self.parts: list[bytes] = []  # records waiting behind the thread's work, in order
        self.size = 0
        self.pool = concurrent.futures.ThreadPoolExecutor(1) if threaded else None
        self.last: concurrent.futures.Future[None] | None = None

    def add(self, head: bytes, body: bytes) -> None:
        big = self.pool is not None and len(body) >= _THREAD_MIN_BYTES
        if not big and not self.parts and (self.last is None or self.last.done()):
            self.crc = zlib.crc32(body, zlib.crc32(head, self.crc))  # here: nothing before it
            return
        self.parts += (head, body)
        self.size += len(head) + len(body)
        if self.pool is not None and (big or self.size >= 1 << 20):
            # one thread: the parts are summed in the order they were handed on
            self.last = self.pool.submit(self._update, self.parts)
            self.parts, self.size = [], 0

    def _update(self, parts: list[bytes]) -> None:
        crc = self.crc
        for part in parts:
            crc = zlib.crc32(part, crc)
        self.crc = crc

    def value(self) -> int:
        """The CRC of every record added (waits for the thread)."""
        self.close()
        self._update(self.parts)
        self.parts, self.size = [], 0
        return self.crc

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None


@dataclass(eq=False, slots=True)
class _ChunkJob:
    """One chunk of a walk between :meth:`_Walk.prepare` and :meth:`_Walk.finish`."""

    pos: int
    where: str
    compression: str
    usize: int
    ucrc: int
    packed: memoryview | None  # the compressed records; None: nothing (more) to decompress
    fast: bool
    offsets: dict[int, npt.NDArray[np.uint64]]
    counts: list[tuple[int, int, int, int]]
    future: concurrent.futures.Future[bytes | memoryview] | None = None
    batches: list[MessageBatch] = field(default_factory=list)  # gathered with the inflating

    @property
    def needs_data(self) -> bool:
        return self.packed is not None


class _Walk:
    """One pass over a file's data section (see :meth:`McapReader.scan`)."""

    def __init__(
        self,
        reader: McapReader,
        wanted: WantedFn | None,
        sink: Callable[[MessageBatch], None] | None,
        progress: ProgressCallback | None,
    ) -> None:
        self.r = reader
        self.path = reader.path
        self.wanted_fn = wanted if sink is not None else None
        self.sink = sink
        self.progress = progress
        self.out = McapScan(has_summary=reader.has_summary, statistics=reader.statistics)
        # Channels defined in the summary are known before the first message: with them and
        # message indexes we can skip chunks and gather without scanning records.
        self.out.channels.update(reader.channels)
        self.out.schemas.update(reader.schemas)
        self.known_upfront = bool(reader.channels)
        self.check_chunks = False
        self.pending_counts: list[tuple[int, int, int, int]] = []  # of the chunk being read
        self.budget = reader.decompression_budget
        self.declared = 0  # uncompressed bytes of the chunks decompressed so far
        self.chunk_starts: set[int] = set()  # offsets of the chunks read
        self.chunk_pos = 0
        self.staged: list[MessageBatch] = []  # batches of chunks read, not yet handed on
        self.n_staged = 0
        self._wanted: dict[int, bool] = {}
        self.channel_index: dict[int, int] = {}
        self.total = 0
        self.pending: list[tuple[int, int, int, int, bytes]] = []  # top-level messages
        self.jobs: deque[_ChunkJob] = deque()  # chunks read, not yet finished (file order)
        self.ahead = 0  # their uncompressed bytes
        self.ahead_bytes = min(_AHEAD_BYTES, max(0, reader.data_end - 8) // 2)
        self.pool: concurrent.futures.ThreadPoolExecutor | None = None
        self.crc: _RunningCrc | None = None  # of the data section (the walk of run())

    def wanted(self, cid: int) -> bool:
        got = self._wanted.get(cid)
        if got is None:
            ch = self.out.channels.get(cid)
            got = bool(
                ch is not None
                and self.wanted_fn is not None
                and self.wanted_fn(ch, self.out.schemas.get(ch.schema_id))
            )
            self._wanted[cid] = got
        return got

    def fail(self, message: str) -> CorruptFileError:
        return CorruptFileError(message, path=self.path)

    def count(self, cid: int, n: int, start: int, end: int) -> None:
        if n == 0:
            return
        o = self.out
        o.message_counts[cid] = o.message_counts.get(cid, 0) + n
        span = o.channel_times.get(cid)
        o.channel_times[cid] = (
            (start, end) if span is None else (min(span[0], start), max(span[1], end))
        )
        o.message_start_time = (
            start if o.message_start_time is None else min(o.message_start_time, start)
        )
        o.message_end_time = end if o.message_end_time is None else max(o.message_end_time, end)

    def run(self) -> McapScan:
        try:
            return self._run()
        except Exception:
            # a failure found reading ahead: the chunks queued before it speak first (as
            # read one after the other); a queued chunk that failed has emptied the queue
            self.drain()
            raise
        finally:
            self.stop_workers()

    def _run(self) -> McapScan:
        # channels known up front are classified before any data is read (fail fast), and
        # every channel is classified at the end, even one without messages
        for cid in list(self.out.channels):
            self.wanted(cid)
        f = self.r._f
        limit = self.r.data_end
        crc = _RunningCrc(zlib.crc32(MAGIC), DECOMPRESSION_THREADS > 0 and self.r.validate_crcs)
        self.crc = crc
        f.seek(8)
        pos = 8
        reported = 0
        chunk: list[tuple[int, bytes]] = []  # the chunk read, until its message indexes are
        indexes: dict[int, bytes] = {}
        saw_data_end = False
        while pos < limit:
            head = f.read(9)
            if len(head) < 9 or pos + 9 > limit:
                raise self.fail(f"file is truncated: the record at offset {pos} is cut off")
            op = head[0]
            (n,) = struct.unpack_from("<Q", head, 1)
            if pos + 9 + n > limit:
                raise self.fail(
                    f"file is truncated: the record at offset {pos} (opcode {op:#04x}) claims "
                    f"{n} bytes but only {limit - pos - 9} remain before the summary/footer"
                )
            if op == Op.DATA_END:
                if chunk:  # the chunk's own CRC speaks first
                    self.submit(chunk, indexes)
                    indexes = {}
                self.drain()
                body = f.read(n)
                stored = struct.unpack_from("<I", body, 0)[0] if n >= 4 else 0
                if self.r.validate_crcs and stored:
                    computed = crc.value()
                    if stored != computed:
                        raise self.fail(
                            f"data section CRC mismatch (stored {stored:#010x}, computed "
                            f"{computed:#010x}); the file is corrupt"
                        )
                    self.out.data_crc_checked = True
                saw_data_end = True
                end = pos + 9 + n
                if end < limit:
                    raise self.fail(
                        f"a DataEnd record at offset {pos} ends the data section "
                        f"{limit - end:,} bytes before its end (offset {limit}): what follows it "
                        "would be lost; the file is corrupt"
                    )
                break
            body = f.read(n)
            if len(body) < n:
                raise self.fail(f"file is truncated inside the record at offset {pos}")
            crc.add(head, body)
            if op == Op.MESSAGE_INDEX and chunk:
                if n >= 2:
                    (cid,) = struct.unpack_from("<H", body, 0)
                    indexes[cid] = body
            else:
                if chunk:
                    self.submit(chunk, indexes)
                    indexes = {}
                if op == Op.CHUNK:
                    chunk.append((pos, body))
                    body = b""  # the walk's only reference to a chunk is the queued job's
                elif op in _TOP_LEVEL_OPS:
                    self.drain()  # records between chunks take effect in file order
                    self.record(op, body, pos)
            pos += 9 + n
            if self.progress is not None and pos - reported >= 1 << 20:
                reported = pos  # at most one call per MiB read
                self.progress(pos, limit)
        if chunk:
            self.submit(chunk, indexes)
        self.drain()
        self.emit_staged()
        if self.progress is not None:
            self.progress(limit, limit)
        if not saw_data_end and pos < limit:
            raise self.fail(f"file is truncated at offset {pos}")
        self.flush()
        short = self.short_of_summary()
        if short:
            raise self.fail(short)
        for cid in list(self.out.channels):
            self.wanted(cid)
        return self.out

    def run_salvage(self) -> McapScan:
        """:meth:`run` for a damaged file: every complete, CRC-valid chunk and record is read,
        the rest is skipped and described (:class:`McapSalvage`); never raises for damage.

        The data section is mapped (not read into memory). Where the framing breaks (a cut, a
        byte missing or added), the walk resumes at the next offset that holds a plausible
        Chunk record; a DataEnd before the end of a data section bounded by a CRC-checked
        summary is stepped over.
        """
        r = self.r
        for cid in list(self.out.channels):
            self.wanted(cid)
        damage = list(r.damage)
        lost: list[LostChunk] = []
        skipped = 0
        limit = r.data_end
        if limit <= 8:
            m: bytes | mmap.mmap = b""
        else:
            if isinstance(r._f, HashingFile):  # the bytes the digest also needs: read once
                m = r._f.read_all()
            else:
                m = mmap.mmap(r._f.fileno(), 0, access=mmap.ACCESS_READ)
        buf = np.frombuffer(m, dtype=np.uint8) if limit > 8 else np.zeros(0, np.uint8)
        try:
            pos = 8
            while pos < limit:
                if pos + 9 > limit:
                    damage.append(f"the data section ends inside a record header at offset {pos}")
                    skipped += limit - pos
                    break
                op = m[pos]
                (n,) = struct.unpack_from("<Q", m, pos + 1)
                if n > limit - pos - 9:
                    what = "is cut off" if op == Op.CHUNK else "runs past the data section"
                    damage.append(
                        f"the record at offset {pos} (opcode {op:#04x}) claims {n:,} bytes, "
                        f"{limit - pos - 9:,} remain: it {what}"
                    )
                    if op == Op.CHUNK:
                        lost.append(self._lost_chunk(m, pos, limit, "cut off"))
                    nxt = _next_chunk(buf, pos + 1, limit)
                    skipped += (nxt if nxt is not None else limit) - pos
                    if nxt is None:
                        break
                    pos = nxt
                    continue
                end = pos + 9 + n
                if op == Op.DATA_END:
                    if end < limit and r.summary_verified:
                        damage.append(
                            f"a DataEnd record at offset {pos} ends the data section "
                            f"{limit - end:,} bytes early; read on past it"
                        )
                        pos = end
                        continue
                    break
                body = bytes(m[pos + 9 : end])
                if op == Op.CHUNK:
                    try:
                        self.chunk(pos, body, {})
                    except CorruptFileError as err:
                        damage.append(err.message)
                        lost.append(self._lost_chunk(m, pos, limit, err.message))
                elif op in _TOP_LEVEL_OPS:
                    try:
                        self.record(op, body, pos)
                    except CorruptFileError as err:
                        damage.append(err.message)
                        skipped += 9 + n
                pos = end
            self.emit_staged()
            self.flush()
        finally:
            buf = np.zeros(0, np.uint8)  # drop the view before closing the map
            if not isinstance(m, bytes):
                with contextlib.suppress(BufferError):  # a view kept by a traceback: GC closes
                    m.close()
        if r.summary_verified or r.chunk_indexes:
            read = self.chunk_starts | {c.offset for c in lost}
            for ci in r.chunk_indexes:
                if ci.chunk_start_offset not in read:
                    lost.append(
                        LostChunk(
                            ci.chunk_start_offset, "not reached", ci.message_start_time,
                            ci.message_end_time,
                        )
                    )  # fmt: skip
        stats = r.statistics
        self.out.salvage = McapSalvage(
            damage=tuple(damage),
            chunks_read=self.out.chunk_count,
            lost_chunks=tuple(sorted(lost, key=lambda c: c.offset)),
            chunks_listed=len(r.chunk_indexes) if r.chunk_indexes else None,
            listed_counts=dict(stats.channel_message_counts) if stats is not None else None,
            bytes_skipped=skipped,
        )
        for cid in list(self.out.channels):
            self.wanted(cid)
        return self.out

    def _lost_chunk(self, m: bytes | mmap.mmap, pos: int, limit: int, reason: str) -> LostChunk:
        """A lost chunk, with the time range of its header if the header is there."""
        if pos + 9 + 16 <= limit:
            start, end = struct.unpack_from("<QQ", m, pos + 9)
            return LostChunk(pos, reason, int(start), int(end))
        return LostChunk(pos, reason)

    def short_of_summary(self) -> str:
        """What the data section lacks of what its CRC-checked summary lists ("" if nothing).

        A summary without a CRC is only a hint (a writer may get its counts wrong); one whose
        CRC matched was written with the file, and a data section holding fewer chunks or
        messages than it lists lost them (an early DataEnd, a spliced file).
        """
        r = self.r
        if not r.summary_verified:
            return ""
        missing = [c for c in r.chunk_indexes if c.chunk_start_offset not in self.chunk_starts]
        stats = r.statistics
        short: list[str] = []
        if stats is not None:
            for cid in sorted(stats.channel_message_counts):
                want = stats.channel_message_counts[cid]
                got = self.out.message_counts.get(cid, 0)
                if got < want:
                    ch = self.out.channels.get(cid)
                    topic = ch.topic if ch is not None else f"channel {cid}"
                    short.append(f"{got:,} of {want:,} messages on {topic}")
        if not missing and not short:
            return ""
        listed = len(r.chunk_indexes)
        found = listed - len(missing)
        return (
            "the data section holds less than the file's CRC-checked summary lists: "
            + ", ".join([f"{found:,} of {listed:,} chunks", *short])
            + "; the file is corrupt or was cut short"
        )

    # -- records ---------------------------------------------------------------------------

    def record(self, op: int, body: bytes, pos: int, in_chunk: str = "") -> None:
        where = f"record at offset {pos}{in_chunk}"
        c = _Cursor(body, self.path, where)
        o = self.out
        if op == Op.HEADER:
            o.profile, o.library = c.string(), c.string()
        elif op == Op.SCHEMA:
            s = _parse_schema(c)
            o.schemas.setdefault(s.id, s)
        elif op == Op.CHANNEL:
            ch = _parse_channel(c)
            if ch.id not in o.channels:
                o.channels[ch.id] = ch
        elif op == Op.MESSAGE:
            cid, seq, log, pub = c.u16(), c.u32(), c.u64(), c.u64()
            if cid not in o.channels:
                raise self.fail(
                    f"{where}: message on channel {cid}, which has no Channel record before it"
                )
            self.count(cid, 1, log, log)
            if self.wanted(cid):
                self.pending.append((cid, seq, log, pub, body[_MSG_FIXED:]))
                if len(self.pending) >= 65536:
                    self.flush()
        elif op == Op.METADATA:
            name = c.string()
            o.metadata.append((name, c.str_map()))
        elif op == Op.ATTACHMENT:
            log, create = c.u64(), c.u64()
            name, media = c.string(), c.string()
            size = c.u64()
            o.attachments.append(McapAttachmentInfo(name, media, log, create, size))

    def flush(self) -> None:
        """Hand top-level (unchunked) messages to the sink, one batch per channel and length."""
        if not self.pending or self.sink is None:
            self.pending = []
            return
        pend, self.pending = self.pending, []
        cids = np.array([p[0] for p in pend], dtype=np.int64)
        lens = np.array([len(p[4]) for p in pend], dtype=np.int64)
        order0 = self.total
        self.total += len(pend)
        for cid in np.unique(cids).tolist():
            sel = np.flatnonzero(cids == cid)
            base = self.channel_index.get(cid, 0)
            self.channel_index[cid] = base + sel.size
            for length in np.unique(lens[sel]).tolist():
                s2 = sel[lens[sel] == length]
                data = np.frombuffer(b"".join(pend[i][4] for i in s2.tolist()), dtype=np.uint8)
                self.sink(
                    MessageBatch(
                        channel_id=cid,
                        index=base + np.searchsorted(sel, s2).astype(np.int64),
                        order=order0 + s2.astype(np.int64),
                        sequence=np.array([pend[i][1] for i in s2], dtype=np.uint32),
                        log_time=np.array([pend[i][2] for i in s2], dtype=np.uint64),
                        publish_time=np.array([pend[i][3] for i in s2], dtype=np.uint64),
                        data=data.reshape(s2.size, length),
                    )
                )

    # -- chunks ----------------------------------------------------------------------------

    def chunk(self, pos: int, body: bytes, indexes: dict[int, bytes]) -> None:
        """Read one chunk whole, here and now (the salvaging walk)."""
        job = self.prepare(pos, body, indexes)
        self.finish(job, self.inflate(job) if job.needs_data else None)

    def submit(self, held: list[tuple[int, bytes]], indexes: dict[int, bytes]) -> None:
        """Queue one chunk: decompressed on a worker thread (zstd, lz4 and the CRC release the
        GIL), finished (scanned, gathered, handed on) here in file order, at most
        :data:`_AHEAD` chunks or :data:`_AHEAD_BYTES` uncompressed bytes ahead, and no more
        uncompressed bytes than half the data section. The chunk is taken out of ``held``:
        once inflated, its compressed bytes are let go of."""
        pos, body = held.pop()
        try:
            job = self.prepare(pos, body, indexes)
        except Exception:
            if not self.jobs:
                raise
            self.drain()  # the chunks before it speak first, and may define what it names
            job = self.prepare(pos, body, indexes)
        del body
        threaded = job.needs_data and DECOMPRESSION_THREADS > 0 and job.usize >= _THREAD_MIN_BYTES
        if not threaded and not self.jobs:  # nothing ahead of it (a flood of tiny chunks)
            self.finish(job, self.inflate(job) if job.needs_data else None)
            return
        if threaded:
            if self.pool is None:
                self.pool = concurrent.futures.ThreadPoolExecutor(
                    DECOMPRESSION_THREADS, thread_name_prefix="mcap-inflate"
                )
            job.future = self.pool.submit(self.inflate, job)
        self.jobs.append(job)
        self.ahead += job.usize
        while self.jobs and (len(self.jobs) > _AHEAD or self.ahead > self.ahead_bytes):
            self.finish_next()

    def finish_next(self) -> None:
        job = self.jobs.popleft()
        self.ahead -= job.usize
        try:
            data: bytes | memoryview | None = None
            if job.future is not None:
                data = job.future.result()
            elif job.needs_data:
                data = self.inflate(job)
            self.finish(job, data)
        except BaseException:
            self.stop_workers()  # the chunks after a failed one are not read
            raise

    def drain(self) -> None:
        """Finish every queued chunk, in file order (the first to fail raises)."""
        while self.jobs:
            self.finish_next()

    def stop_workers(self) -> None:
        """Forget the queued chunks (after an error) and stop the worker threads."""
        if self.crc is not None:
            self.crc.close()
        for job in self.jobs:
            if job.future is not None:
                job.future.cancel()
        self.jobs.clear()
        self.ahead = 0
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None

    def prepare(self, pos: int, body: bytes, indexes: dict[int, bytes]) -> _ChunkJob:
        """What reading a chunk needs, checked in file order: its header, its message indexes
        (the fast path: what is wanted, where), and the decompression budget."""
        where = f"chunk at offset {pos}"
        c = _Cursor(body, self.path, where)
        _start, _end, usize, ucrc = c.u64(), c.u64(), c.u64(), c.u32()
        compression = c.string()
        clen = c.u64()
        c._take(clen)
        # what the chunk holds is counted once it has been read whole (salvage drops a chunk
        # that fails half-way, and nothing of it may reach the counts or the sink)
        counts: list[tuple[int, int, int, int]] = []
        fast = bool(indexes) and self.known_upfront
        offsets: dict[int, npt.NDArray[np.uint64]] = {}
        if fast:
            for cid, rec in indexes.items():
                ic = _Cursor(rec, self.path, f"message index after the {where}")
                ic.u16()
                nbytes = ic.u32()
                at = ic._take(nbytes)
                if nbytes % 16:
                    raise self.fail(
                        f"message index after the {where}: {nbytes} bytes is not "
                        "a whole number of (log_time, offset) pairs"
                    )
                pairs = np.frombuffer(rec, dtype="<u8", count=nbytes // 8, offset=at)
                pairs = pairs.reshape(-1, 2)
                if cid not in self.out.channels:
                    raise self.fail(
                        f"message index after the {where} names channel {cid}, "
                        "which the file does not define"
                    )
                if pairs.shape[0]:
                    t = pairs[:, 0]
                    counts.append((cid, pairs.shape[0], int(t.min()), int(t.max())))
                if self.wanted(cid) and pairs.shape[0]:
                    offs = pairs[:, 1]  # sorted already, as writers write them
                    offsets[cid] = offs if (offs[1:] >= offs[:-1]).all() else np.sort(offs)
            if not offsets and not self.check_chunks:
                return _ChunkJob(pos, where, compression, 0, 0, None, fast, offsets, counts)
        if compression:
            if usize > self.budget - self.declared:
                data_bytes = self.r.data_end - 8
                raise self.fail(
                    f"{where}: declares {usize:,} bytes uncompressed from {clen:,} bytes of "
                    f"{compression}; with the chunks before it the file would inflate to more "
                    f"than {MAX_COMPRESSION_RATIO} times its {data_bytes:,}-byte data section "
                    f"(+{DECOMPRESSION_ALLOWANCE >> 20} MiB): refused unread as a likely "
                    "decompression bomb"
                )
            self.declared += usize
        # a memoryview: the compressed bytes are not copied out of the record
        packed = memoryview(body)[c.pos - clen : c.pos]
        return _ChunkJob(pos, where, compression, usize, ucrc, packed, fast, offsets, counts)

    def inflate(self, job: _ChunkJob) -> bytes | memoryview:
        """Decompress a chunk and check its CRC, and gather what its message indexes point at
        (on a worker thread: touches only ``job``)."""
        packed, job.packed = job.packed, None  # the compressed bytes go once inflated
        assert packed is not None
        data = _decompress(job.compression, packed, job.usize, self.path, job.where)
        del packed
        if self.r.validate_crcs and job.ucrc:
            got = zlib.crc32(data)
            if got != job.ucrc:
                raise self.fail(
                    f"{job.where}: CRC mismatch (stored {job.ucrc:#010x}, computed "
                    f"{got:#010x}); the chunk is corrupt"
                )
        if job.fast and job.offsets and self.sink is not None:
            job.batches = self.gather(np.frombuffer(data, dtype=np.uint8), job.offsets, job.where)
        return data

    def finish(self, job: _ChunkJob, data: bytes | memoryview | None) -> None:
        """Scan or gather a chunk read whole, and count it and hand its batches on."""
        pos, offsets = job.pos, job.offsets
        self.pending_counts = job.counts
        self.chunk_pos = pos
        if data is None:
            self.commit_chunk(job.compression, [])
            return
        if not job.fast and len(data) < _SMALL_CHUNK:
            small = self.scan_small_chunk(data, pos)
            self.commit_chunk(job.compression, [])
            self.pending.extend(small)
            if len(self.pending) >= _STAGED:
                self.flush()
            return
        batches = job.batches
        if not job.fast:
            offsets = self.scan_chunk(data, pos)
            if offsets and self.sink is not None:
                batches = self.gather(np.frombuffer(data, dtype=np.uint8), offsets, job.where)
        self.commit_chunk(job.compression, batches, detach=job.usize >= _THREAD_MIN_BYTES)

    def commit_chunk(
        self, compression: str, batches: list[MessageBatch], detach: bool = False
    ) -> None:
        """Count a chunk read whole and hand its batches on (numbered in file order).

        ``detach``: the batches that wait to be merged with others are copied out of the chunk
        (a few biopsy events would otherwise keep a whole decompressed chunk alive).
        """
        self.chunk_starts.add(self.chunk_pos)
        self.out.chunk_count += 1
        name = compression or "none"
        self.out.compressions[name] = self.out.compressions.get(name, 0) + 1
        for cid, n, start, end in self.pending_counts:
            self.count(cid, n, start, end)
        self.pending_counts = []
        if not batches:
            return
        self.flush()  # messages before these in the file are numbered first
        base_order = self.total
        per_channel: dict[int, int] = {}
        widths: dict[int, set[int]] = {}
        for b in batches:
            per_channel[b.channel_id] = per_channel.get(b.channel_id, 0) + b.index.size
            widths.setdefault(b.channel_id, set()).add(b.data.shape[1])
        # a channel of one payload length, with enough messages in the chunk, goes to the sink
        # in the runs gather cut it into (views of the chunk), without merging
        direct = {c for c, k in per_channel.items() if k >= _STAGED_BELOW and len(widths[c]) == 1}
        for b in batches:
            base = self.channel_index.get(b.channel_id, 0)
            placed = MessageBatch(
                channel_id=b.channel_id,
                index=base + b.index,
                order=base_order + b.order,
                sequence=b.sequence,
                log_time=b.log_time,
                publish_time=b.publish_time,
                data=b.data,
            )
            if self.sink is not None and (b.index.size >= _STAGED_BELOW or b.channel_id in direct):
                self.sink(placed)  # big enough for the decoders: no merging copy
            elif detach:
                copies = {f: getattr(b, f).copy() for f in _BATCH_VIEWS}
                self.staged.append(replace(placed, **copies))
            else:
                self.staged.append(placed)
        for cid, k in per_channel.items():
            self.channel_index[cid] = self.channel_index.get(cid, 0) + k
        self.total += sum(per_channel.values())
        self.n_staged += sum(per_channel.values())
        if self.n_staged >= _STAGED or len(self.staged) >= 256:
            self.emit_staged()

    def emit_staged(self) -> None:
        """Hand the staged batches to the sink, merged by channel and payload length (many
        small chunks make a few batches: the decoders' cost is per batch, not per chunk)."""
        staged, self.staged, self.n_staged = self.staged, [], 0
        if not staged or self.sink is None:
            return
        groups: dict[tuple[int, int], list[MessageBatch]] = {}
        for b in staged:
            groups.setdefault((b.channel_id, b.data.shape[1]), []).append(b)
        for (cid, _), bs in groups.items():
            if len(bs) == 1:
                self.sink(bs[0])
                continue
            self.sink(
                MessageBatch(
                    channel_id=cid,
                    index=np.concatenate([b.index for b in bs]),
                    order=np.concatenate([b.order for b in bs]),
                    sequence=np.concatenate([b.sequence for b in bs]),
                    log_time=np.concatenate([b.log_time for b in bs]),
                    publish_time=np.concatenate([b.publish_time for b in bs]),
                    data=np.concatenate([b.data for b in bs]),
                )
            )

    def scan_chunk(self, data: bytes | memoryview, pos: int) -> dict[int, npt.NDArray[np.uint64]]:
        """Scan a chunk's records (vectorised): returns the wanted messages' offsets."""
        where = f"chunk at offset {pos}"
        buf = np.frombuffer(data, dtype=np.uint8)
        starts = _record_starts(data, self.path, where)
        if starts.size == 0:
            return {}
        ops = buf[starts]
        is_msg = ops == Op.MESSAGE
        msg_at = starts[is_msg]
        short = _u64_at(buf, msg_at + 1) < _MSG_FIXED
        if short.any():
            at = int(msg_at[np.argmax(short)])
            raise self.fail(f"{where}: message record at {at} is too short")
        # the few other records a chunk holds (schemas, channels), in order, in Python; other
        # opcodes are skipped (MCAP readers ignore the records they do not know)
        other = starts[np.isin(ops, _PARSED_OPS)]
        if other.size > _MAX_PARSED_RECORDS:
            raise self.fail(
                f"{where}: {other.size:,} schema, channel or other non-message records, more "
                f"than {_MAX_PARSED_RECORDS:,}; the chunk is corrupt"
            )
        known = set(self.out.channels)
        defined: dict[int, int] = {}
        for at in other.tolist():
            op = int(buf[at])
            (n,) = struct.unpack_from("<Q", data, at + 1)
            self.record(op, bytes(data[at + 9 : at + 9 + n]), at, f" in the {where}")
            if op == Op.CHANNEL:
                for cid in self.out.channels.keys() - known - defined.keys():
                    defined[cid] = at
        if msg_at.size == 0:
            return {}
        cids = _u16_at(buf, msg_at + 9)
        logs = _u64_at(buf, msg_at + 15)
        found: dict[int, npt.NDArray[np.uint64]] = {}
        first_bad: int | None = None
        for cid in np.unique(cids).tolist():
            sel = np.flatnonzero(cids == cid)
            if cid not in known:
                since = defined.get(cid)
                early = sel if since is None else sel[msg_at[sel] < since]
                if early.size:
                    at0 = int(msg_at[early[0]])
                    first_bad = at0 if first_bad is None else min(first_bad, at0)
                    continue
            found[cid] = msg_at[sel].astype(np.uint64)
            t = logs[sel]
            self.pending_counts.append((cid, sel.size, int(t.min()), int(t.max())))
        if first_bad is not None:
            cid = int(cids[np.searchsorted(msg_at, first_bad)])
            raise self.fail(
                f"{where}: message on channel {cid}, which has no Channel record before it"
            )
        return {cid: off for cid, off in found.items() if self.wanted(cid)}

    def scan_small_chunk(
        self, data: bytes | memoryview, pos: int
    ) -> list[tuple[int, int, int, int, bytes]]:
        """:meth:`scan_chunk` of a chunk of a few records, in a Python loop (numpy's per-call
        overhead would dominate: a file of many tiny chunks); returns the wanted messages as
        top-level messages are kept, ``(channel, sequence, log, publish, payload)``."""
        found: list[tuple[int, int, int, int, bytes]] = []
        times: dict[int, list[int]] = {}
        at = 0
        size = len(data)
        unpack = struct.unpack_from
        while at < size:
            if at + 9 > size:
                raise self.fail(
                    f"chunk at offset {pos}: a record header is cut off at "
                    f"{at}; the chunk is corrupt"
                )
            op = data[at]
            (n,) = unpack("<Q", data, at + 1)
            if n > size - at - 9:
                raise self.fail(
                    f"chunk at offset {pos}: the record at {at} claims {n} bytes, "
                    f"{size - at - 9} remain; the chunk is corrupt"
                )
            if op == Op.MESSAGE:
                if n < _MSG_FIXED:
                    raise self.fail(f"chunk at offset {pos}: message record at {at} is too short")
                cid, log = unpack("<H", data, at + 9)[0], unpack("<Q", data, at + 15)[0]
                if cid not in self.out.channels:
                    raise self.fail(
                        f"chunk at offset {pos}: message on channel {cid}, which "
                        "has no Channel record before it"
                    )
                times.setdefault(cid, []).append(log)
                if self.wanted(cid):
                    seq, pub = unpack("<I", data, at + 11)[0], unpack("<Q", data, at + 23)[0]
                    found.append((cid, seq, log, pub, bytes(data[at + 31 : at + 9 + n])))
            elif op in _TOP_LEVEL_OPS:
                self.record(
                    op, bytes(data[at + 9 : at + 9 + n]), at, f" in the chunk at offset {pos}"
                )
            at += 9 + n
        for cid, t in times.items():
            self.pending_counts.append((cid, len(t), min(t), max(t)))
        return found

    def gather(
        self, buf: npt.NDArray[np.uint8], offsets: dict[int, npt.NDArray[np.uint64]], where: str
    ) -> list[MessageBatch]:
        """The wanted messages of one chunk as batches (index and order counted in the chunk)."""
        size = buf.shape[0]
        all_off = np.concatenate(list(offsets.values()))
        rank = np.arange(all_off.size, dtype=np.int64)
        if len(offsets) > 1:  # file order across channels
            rank[np.argsort(all_off, kind="stable")] = rank.copy()
        k0 = 0
        out: list[MessageBatch] = []
        for cid, off_all in offsets.items():
            k = off_all.size
            ranks_all = rank[k0 : k0 + k]
            k0 += k
            if int(off_all[-1]) + _MSG_HEAD_SIZE > size:
                raise self.fail(f"{where}: a message index points past the end of the chunk")
            # runs at a constant stride are views of the chunk; one gathered copy otherwise
            runs = _stride_runs(off_all.astype(np.int64), _RUN_LEAST) or [slice(None)]
            hdrs = [
                _rows_at(buf, off_all[r].astype(np.intp), _MSG_HEAD_SIZE).view(_MSG_HEAD)[:, 0]
                for r in runs
            ]
            if any((h["op"] != Op.MESSAGE).any() or (h["ch"] != cid).any() for h in hdrs):
                raise self.fail(
                    f"{where}: the message index of channel {cid} points at a "
                    "record that is not one of its messages; the file is corrupt"
                )
            plens = [h["len"].astype(np.int64) - _MSG_FIXED for h in hdrs]
            for r, plen in zip(runs, plens, strict=True):
                if (plen < 0).any() or (
                    off_all[r].astype(np.int64) + 9 + plen + _MSG_FIXED > size
                ).any():
                    raise self.fail(f"{where}: a message record runs past the end of the chunk")
            index_all = np.arange(k, dtype=np.int64)
            for r, hdr, plen in zip(runs, hdrs, plens, strict=True):
                off, index, ranks = off_all[r], index_all[r], ranks_all[r]
                uniform = bool((plen == plen[0]).all())
                lengths = [int(plen[0])] if uniform else np.unique(plen).tolist()
                for length in lengths:
                    sel = slice(None) if uniform else np.flatnonzero(plen == length)
                    starts = off[sel].astype(np.intp) + _MSG_HEAD_SIZE
                    data = _rows_at(buf, starts, length)
                    h = hdr[sel]
                    out.append(
                        MessageBatch(
                            channel_id=cid,
                            index=index[sel],
                            order=ranks[sel],
                            sequence=h["seq"],  # views of the chunk, like the payloads
                            log_time=h["log"],
                            publish_time=h["pub"],
                            data=data,
                        )
                    )
        return out


# -- the writer ------------------------------------------------------------------------------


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
