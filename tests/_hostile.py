"""Hostile MCAP files built byte by byte: decompression bombs, forged counts, record floods.

Used by tests/test_io_hostile.py (small versions, exact messages) and by
benchmarks/bench_hostile.py (full-size versions, time and peak memory).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable

import numpy as np

from fulcrum_analysis.io import _cdr, _schemas
from fulcrum_analysis.io.mcap import MAGIC, Op

POSE_TEXT = _schemas.full_text(_schemas.POSE_STAMPED).encode()


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def rec(op: int, body: bytes) -> bytes:
    """One MCAP record."""
    return struct.pack("<BQ", op, len(body)) + body


def head_records() -> bytes:
    """Magic, header, the pose schema and channel (id 1), and a session metadata record."""
    schema = struct.pack("<H", 1) + _s(_schemas.POSE_STAMPED) + _s("ros2msg")
    schema += struct.pack("<I", len(POSE_TEXT)) + POSE_TEXT
    channel = struct.pack("<HH", 1, 1) + _s("/probe/pose") + _s("cdr") + struct.pack("<I", 0)
    meta = _s("fulcrum_analysis.session")
    pairs = b"".join(_s(k) + _s(v) for k, v in (("patient_id", "H"), ("source", "lab")))
    meta += struct.pack("<I", len(pairs)) + pairs
    return (
        MAGIC
        + rec(Op.HEADER, _s("ros2") + _s("hostile"))
        + rec(Op.SCHEMA, schema)
        + rec(Op.CHANNEL, channel)
        + rec(Op.METADATA, meta)
    )


def chunk_record(packed: bytes, compression: str, usize: int, crc: int = 0) -> bytes:
    """A Chunk record holding ``packed`` (compressed as ``compression``), declaring ``usize``."""
    body = struct.pack("<QQQI", 0, 0, usize, crc) + _s(compression)
    return rec(Op.CHUNK, body + struct.pack("<Q", len(packed)) + packed)


def finish(data: bytes) -> bytes:
    """DataEnd (no CRC) and a footer without summary."""
    return data + rec(Op.DATA_END, struct.pack("<I", 0)) + footer(0, 0, 0)


def footer(summary_start: int, summary_offset_start: int, crc: int) -> bytes:
    return struct.pack("<BQQQI", Op.FOOTER, 20, summary_start, summary_offset_start, crc) + MAGIC


def zstd_zeros(n: int, *, write_size: bool = True) -> bytes:
    """A zstd frame of ``n`` zero bytes (stating its size when ``write_size``), streamed."""
    import io

    import zstandard

    out = io.BytesIO()
    cctx = zstandard.ZstdCompressor(level=3, write_content_size=write_size)
    block = bytes(1 << 24)
    with cctx.stream_writer(out, size=n if write_size else -1, closefd=False) as w:
        left = n
        while left:
            w.write(block[: min(left, len(block))])
            left -= min(left, len(block))
    return out.getvalue()


def lz4_zeros(n: int) -> bytes:
    """An lz4 frame of ``n`` zero bytes (stating its size), streamed."""
    import lz4.frame

    block = bytes(1 << 24)
    with lz4.frame.LZ4FrameCompressor() as c:
        parts = [c.begin(source_size=n)]
        left = n
        while left:
            parts.append(c.compress(block[: min(left, len(block))]))
            left -= min(left, len(block))
        parts.append(c.flush())
    return b"".join(parts)


def zstd_bomb(n: int) -> bytes:
    """A chunk that declares 100 bytes and holds ``n`` zero bytes (the frame says ``n``)."""
    return finish(head_records() + chunk_record(zstd_zeros(n), "zstd", 100))


def lz4_bomb(n: int) -> bytes:
    """The lz4 equivalent of :func:`zstd_bomb`."""
    return finish(head_records() + chunk_record(lz4_zeros(n), "lz4", 100))


def zstd_ratio_bomb(n: int) -> bytes:
    """A chunk that honestly declares ``n`` zero bytes, from a few KB of zstd."""
    return finish(head_records() + chunk_record(zstd_zeros(n), "zstd", n))


def pose_payload(k: int) -> np.ndarray:
    """(k, P) uint8 valid PoseStamped payloads, 1 ms apart, 0.1 m from the base."""
    stamp = 10**9 + np.arange(k, dtype=np.int64) * 10**6
    pos = np.tile([0.1, 0.0, 0.0], (k, 1))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (k, 1))
    return _cdr.encode_pose_stamped(stamp, pos, quat, "robot_base")


def message_records(k: int, payload: np.ndarray | None = None, channel: int = 1) -> bytes:
    """``k`` Message records on ``channel``, log times 1 ms apart (payloads (k, P) or empty)."""
    p = 0 if payload is None else payload.shape[1]
    dt = np.dtype(
        [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"),
         ("pub", "<u8"), ("data", "u1", (p,))]
    )  # fmt: skip
    r = np.zeros(k, dtype=dt)
    r["op"], r["len"], r["ch"] = Op.MESSAGE, 22 + p, channel
    r["seq"] = np.arange(k, dtype=np.uint32)
    r["log"] = r["pub"] = 10**9 + np.arange(k, dtype=np.uint64) * 10**6
    if payload is not None:
        r["data"] = payload
    return r.tobytes()


def dense_chunk(k: int, *, channel: int = 2) -> bytes:
    """One honest zstd chunk of ``k`` empty messages (a dense, very compressible stream).

    Channel 2 is defined inside the chunk and is not a session topic: the reader must scan
    the unindexed chunk's framing and count its messages.
    """
    import zstandard

    chan = struct.pack("<HH", channel, 0) + _s("/noise") + _s("cdr") + struct.pack("<I", 0)
    raw = rec(Op.CHANNEL, chan) + message_records(k, channel=channel)
    packed = zstandard.ZstdCompressor(level=3).compress(raw)
    return finish(head_records() + chunk_record(packed, "zstd", len(raw), zlib.crc32(raw)))


def irregular_chunk(k: int, seed: int = 0) -> bytes:
    """One zstd chunk of ``k`` records of an unknown opcode with random lengths 0-3 and random
    contents (framing that never repeats: the record-by-record walk)."""
    import zstandard

    rng = np.random.default_rng(seed)
    lens = rng.integers(0, 4, size=k)
    size = 9 + lens
    at = np.concatenate([[0], np.cumsum(size)[:-1]])
    raw = rng.integers(0, 256, size=int(size.sum()), dtype=np.uint8)
    raw[at] = 0x80
    for k in range(8):
        raw[at + 1 + k] = (lens >> (8 * k)) & 0xFF
    packed = zstandard.ZstdCompressor(level=3).compress(raw.tobytes())
    return finish(head_records() + chunk_record(packed, "zstd", raw.size, zlib.crc32(raw)))


def chunk_flood(n_chunks: int) -> bytes:
    """``n_chunks`` tiny honest chunks of one valid pose message each."""
    body = message_records(1, pose_payload(1))
    one = chunk_record(body, "", len(body), zlib.crc32(body))
    return finish(head_records() + one * n_chunks)


def record_flood(n: int) -> bytes:
    """``n`` top-level records of an unknown opcode, 9 bytes each."""
    return finish(head_records() + rec(0x80, b"") * n)


def top_level_messages(k: int) -> bytes:
    """``k`` unchunked pose messages."""
    return finish(head_records() + message_records(k, pose_payload(k)))


def forged_statistics(good: bytes, count: int) -> bytes:
    """``good`` (a file of our writer) with the pose channel's Statistics count set to
    ``count`` and the summary CRC recomputed (a forger's file, not a damaged one)."""
    data = bytearray(good)
    foot = len(data) - 8 - 20 - 9
    summary_start = struct.unpack_from("<Q", data, foot + 9)[0]
    pos = summary_start
    while data[pos] != Op.STATISTICS:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    counts = pos + 9 + 42 + 4  # after the fixed fields and the map's byte length
    struct.pack_into("<Q", data, counts + 2, count)
    struct.pack_into("<Q", data, pos + 9, count)  # message_count too
    crc = zlib.crc32(bytes(data[summary_start : foot + 1 + 8 + 16]))
    struct.pack_into("<I", data, foot + 9 + 16, crc)
    return bytes(data)


#: name -> (builder of the full-size file, what it is), for the benchmark.
BOMBS: dict[str, tuple[Callable[[], bytes], str]] = {
    "zstd-bomb": (lambda: zstd_bomb(4 << 30), "zstd chunk declaring 100 B, frame of 4 GiB"),
    "lz4-bomb": (lambda: lz4_bomb(2 << 30), "lz4 chunk declaring 100 B, frame of 2 GiB"),
    "zstd-ratio": (lambda: zstd_ratio_bomb(1 << 30), "zstd chunk honestly declaring 1 GiB"),
    "dense-chunk": (lambda: dense_chunk(1_500_000), "zstd chunk of 1.5 M empty messages"),
    "irregular": (lambda: irregular_chunk(3_500_000), "3.5 M records of random sizes"),
    "chunk-flood": (lambda: chunk_flood(60_000), "60,000 one-message chunks"),
    "record-flood": (lambda: record_flood(1_100_000), "1.1 M top-level records"),
    "top-level": (lambda: top_level_messages(80_000), "80,000 unchunked pose messages"),
}
