"""Bytes to records: the field cursor, the record parsers, chunk framing and decompression.

Everything here works on bytes already read (a record's body, a chunk's records, a mapped data
section) and knows nothing of the file: the reader (:mod:`._reader`) and the chunk walk
(:mod:`._walk`) decide what to read. A field that runs past its record, a chunk whose framing
breaks, or compressed data that would inflate past what its header declares is a one-line
:class:`~fulcrum_analysis.errors.CorruptFileError`.

:func:`decompress` and the budget it is held to (:data:`MAX_COMPRESSION_RATIO`,
:data:`DECOMPRESSION_ALLOWANCE`) are shared with the bag readers (``io/_ros1.py``,
``io/_rosbag2.py``); :func:`rows_at` with the ROS 1 source.
"""

from __future__ import annotations

import contextlib
import struct
from array import array
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import CorruptFileError, FulcrumAnalysisError
from fulcrum_analysis.io.mcap._records import (
    McapChannel,
    McapSchema,
    McapStatistics,
    Op,
    _ChunkIndex,
)

__all__ = [
    "DECOMPRESSION_ALLOWANCE",
    "MAX_COMPRESSION_RATIO",
    "decompress",
    "rows_at",
]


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


def _parse_chunk_index(c: _Cursor) -> _ChunkIndex:
    start, end, off, length = c.u64(), c.u64(), c.u64(), c.u64()
    offsets = c.u16_u64_map()
    return _ChunkIndex(start, end, off, length, offsets, c.u64(), c.string(), c.u64(), c.u64())


#: Records walked one by one before the framing scan looks for a repeating pattern of sizes.
_WALK = 16
#: Longest repeating pattern of record sizes the framing scan looks for (pose, tip, ...).
_MAX_PERIOD = 8
#: The chunks a reader decompresses may declare at most this many uncompressed bytes per byte
#: of the file's data section (plus :data:`DECOMPRESSION_ALLOWANCE`). Recordings of poses
#: compress 1.7:1 (bench_loader) to 2.5:1 (the simulator's sessions, with their truth topics);
#: a file claiming more is a decompression bomb, refused before anything is inflated, so that
#: a 10 MB file costs at most ~180 MB of decompressed data (benchmarks/bench_hostile.py).
MAX_COMPRESSION_RATIO = 16
#: Uncompressed bytes allowed on top of the ratio (small files of very compressible chunks).
DECOMPRESSION_ALLOWANCE = 16 << 20


def _u64_at(buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[np.uint64]:
    """Little-endian u64 at each (unaligned) offset ``at`` of ``buf`` (each ``at + 8 <= size``)."""
    if at.size == 0:
        return np.zeros(0, dtype=np.uint64)
    win = np.lib.stride_tricks.sliding_window_view(buf, 8)
    return np.ascontiguousarray(win[at]).view("<u8")[:, 0].astype(np.uint64)


def _u16_at(buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian u16 at each offset ``at`` of ``buf``."""
    return buf[at].astype(np.int64) | (buf[at + 1].astype(np.int64) << 8)


def rows_at(buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.intp], length: int) -> np.ndarray:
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


def decompress(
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
