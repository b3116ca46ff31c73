"""The fast reading paths hand on exactly what the plain ones do.

- rosbag2 sqlite3: the SQL-aggregate read (:func:`io.sources._rosbag2._read_sqlite`)
  against rosbags' own per-message reader, payload for payload and log time for log time, in
  rosbags' order, on bags written by rosbags: in time order, out of time order (log times that
  do not grow with the row id), with ties, with payloads of several lengths in one query's
  range, with a log time that is not an integer, and zstd-compressed per message.
- MCAP: chunks decompressed on worker threads give the same session as one after the other,
  and a corrupt chunk in the middle of the file gives the same first error.
"""

from __future__ import annotations

import sqlite3
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.io._format import norms
from fulcrum_analysis.io.mcap import McapReader
from fulcrum_analysis.io.mcap import _walk as _mcap
from fulcrum_analysis.io.sources import RawBatch, Rosbag2Source, open_source
from fulcrum_analysis.io.sources import _rosbag2 as _source
from fulcrum_analysis.session import BiopsyEvent, Session

from ._bags import TS

POSE = "geometry_msgs/msg/PoseStamped"
EVENT = "fulcrum_msgs/msg/BiopsyEvent"


def _write(path: Path, messages: list[tuple[str, int, bytes]], compress: bool = False) -> Path:
    """A rosbag2 sqlite3 folder of ``(topic, log time, payload)`` rows, in this order."""
    w = Rosbag2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    if compress:
        w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        conns = {}
        for topic, kind in (("/a", POSE), ("/b", EVENT)):
            conns[topic] = w.add_connection(topic, kind, typestore=TS)
        for topic, ns, raw in messages:
            w.write(conns[topic], ns, raw)
    return path


def _handed_on(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """Every (index, log time, payload) the source hands on, by topic, sorted by index."""
    got: dict[int, list[tuple[int, int, bytes]]] = {}

    def sink(b: RawBatch) -> None:
        rows = got.setdefault(b.topic_id, [])
        for i, t, row in zip(b.index.tolist(), b.log_time.tolist(), b.data, strict=True):
            rows.append((i, t, bytes(row)))

    with open_source(path) as src:
        scan = src.read(lambda t: True, sink)
    return {scan.topics[cid].topic: sorted(rows) for cid, rows in got.items()}


def _by_rosbags(path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """:func:`_handed_on` through rosbags' own per-message reader (the generic path)."""

    def generic(self: Rosbag2Source, conns: list[Any], sink: Any) -> bool:
        for storage in self.reader.storage.storages:
            storage.open_fully()
        return False

    with monkeypatch.context() as m:
        m.setattr(Rosbag2Source, "_bulk", generic)
        return _handed_on(path)


def _rows(n: int, seed: int) -> list[tuple[str, int, bytes]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(("/a", 1000 + 10 * i, rng.bytes(40)))
        if i % 3 == 0:  # several lengths on /b
            out.append(("/b", 1000 + 10 * i + 5, rng.bytes(8 + i % 7)))
    return out


@pytest.fixture
def small_ranges(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_source, "_SQL_ROWS", 16)  # many ranges, a few rows each


def test_sqlite_in_time_order(tmp_path: Path, small_ranges: None, monkeypatch: Any) -> None:
    path = _write(tmp_path / "in_order", _rows(300, 0))
    fast = _handed_on(path)
    assert [len(fast[t]) for t in ("/a", "/b")] == [300, 100]
    assert fast == _by_rosbags(path, monkeypatch)


def test_sqlite_out_of_time_order_and_ties(
    tmp_path: Path, small_ranges: None, monkeypatch: Any
) -> None:
    rows = _rows(300, 1)
    rng = np.random.default_rng(2)
    rows = [rows[i] for i in rng.permutation(len(rows))]  # log times do not grow with id
    rows[10:14] = [(t, 5000, raw) for t, _, raw in rows[10:14]]  # equal log times: by id
    path = _write(tmp_path / "shuffled", rows)
    fast = _handed_on(path)
    assert fast == _by_rosbags(path, monkeypatch)
    times = [t for _, t, _ in fast["/a"]]
    assert times == sorted(times)


def test_sqlite_log_time_not_an_integer(
    tmp_path: Path, small_ranges: None, monkeypatch: Any
) -> None:
    path = _write(tmp_path / "real", _rows(100, 3))
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:
        con.execute("UPDATE messages SET timestamp = 1234.5 WHERE id = 40")
    assert _handed_on(path) == _by_rosbags(path, monkeypatch)


def test_sqlite_compressed_per_message(tmp_path: Path, monkeypatch: Any) -> None:
    rows = _rows(200, 4)
    plain = _handed_on(_write(tmp_path / "plain", rows))
    assert _handed_on(_write(tmp_path / "zstd", rows, compress=True)) == plain


# -- MCAP: chunks decompressed on worker threads ------------------------------------------------


def _session(n: int = 20_000) -> Session:
    rng = np.random.default_rng(5)
    t = np.arange(n) / 500.0
    axis = np.stack([0.2 * np.sin(t), np.ones(n), 0.2 * np.cos(0.7 * t)], axis=1)
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = np.array([0.0, 400.0, 0.0]) - 150.0 * axis + rng.normal(scale=0.5, size=(n, 3))
    stamp = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 2_000_000
    events = tuple(BiopsyEvent(int(stamp[i]), s) for i, s in ((n // 4, "RBL"), (n // 2, "LAM")))
    tip = wrist + 300.0 * axis + rng.normal(scale=0.5, size=(n, 3))
    meta = {"patient_id": "T", "probe_length_m": "0.3"}
    return Session(stamp, wrist, axis, tip, events, meta)


def _serial(m: pytest.MonkeyPatch) -> None:
    m.setattr(_mcap, "DECOMPRESSION_THREADS", 0)
    m.setattr(_mcap, "_AHEAD", 0)


def _threaded(m: pytest.MonkeyPatch) -> None:
    m.setattr(_mcap, "DECOMPRESSION_THREADS", 2)  # whatever the machine has
    m.setattr(_mcap, "_AHEAD", 3)
    m.setattr(_mcap, "_THREAD_MIN_BYTES", 0)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_threaded_decompression_gives_the_serial_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, compression: str
) -> None:
    path = tmp_path / "s.mcap"
    write_session(_session(), path, compression=compression, chunk_size=64 << 10)
    with McapReader(path) as r:
        assert len(r.chunk_indexes) > 20
    got = {}
    for mode in (_serial, _threaded):
        with monkeypatch.context() as m:
            mode(m)
            got[mode] = read_session(path)
    a, b = got[_serial], got[_threaded]
    for name in ("stamp_ns", "wrist_mm", "axis", "tip_mm"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.events == b.events and dict(a.metadata) == dict(b.metadata)


def _error(path: Path, mode: Any, monkeypatch: pytest.MonkeyPatch) -> str:
    with monkeypatch.context() as m, pytest.raises(CorruptFileError) as err:
        mode(m)
        read_session(path)
    return str(err.value)


@pytest.mark.slow
@pytest.mark.parametrize("where", ["middle", "last"])
@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_a_corrupt_chunk_is_the_same_first_error_when_threaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, compression: str, where: str
) -> None:
    good = tmp_path / "good.mcap"
    write_session(_session(), good, compression=compression, chunk_size=64 << 10)
    with McapReader(good) as r:
        chunks = r.chunk_indexes
    data = bytearray(good.read_bytes())
    # two in the middle: the first speaks; the last: before the data section's CRC
    k = len(chunks) // 2
    bad = [chunks[k], chunks[k + 2]] if where == "middle" else [chunks[-1]]
    for c in bad:
        data[c.chunk_start_offset + c.chunk_length - 7] ^= 0xFF  # inside its records
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(data))
    serial = _error(path, _serial, monkeypatch)
    assert serial.startswith(f"{path}: chunk at offset {bad[0].chunk_start_offset}: ")
    assert _error(path, _threaded, monkeypatch) == serial


@pytest.mark.parametrize("width", [3, 4, 7])
def test_norms_are_numpys_bit_for_bit(width: int) -> None:
    rng = np.random.default_rng(width)
    x = rng.normal(size=(5000, width)) * 10.0 ** rng.integers(-150, 150, size=(5000, 1))
    assert np.array_equal(norms(x), np.linalg.norm(x, axis=1))
    assert np.array_equal(norms(x[:, ::-1]), np.linalg.norm(x[:, ::-1], axis=1))  # a view


def test_the_data_section_crc_is_the_same_when_threaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    good = tmp_path / "good.mcap"
    write_session(_session(), good, chunk_size=64 << 10)
    data = bytearray(good.read_bytes())
    pos, data_end, index_at = 8, 0, 0
    while not data_end:  # find the first message index and the DataEnd record
        op, n = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x07 and not index_at:
            index_at = pos + 9
        if op == 0x0F:
            data_end = pos
        pos += 9 + n
    data[index_at + 2 + 4 + 7] ^= 0x01  # a log time in an index: only the data CRC sees it
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(data))
    computed = zlib.crc32(bytes(data[:data_end]))
    serial = _error(path, _serial, monkeypatch)
    assert serial.startswith(f"{path}: data section CRC mismatch (stored 0x")
    assert f"computed {computed:#010x}); the file is corrupt" in serial
    assert _error(path, _threaded, monkeypatch) == serial


def test_sqlite_ids_with_gaps(tmp_path: Path, small_ranges: None, monkeypatch: Any) -> None:
    path = _write(tmp_path / "gaps", _rows(100, 6))
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:  # ids far apart: ranges start where the ids are
        con.execute("UPDATE messages SET id = id * 1000000000000 WHERE id > 50")
        con.execute("UPDATE messages SET id = 9223372036854775807 WHERE id = 60000000000000")
    fast = _handed_on(path)
    assert [len(fast[t]) for t in ("/a", "/b")] == [100, 34]
    assert fast == _by_rosbags(path, monkeypatch)


def _gathered(m: pytest.MonkeyPatch) -> None:
    """Threaded, every channel's messages gathered into one copy (no runs of views)."""
    _threaded(m)
    m.setattr(_mcap, "_stride_runs", lambda off, least, most=16: None)


def _events_session(n: int, k: int) -> Session:
    s = _session(n)
    at = np.linspace(n // 10, n - 1 - n // 10, k).astype(int)
    sites = ("RBL", "LAM", "RAM", "LBL", "RML", "LML", "RAL", "LAL")
    events = tuple(BiopsyEvent(int(s.stamp_ns[i]), sites[j % 8]) for j, i in enumerate(at))
    return Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, events, dict(s.metadata))


@pytest.mark.parametrize("chunk_size", [8 << 20, 512 << 10])  # one chunk; several
@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_runs_of_views_and_a_bounded_read_ahead_give_the_serial_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, compression: str, chunk_size: int
) -> None:
    path = tmp_path / "s.mcap"
    write_session(_events_session(20_000, 7), path, compression=compression, chunk_size=chunk_size)
    with McapReader(path) as r:
        assert (len(r.chunk_indexes) == 1) == (chunk_size == 8 << 20)
    got = {}
    for mode in (_serial, _threaded, _gathered):
        with monkeypatch.context() as m:
            mode(m)
            got[mode] = read_session(path)
    a = got[_serial]
    for b in (got[_threaded], got[_gathered]):
        for name in ("stamp_ns", "wrist_mm", "axis", "tip_mm"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.events == b.events and dict(a.metadata) == dict(b.metadata)
    assert len(a.events) == 7


def test_a_chunk_s_poses_between_events_are_views_and_its_events_copies(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    n = 10_000
    write_session(_events_session(n, 6), path, chunk_size=8 << 20)
    batches: dict[str, list[_mcap.MessageBatch]] = {}
    with McapReader(path) as r:
        topics = {cid: ch.topic for cid, ch in r.channels.items()}
        r.scan(lambda ch, s: True, lambda b: batches.setdefault(topics[b.channel_id], []).append(b))
        assert len(r.chunk_indexes) == 1
    for topic in ("/probe/pose", "/probe/tip"):
        got = batches[topic]
        assert 1 < len(got) <= 7  # cut at the events: runs at a constant stride
        assert all(not b.data.flags.owndata and b.data.base is not None for b in got)
        index = np.sort(np.concatenate([b.index for b in got]))
        assert np.array_equal(index, np.arange(n))
    (events,) = batches["/biopsy/events"]  # merged, copied out of the chunk
    assert events.index.tolist() == list(range(6)) and events.data.flags.owndata


def test_the_read_ahead_is_at_most_half_the_data_section(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    few, many = tmp_path / "few.mcap", tmp_path / "many.mcap"
    write_session(_session(), few, compression="none", chunk_size=1 << 20)
    write_session(_session(), many, compression="none", chunk_size=64 << 10)
    seen: list[tuple[int, int, int]] = []
    submit = _mcap._Walk.submit

    def spy(self: Any, held: Any, indexes: Any) -> None:
        submit(self, held, indexes)
        seen.append((len(self.jobs), self.ahead, self.ahead_bytes))

    monkeypatch.setattr(_mcap._Walk, "submit", spy)
    _threaded(monkeypatch)
    for path in (few, many):
        seen.clear()
        read_session(path)
        with McapReader(path) as r:
            half = (r.data_end - 8) // 2
            usize = [c.uncompressed_size for c in r.chunk_indexes]
        assert all(bound == half for _, _, bound in seen)
        assert all(ahead <= half for _, ahead, _ in seen)
        # queued after each chunk: the longest run of chunks ending at it within both bounds
        fits = [
            max(m for m in range(1, 4) if m <= j + 1 and sum(usize[j + 1 - m : j + 1]) <= half)
            for j in range(len(usize))
        ]
        assert [k for k, _, _ in seen] == fits
        if path is few:  # four 1 MiB chunks: half the file binds, not the three chunks
            assert len(usize) == 4 and max(fits) == 2
        else:  # a long file still reads _AHEAD chunks ahead
            assert len(usize) > 20 and max(fits) == 3


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_a_corrupt_chunk_of_a_short_file_is_the_serial_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, compression: str
) -> None:
    good = tmp_path / "good.mcap"
    write_session(_events_session(20_000, 5), good, compression=compression, chunk_size=1 << 20)
    with McapReader(good) as r:
        chunks = r.chunk_indexes
    assert 3 <= len(chunks) <= 6
    data = bytearray(good.read_bytes())
    for c in (chunks[1], chunks[-1]):
        data[c.chunk_start_offset + c.chunk_length - 7] ^= 0xFF
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(data))
    serial = _error(path, _serial, monkeypatch)
    assert serial.startswith(f"{path}: chunk at offset {chunks[1].chunk_start_offset}: ")
    assert _error(path, _threaded, monkeypatch) == serial
    assert _error(path, _gathered, monkeypatch) == serial
