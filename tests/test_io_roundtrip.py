"""Round trips through write_session/read_session, and our files decoded by mcap_ros2."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from fulcrum_analysis.io import (
    SessionTopics,
    axis_to_quaternion,
    quaternion_to_axis,
    read_session,
    write_session,
)
from fulcrum_analysis.session import BiopsyEvent, Session, TruthSeries
from fulcrum_analysis.sites import SYSTEMATIC_SITES


def random_session(seed: int, n: int | None = None, *, truth: bool = True) -> Session:
    """A random but valid session: stamps strictly increasing, unit axes, a few events."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400)) if n is None else n
    stamp = int(rng.integers(0, 2**40)) + np.cumsum(rng.integers(1, 10**8, n)).astype(np.int64)
    wrist = rng.normal(scale=200.0, size=(n, 3)) + rng.normal(scale=1000.0, size=3)
    axis = rng.normal(size=(n, 3))
    axis[: min(n, 3)] = [[0, 0, -1.0], [0, 0, 1.0], [1e-9, 0, -1.0]][: min(n, 3)]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    length_mm = rng.uniform(250, 350)
    tip = wrist + length_mm * axis + rng.normal(scale=2.0, size=(n, 3))
    k = int(rng.integers(0, 6))
    idx = np.sort(rng.choice(n, size=min(k, n), replace=False))
    sites = [*SYSTEMATIC_SITES, "T1", "T2", "T12"]
    events = tuple(BiopsyEvent(int(stamp[i]), sites[int(rng.integers(len(sites)))]) for i in idx)
    meta = {
        "patient_id": f"P{seed:03d}",
        "source": "synthetic",
        # the probe's own length: readers refuse a median |T - W| more than 2 % off it
        "probe_length_m": f"{length_mm / 1000:.6g}",
        "note": "é ünïcode ✓",
    }
    tr = {}
    if truth:
        m = int(rng.integers(0, 50))
        ts = np.sort(rng.choice(2**40, size=m, replace=False)).astype(np.int64)
        tr = {
            "fulcrum": TruthSeries(ts, rng.normal(size=(m, 3)) * 100),
            "jacobian": TruthSeries(ts, rng.normal(size=(m, 9))),
        }
    return Session(stamp, wrist, axis, tip, events=events, metadata=meta, truth=tr)


def assert_same(a: Session, b: Session, *, tip: bool = True) -> None:
    np.testing.assert_array_equal(a.stamp_ns, b.stamp_ns)
    np.testing.assert_allclose(a.wrist_mm, b.wrist_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.axis, b.axis, rtol=0, atol=1e-12)
    if tip:
        np.testing.assert_allclose(a.tip_mm, b.tip_mm, rtol=0, atol=1e-9)
    assert a.events == b.events
    assert dict(b.metadata) == {"format_version": "1", **a.metadata}


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("seed", range(8))
def test_round_trip_random_sessions(tmp_path: Path, compression: str, seed: int) -> None:
    s = random_session(seed)
    path = tmp_path / "s.mcap"
    # small chunks so that sessions span several chunks
    write_session(s, path, compression=compression, chunk_size=int(1000 + 997 * seed))  # type: ignore[arg-type]
    r = read_session(path, truth=True)
    assert r.source_path == str(path)
    assert_same(s, r)
    assert set(r.truth) == {"fulcrum", "jacobian"}
    for name, series in s.truth.items():
        np.testing.assert_array_equal(r.truth[name].stamp_ns, series.stamp_ns)
        np.testing.assert_allclose(r.truth[name].values, series.values, rtol=0, atol=1e-9)
    assert read_session(path).truth == {}


def test_round_trip_without_tip_topic_uses_probe_length(tmp_path: Path) -> None:
    s = random_session(42, n=300, truth=False)
    path = tmp_path / "notip.mcap"
    write_session(s, path, write_tip=False)
    r = read_session(path)
    assert_same(s, r, tip=False)
    # T = W + L u with L = probe_length_m
    length_mm = float(s.metadata["probe_length_m"]) * 1000
    np.testing.assert_allclose(r.tip_mm, s.wrist_mm + length_mm * s.axis, rtol=0, atol=1e-9)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert "/probe/tip" not in {c.topic for c in summary.channels.values()}


def test_same_session_same_bytes(tmp_path: Path) -> None:
    s = random_session(7)
    write_session(s, tmp_path / "a.mcap")
    write_session(s, tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_quaternion_axis_round_trip_including_antiparallel() -> None:
    rng = np.random.default_rng(3)
    u = rng.normal(size=(1000, 3))
    u[:4] = [[0, 0, -1], [0, 0, 1], [1, 0, 0], [1e-12, -1e-12, -1]]
    u /= np.linalg.norm(u, axis=1)[:, None]
    q = axis_to_quaternion(u)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quaternion_to_axis(q), u, atol=1e-12)


def test_our_file_decodes_field_for_field_with_mcap_ros2(tmp_path: Path) -> None:
    s = random_session(11, n=250)
    path = tmp_path / "s.mcap"
    write_session(s, path, chunk_size=3000)
    got: dict[str, list] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 250 * 2 + len(s.events) + sum(
            v.stamp_ns.size for v in s.truth.values()
        )
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            got.setdefault(channel.topic, []).append((message, decoded))
        meta = list(reader.iter_metadata())
    assert [m.name for m in meta] == ["fulcrum_analysis.session"]
    assert meta[0].metadata == {"format_version": "1", **s.metadata}
    poses = got["/probe/pose"]
    assert len(poses) == s.n_samples
    q = axis_to_quaternion(s.axis)
    for i, (message, d) in enumerate(poses):
        assert d.header.frame_id == "robot_base"
        assert d.header.stamp.sec * 10**9 + d.header.stamp.nanosec == s.stamp_ns[i]
        assert message.log_time == s.stamp_ns[i]
        p = d.pose.position
        assert (p.x, p.y, p.z) == tuple((s.wrist_mm[i] / 1000.0).tolist())
        o = d.pose.orientation
        assert (o.x, o.y, o.z, o.w) == tuple(q[i].tolist())
    tips = got["/probe/tip"]
    for i, (_, d) in enumerate(tips):
        assert d.header.stamp.sec * 10**9 + d.header.stamp.nanosec == s.stamp_ns[i]
        assert (d.point.x, d.point.y, d.point.z) == tuple((s.tip_mm[i] / 1000.0).tolist())
    events = [
        (d.stamp.sec * 10**9 + d.stamp.nanosec, d.site) for _, d in got.get("/biopsy/events", [])
    ]
    assert events == [(e.stamp_ns, e.site) for e in s.events]
    fulcrum = got.get("/truth/fulcrum", [])
    for i, (_, d) in enumerate(fulcrum):
        assert (d.point.x, d.point.y, d.point.z) == tuple(
            (s.truth["fulcrum"].values[i] / 1000.0).tolist()
        )
    for i, (_, d) in enumerate(got.get("/truth/jacobian", [])):
        assert d.name == [str(j) for j in range(9)]
        assert list(d.position) == s.truth["jacobian"].values[i].tolist()
        assert list(d.velocity) == [] and list(d.effort) == []


def test_custom_topics_are_only_found_when_named(tmp_path: Path) -> None:
    s = random_session(5, n=20, truth=False)
    path = tmp_path / "s.mcap"
    write_session(s, path)
    r = read_session(path, topics=SessionTopics(tip="/not/there"))
    # without the tip topic, the tip comes from probe_length_m
    length_mm = float(s.metadata["probe_length_m"]) * 1000
    np.testing.assert_allclose(r.tip_mm, s.wrist_mm + length_mm * s.axis, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_chunk_builder_equals_naive_concatenation(seed: int) -> None:
    """The fast (periodic) and general paths of the chunk builder against b''.join(...)."""
    from fulcrum_analysis.io.mcap._writer import _chunk_bytes

    rng = np.random.default_rng(seed)
    recs = [rng.integers(0, 256, size=(40, w), dtype=np.uint8) for w in (7, 11, 5)]
    variable = [
        bytes(rng.integers(0, 256, size=int(rng.integers(1, 9)), dtype=np.uint8)) for _ in range(40)
    ]
    allrecs = [*recs, variable]
    if seed % 2:  # periodic pose/tip-like interleaving, cut at a random place
        chan = np.tile([0, 1], 40)[int(rng.integers(0, 2)) : int(rng.integers(41, 80))]
        rows = np.zeros_like(chan)
        for j in (0, 1):
            rows[chan == j] = np.arange(int((chan == j).sum())) + 3
    else:  # anything
        chan = rng.integers(0, 4, size=60)
        rows = rng.integers(0, 40, size=60)
    if seed == 5:
        chan = np.insert(chan, 7, 3)  # a variable record in the middle of the pattern
        rows = np.insert(rows, 7, 2)
    pieces = [bytes(allrecs[c][r]) for c, r in zip(chan.tolist(), rows.tolist(), strict=True)]
    sizes = np.array([len(p) for p in pieces])
    assert _chunk_bytes(allrecs, chan, rows, sizes, int(sizes.sum())) == b"".join(pieces)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_mcap_stream_reader_validates_our_crcs_and_indexes(
    tmp_path: Path, compression: str
) -> None:
    """The mcap library's own checks: chunk and data-section CRCs, summary, message indexes."""
    from mcap import records
    from mcap.stream_reader import StreamReader

    s = random_session(21, n=400)
    path = tmp_path / "s.mcap"
    write_session(s, path, compression=compression, chunk_size=2500)  # type: ignore[arg-type]
    with path.open("rb") as f:
        recs = list(StreamReader(f, validate_crcs=True).records)
    kinds = [type(r).__name__ for r in recs]
    assert kinds[0] == "Header" and kinds[-1] == "Footer"
    data_end = next(r for r in recs if isinstance(r, records.DataEnd))
    assert data_end.data_section_crc != 0
    assert sum(isinstance(r, records.Message) for r in recs) == 400 * 2 + len(s.events) + sum(
        v.stamp_ns.size for v in s.truth.values()
    )
    with path.open("rb") as f:
        chunks = [
            r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, records.Chunk)
        ]
    chunk_indexes = [r for r in recs if isinstance(r, records.ChunkIndex)]
    assert len(chunks) == len(chunk_indexes) > 1
    assert all(c.compression == ("" if compression == "none" else compression) for c in chunks)
    stats = next(r for r in recs if isinstance(r, records.Statistics))
    assert stats.chunk_count == len(chunks)
    assert stats.channel_count == 5 and stats.schema_count == 4 and stats.metadata_count == 1
    offsets = [r for r in recs if isinstance(r, records.SummaryOffset)]
    assert {o.group_opcode for o in offsets} == {0x03, 0x04, 0x0B, 0x0D, 0x08}
    # the seeking reader uses the indexes: every message comes back in log-time order
    with path.open("rb") as f:
        reader = make_reader(f)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
    assert times == sorted(times) and len(times) == stats.message_count


def test_progress_callbacks_reach_the_total(tmp_path: Path) -> None:
    s = random_session(2, n=399)
    path = tmp_path / "s.mcap"
    wrote: list[tuple[int, int]] = []
    write_session(s, path, chunk_size=2000, progress=lambda i, n: wrote.append((i, n)))
    assert len(wrote) > 2 and wrote[-1][0] == wrote[-1][1]
    assert [i for i, _ in wrote] == list(range(1, len(wrote) + 1))
    read: list[tuple[int, int]] = []
    read_session(path, progress=lambda i, n: read.append((i, n)))
    assert read and read[-1][0] == read[-1][1]
    assert all(a[0] <= b[0] for a, b in itertools.pairwise(read))
