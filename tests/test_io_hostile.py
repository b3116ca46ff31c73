"""Hostile and damaged containers: bombs, forged counts, early ends (issue 9, items 2, 4-6).

The files are built byte by byte by tests/_hostile.py; benchmarks/bench_hostile.py runs the
full-size versions and prints their time and peak memory.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io import describe_file, read_session, validate_file, write_session
from fulcrum_analysis.io.mcap import McapReader, Op
from fulcrum_analysis.io.mcap._parse import _record_starts
from tests import _hostile
from tests.test_io_fuzz import small_session


def refusal(path: Path) -> str:
    """The one-line refusal of read_session, which validate reports word for word."""
    with pytest.raises(CorruptFileError) as info:
        read_session(path)
    assert str(info.value).startswith(f"{path}: ")
    assert validate_file(path).problems[0] == info.value.message
    return info.value.message


def chunked(tmp_path: Path) -> tuple[bytes, list[int]]:
    """A session of 60 samples in several chunks, and the chunks' offsets."""
    good = tmp_path / "good.mcap"
    write_session(small_session(), good, compression="none", chunk_size=1500)
    with McapReader(good) as r:
        offsets = [c.chunk_start_offset for c in r.chunk_indexes]
    assert len(offsets) >= 3
    return good.read_bytes(), offsets


# -- item 2: an early end of the data section ---------------------------------------------


def test_a_stray_data_end_is_refused_not_read_as_the_end(tmp_path: Path) -> None:
    data, offsets = chunked(tmp_path)
    at = offsets[1]
    bad = bytearray(data)
    bad[at : at + 13] = struct.pack("<BQI", Op.DATA_END, 4, 0)  # no CRC: nothing to mismatch
    path = tmp_path / "stray.mcap"
    path.write_bytes(bytes(bad))
    with McapReader(path) as r:
        data_end = r.data_end
    n = small_session().n_samples  # the chunk the DataEnd overwrote held 7 poses and 8 tips
    assert refusal(path) == (
        f"a DataEnd record at offset {at} ends the data section {data_end - at - 13:,} bytes "
        f"before its end (offset {data_end}): what follows it would be lost; the file is corrupt"
        f"; --salvage would recover {len(offsets) - 1} complete chunks of {len(offsets)}: "
        f"{n - 7 + n - 8 + 1} messages ({n - 7} on /probe/pose, {n - 8} on /probe/tip, 1 on "
        "/biopsy/events) over 0.059 s of log time"
    )


def test_a_data_section_shorter_than_its_summary_is_refused(tmp_path: Path) -> None:
    # the data section stops after the first chunk, the (CRC-valid) summary lists them all
    data, offsets = chunked(tmp_path)
    foot = len(data) - 8 - 29
    summary_start, summary_offset_start = struct.unpack_from("<QQ", data, foot + 9)
    cut = offsets[1]
    head = data[:cut] + _hostile.rec(Op.DATA_END, struct.pack("<I", 0))
    shift = summary_start - len(head)
    summary = data[summary_start:foot]
    new_foot = struct.pack("<BQQQ", Op.FOOTER, 20, len(head), summary_offset_start - shift)
    crc = zlib.crc32(new_foot, zlib.crc32(summary))
    path = tmp_path / "short.mcap"
    path.write_bytes(head + summary + new_foot + struct.pack("<I", crc) + data[-8:])
    with McapReader(tmp_path / "good.mcap") as r:
        stats = r.statistics
    assert stats is not None
    n_pose, n_tip, n_ev = (stats.channel_message_counts[c] for c in (1, 2, 3))
    full = describe_file(tmp_path / "good.mcap")
    assert [c.message_count for c in full.channels] == [n_pose, n_tip, n_ev]
    # what the first chunk holds (uncompressed: its records follow the 49-byte chunk header)
    body = data[
        offsets[0] + 49 : offsets[0] + 49 + struct.unpack_from("<Q", data, offsets[0] + 25)[0]
    ]
    chans = [body[at + 9] for at in _record_starts(body, "", "").tolist() if body[at] == Op.MESSAGE]
    kept = [chans.count(c) for c in (1, 2, 3)]
    short = [
        f"{k} of {n} messages on {topic}"
        for k, n, topic in zip(
            kept, (n_pose, n_tip, n_ev), ("/probe/pose", "/probe/tip", "/biopsy/events"),
            strict=True,
        )
        if k < n
    ]  # fmt: skip
    assert len(short) >= 2
    assert refusal(path) == (
        f"the data section holds less than the file's CRC-checked summary lists: 1 of "
        f"{len(offsets)} chunks, {', '.join(short)}; the file is corrupt or was cut short"
        f"; --salvage would recover 1 complete chunk of {len(offsets)}: {sum(kept)} messages "
        f"({kept[0]} on /probe/pose, {kept[1]} on /probe/tip, {kept[2]} on /biopsy/events) "
        "over 0.007 s of log time"
    )


# -- item 4: counts read from a file never size an allocation ------------------------------


def test_a_forged_message_count_is_refused_without_allocating_it(tmp_path: Path) -> None:
    data, _ = chunked(tmp_path)
    path = tmp_path / "forged.mcap"
    path.write_bytes(_hostile.forged_statistics(data, 2**40))
    n, k = small_session().n_samples, len(chunked(tmp_path)[1])
    assert refusal(path) == (
        "the data section holds less than the file's CRC-checked summary lists: "
        f"{k} of {k} chunks, "
        f"{n:,} of {2**40:,} messages on /probe/pose; the file is corrupt or was cut short"
        f"; --salvage would recover {k} complete chunks: {2 * n + 1} messages ({n} on "
        f"/probe/pose, {n} on /probe/tip, 1 on /biopsy/events) over 0.059 s of log time"
    )
    with McapReader(path) as r:
        assert r.message_count_hint(1) is None  # not 2**40 rows of float64


# -- item 5: decompression bombs -----------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "build"), [("zstd", _hostile.zstd_bomb), ("lz4", _hostile.lz4_bomb)]
)
def test_a_decompression_bomb_is_refused_unread(tmp_path: Path, kind: str, build: object) -> None:
    path = tmp_path / f"{kind}.mcap"
    path.write_bytes(build(256 << 20))  # type: ignore[operator]
    at = len(_hostile.head_records())
    assert refusal(path) == (
        f"chunk at offset {at}: {kind} data decompresses to more than the 100 bytes the chunk "
        "header declares; refused unread (a decompression bomb or a corrupt file)"
    )


# -- item 6: absurd ratios refused early, framing scanned vectorised -----------------------


def test_an_absurd_compression_ratio_is_refused_before_decompressing(tmp_path: Path) -> None:
    path = tmp_path / "ratio.mcap"
    path.write_bytes(_hostile.zstd_ratio_bomb(256 << 20))
    at = len(_hostile.head_records())
    with McapReader(path) as r:
        packed = r.size - at - 9 - 40 - 4 - 13 - 37  # the chunk's compressed bytes
        data_bytes = r.data_end - 8
    assert refusal(path) == (
        f"chunk at offset {at}: declares {256 << 20:,} bytes uncompressed from {packed:,} bytes "
        f"of zstd; with the chunks before it the file would inflate to more than 16 times its "
        f"{data_bytes:,}-byte data section (+16 MiB): refused unread as a likely "
        "decompression bomb"
    )


def reference_starts(data: bytes) -> list[int]:
    at, out = 0, []
    while at < len(data):
        out.append(at)
        at += 9 + struct.unpack_from("<Q", data, at + 1)[0]
    return out


@pytest.mark.parametrize("seed", range(6))
def test_vectorised_framing_finds_every_record(seed: int) -> None:
    # runs of repeating patterns (pose, tip, ...) broken at random, irregular stretches
    rng = np.random.default_rng(seed)
    sizes: list[int] = []
    while len(sizes) < 5000:
        if rng.random() < 0.5:
            pattern = rng.integers(0, 40, size=int(rng.integers(1, 5))).tolist()
            sizes += pattern * int(rng.integers(1, 300))
        else:
            sizes += rng.integers(0, 40, size=int(rng.integers(1, 60))).tolist()
    data = b"".join(struct.pack("<BQ", 0x80, n) + bytes(n) for n in sizes)
    starts = _record_starts(data, "x.mcap", "chunk")
    assert starts.tolist() == reference_starts(data)
    with pytest.raises(CorruptFileError, match="claims"):
        _record_starts(data[:-1], "x.mcap", "chunk")


def test_a_dense_unindexed_chunk_is_counted_exactly(tmp_path: Path) -> None:
    path = tmp_path / "dense.mcap"
    path.write_bytes(_hostile.dense_chunk(100_000))
    d = describe_file(path)
    assert {c.topic: c.message_count for c in d.channels} == {"/probe/pose": 0, "/noise": 100_000}
    assert (d.start_ns, d.end_ns) == (10**9, 10**9 + 99_999 * 10**6)
