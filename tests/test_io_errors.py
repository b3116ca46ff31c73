"""Every bad input of the session loader: the exception type and the exact message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fulcrum_analysis.errors import (
    CorruptFileError,
    FulcrumAnalysisError,
    MissingFileError,
    SessionFormatError,
    UnknownSiteError,
)
from fulcrum_analysis.io import _cdr, _schemas, quaternion_to_axis, read_session, write_session
from fulcrum_analysis.io.mcap import ChannelData, McapReader, write_mcap
from fulcrum_analysis.session import BiopsyEvent, Session

N = 50
STAMP = 10**9 + np.arange(N, dtype=np.int64) * 2_000_000
META = {"format_version": "1", "patient_id": "P1", "source": "lab", "probe_length_m": "0.25"}


def good_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    pos = rng.normal(scale=0.1, size=(N, 3))
    quat = rng.normal(size=(N, 4))
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    # a rigid probe of META's probe_length_m (0.25 m) along the pose's +z, with 1 mm of noise
    tip = pos + 0.25 * quaternion_to_axis(quat) + rng.normal(scale=0.001, size=(N, 3))
    return STAMP.copy(), pos, quat, tip


def write_raw(
    path: Path,
    *,
    stamp: np.ndarray | None = None,
    pos: np.ndarray | None = None,
    quat: np.ndarray | None = None,
    tip: np.ndarray | None = None,
    tip_stamp: np.ndarray | None = None,
    with_tip: bool = True,
    with_pose: bool = True,
    pose_type: str = _schemas.POSE_STAMPED,
    sites: tuple[str, ...] = ("RBL", "T1"),
    ev_stamp: list[int] | None = None,
    meta: dict[str, str] | None = None,
    pose_frame: str = "robot_base",
    tip_frame: str = "robot_base",
) -> Path:
    """A session file built from raw arrays (metres, quaternions): anything can be wrong."""
    s0, p0, q0, t0 = good_arrays()
    stamp = s0 if stamp is None else stamp
    pos = p0 if pos is None else pos
    quat = q0 if quat is None else quat
    tip = t0 if tip is None else tip
    tip_stamp = stamp if tip_stamp is None else tip_stamp
    chans = []
    if with_pose:
        if pose_type == _schemas.POSE_STAMPED:
            payload = _cdr.encode_pose_stamped(stamp, pos, quat, pose_frame)
        else:
            payload = _cdr.encode_point_stamped(stamp, pos, pose_frame)
        chans.append(
            ChannelData(
                "/probe/pose", pose_type, _schemas.full_text(pose_type), np.sort(stamp), payload
            )
        )
    if with_tip:
        chans.append(
            ChannelData(
                "/probe/tip",
                _schemas.POINT_STAMPED,
                _schemas.full_text(_schemas.POINT_STAMPED),
                np.sort(tip_stamp),
                _cdr.encode_point_stamped(tip_stamp, tip, tip_frame),
            )
        )
    if ev_stamp is None:
        ev_stamp = [int(stamp[3 + 5 * i]) for i in range(len(sites))]
    chans.append(
        ChannelData(
            "/biopsy/events",
            _schemas.BIOPSY_EVENT,
            _schemas.full_text(_schemas.BIOPSY_EVENT),
            np.array(ev_stamp),
            _cdr.encode_biopsy_events(ev_stamp, list(sites)),
        )
    )
    write_mcap(path, chans, metadata=[("fulcrum_analysis.session", META if meta is None else meta)])
    return path


def error_of(path: Path, cls: type[FulcrumAnalysisError] = SessionFormatError) -> str:
    with pytest.raises(cls) as info:
        read_session(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    return msg[len(f"{path}: ") :]


def test_raw_writer_makes_a_good_session(tmp_path: Path) -> None:
    _s0, p0, _q0, t0 = good_arrays()
    s = read_session(write_raw(tmp_path / "ok.mcap"))
    np.testing.assert_allclose(s.wrist_mm, p0 * 1000, atol=1e-9)
    np.testing.assert_allclose(s.tip_mm, t0 * 1000, atol=1e-9)
    assert [e.site for e in s.events] == ["RBL", "T1"]


def test_file_not_found(tmp_path: Path) -> None:
    path = tmp_path / "nope.mcap"
    assert error_of(path, MissingFileError) == "does not exist"
    assert isinstance(MissingFileError("x"), FileNotFoundError)


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    assert error_of(path, CorruptFileError) == "file is empty: expected an MCAP file"


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "text.mcap"
    path.write_bytes(b"timestamp,x,y,z\n1,2,3,4\n" * 4)
    assert error_of(path, CorruptFileError) == (
        "not an MCAP file: it starts with b'timestam', expected the MCAP magic b'\\x89MCAP0\\r\\n'"
    )


@pytest.mark.parametrize("keep", [0.5, 0.97, 0.9999])
def test_truncated_file(tmp_path: Path, keep: float) -> None:
    good = write_raw(tmp_path / "good.mcap")
    data = good.read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: int(len(data) * keep)])
    # the refusal names --salvage and what it would recover, never a tool we do not install
    recover = (
        ""
        if keep == 0.5  # cut inside the only chunk: nothing to recover
        else "; --salvage would recover 1 complete chunk: 102 messages (50 on /probe/pose, "
        "50 on /probe/tip, 2 on /biopsy/events) over 0.098 s of log time"
    )
    assert error_of(path, CorruptFileError) == (
        "file is truncated (or was not closed by its writer): no MCAP footer and closing "
        "magic at the end" + recover
    )


def test_truncated_inside_data_section_with_footer_kept(tmp_path: Path) -> None:
    # the footer survives but a record in the middle was cut out: lengths stop adding up
    good = write_raw(tmp_path / "good.mcap")
    data = good.read_bytes()
    with McapReader(good) as r:
        chunk = r.chunk_indexes[0]
    cut = data[: chunk.chunk_start_offset + 40] + data[chunk.chunk_start_offset + 60 :]
    path = tmp_path / "hole.mcap"
    path.write_bytes(cut)
    msg = error_of(path, CorruptFileError)
    assert "corrupt" in msg or "truncated" in msg


def test_corrupt_chunk_crc(tmp_path: Path) -> None:
    # uncompressed, so that the flipped byte reaches the CRC check (not the decompressor)
    plain = tmp_path / "plain.mcap"
    s0, p0, q0, _t0 = good_arrays()
    write_mcap(
        plain,
        [
            ChannelData(
                "/probe/pose",
                _schemas.POSE_STAMPED,
                _schemas.full_text(_schemas.POSE_STAMPED),
                s0,
                _cdr.encode_pose_stamped(s0, p0, q0, "robot_base"),
            )
        ],
        metadata=[("fulcrum_analysis.session", META)],
        compression="none",
    )
    with McapReader(plain) as r:
        chunk = r.chunk_indexes[0]
    data = bytearray(plain.read_bytes())
    at = chunk.chunk_start_offset + chunk.chunk_length - 7  # inside the last message
    data[at] ^= 0xFF
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    msg = error_of(path, CorruptFileError)
    assert msg.startswith(f"chunk at offset {chunk.chunk_start_offset}: CRC mismatch (stored ")
    assert msg.endswith("the chunk is corrupt")


def test_corrupt_compressed_chunk(tmp_path: Path) -> None:
    good = write_raw(tmp_path / "good.mcap")
    with McapReader(good) as r:
        chunk = r.chunk_indexes[0]
    data = bytearray(good.read_bytes())
    at = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[at : at + 8] = b"\x00" * 8
    path = tmp_path / "zcorrupt.mcap"
    path.write_bytes(bytes(data))
    msg = error_of(path, CorruptFileError)
    assert msg.startswith(f"chunk at offset {chunk.chunk_start_offset}: ")
    assert "corrupt" in msg


def test_wrong_message_type_on_pose_topic(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "wrong.mcap", pose_type=_schemas.POINT_STAMPED)
    assert error_of(path) == (
        "topic /probe/pose has type 'geometry_msgs/msg/PointStamped' (message encoding 'cdr'), "
        "expected geometry_msgs/msg/PoseStamped in CDR"
    )


def test_missing_pose_topic_lists_the_topics_found(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "nopose.mcap", with_pose=False)
    assert error_of(path) == (
        "no /probe/pose topic (geometry_msgs/msg/PoseStamped, the probe pose); topics found: "
        "/biopsy/events, /probe/tip; name the pose topic with --pose-topic"
    )


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_position(tmp_path: Path, bad: float) -> None:
    _, pos, _, _ = good_arrays()
    pos[7, 1] = bad
    pos[9, 0] = bad
    path = write_raw(tmp_path / "nan.mcap", pos=pos)
    assert error_of(path) == (
        "topic /probe/pose: position is not finite (NaN or Inf) at message 7 (2 of 50 messages)"
    )


def test_non_finite_quaternion_and_tip(tmp_path: Path) -> None:
    _, _, quat, tip = good_arrays()
    quat[4, 3] = np.nan
    assert error_of(write_raw(tmp_path / "q.mcap", quat=quat)) == (
        "topic /probe/pose: orientation is not finite (NaN or Inf) at message 4 (1 of 50 messages)"
    )
    tip[11, 2] = np.inf
    assert error_of(write_raw(tmp_path / "t.mcap", tip=tip)) == (
        "topic /probe/tip: point is not finite (NaN or Inf) at message 11 (1 of 50 messages)"
    )


def test_zero_norm_quaternion(tmp_path: Path) -> None:
    _, _, quat, _ = good_arrays()
    quat[13] = 0.0
    assert error_of(write_raw(tmp_path / "zero.mcap", quat=quat)) == (
        "topic /probe/pose: orientation quaternion has zero norm at message 13; every pose "
        "needs a unit quaternion (x y z w)"
    )


def test_non_unit_quaternion_is_refused_but_slightly_off_is_normalised(tmp_path: Path) -> None:
    _, _, quat, _ = good_arrays()
    q = quat.copy()
    q[21] *= 0.5
    assert error_of(write_raw(tmp_path / "half.mcap", quat=q)) == (
        "topic /probe/pose: orientation quaternion at message 21 has norm 0.5, expected 1 "
        "within 0.001"
    )
    q = quat * (1 + 5e-4)
    s = read_session(write_raw(tmp_path / "near.mcap", quat=q))
    ref = read_session(write_raw(tmp_path / "unit.mcap", quat=quat))
    np.testing.assert_allclose(s.axis, ref.axis, atol=1e-12)


def test_stamps_going_backwards(tmp_path: Path) -> None:
    stamp = STAMP.copy()
    stamp[[5, 6]] = stamp[[6, 5]]
    path = write_raw(tmp_path / "back.mcap", stamp=stamp)
    assert error_of(path) == (
        f"topic /probe/pose: header stamps go backwards at message 6 ({stamp[6]} ns after "
        f"{stamp[5]} ns); samples must be in strictly increasing time order; --time log takes "
        "the log (receive) time as sample time instead"
    )


def test_repeated_stamp(tmp_path: Path) -> None:
    stamp = STAMP.copy()
    stamp[8] = stamp[7]
    path = write_raw(tmp_path / "rep.mcap", stamp=stamp)
    assert error_of(path).startswith("topic /probe/pose: header stamps repeat at message 8 (")


def test_tip_stamps_not_matching_pose_stamps(tmp_path: Path) -> None:
    ts = STAMP.copy()
    ts[4] += 1
    path = write_raw(tmp_path / "tipstamp.mcap", tip_stamp=ts)
    assert error_of(path) == (
        f"topic /probe/tip: stamp of message 4 is {ts[4]} ns, the pose at that index is stamped "
        f"{STAMP[4]} ns: tip stamps must match pose stamps"
    )
    _s0, _p0, _q0, t0 = good_arrays()
    path = write_raw(tmp_path / "tipcount.mcap", tip=t0[:-3], tip_stamp=STAMP[:-3])
    assert error_of(path) == (
        "topic /probe/tip has 47 messages, /probe/pose has 50: tip stamps must match pose "
        "stamps one for one"
    )


def test_unknown_site_label(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "site.mcap", sites=("RBL", "XBL"))
    msg = error_of(path, UnknownSiteError)
    assert msg.startswith(
        "topic /biopsy/events, message 1: unknown biopsy site label 'XBL': expected one of RBL RBM"
    )


def test_no_probe_length_without_tip_topic(tmp_path: Path) -> None:
    meta = {k: v for k, v in META.items() if k != "probe_length_m"}
    path = write_raw(tmp_path / "nolen.mcap", with_tip=False, meta=meta)
    assert error_of(path) == (
        "no /probe/tip topic and no probe_length_m in the fulcrum_analysis.session metadata: "
        "cannot compute the tip; record /probe/tip or add probe_length_m (metres)"
    )
    path = write_raw(
        tmp_path / "badlen.mcap", with_tip=False, meta={**META, "probe_length_m": "-3"}
    )
    assert error_of(path) == "metadata probe_length_m='-3': expected a positive number of metres"


def test_clinical_session_with_an_empty_events_topic_is_read(tmp_path: Path) -> None:
    s = read_session(write_raw(tmp_path / "g.mcap"))
    clinical = Session(
        s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, metadata={**META, "source": "clinical"}
    )
    path = tmp_path / "clin.mcap"
    write_session(clinical, path)  # our writer always writes the events topic
    assert read_session(path).events == ()


def test_clinical_session_without_events_topic(tmp_path: Path) -> None:
    s0, p0, q0, _t0 = good_arrays()
    path = tmp_path / "noevents.mcap"
    write_mcap(
        path,
        [
            ChannelData(
                "/probe/pose",
                _schemas.POSE_STAMPED,
                _schemas.full_text(_schemas.POSE_STAMPED),
                s0,
                _cdr.encode_pose_stamped(s0, p0, q0, "robot_base"),
            )
        ],
        metadata=[("fulcrum_analysis.session", {**META, "source": "clinical"})],
    )
    assert error_of(path) == (
        "no /biopsy/events topic in a clinical session (source=clinical): the biopsy events are "
        "required; topics found: /probe/pose; --source lab analyses it without them (no "
        "per-site errors)"
    )


def test_unsupported_format_version(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "v2.mcap", meta={**META, "format_version": "2"})
    assert error_of(path) == (
        "fulcrum_analysis.session metadata has format_version '2'; this version of "
        "fulcrum-analysis reads format_version '1'"
    )


def test_events_out_of_order(tmp_path: Path) -> None:
    s0, p0, q0, _t0 = good_arrays()
    path = tmp_path / "evorder.mcap"
    ev = [int(s0[10]), int(s0[5])]
    write_mcap(
        path,
        [
            ChannelData(
                "/probe/pose",
                _schemas.POSE_STAMPED,
                _schemas.full_text(_schemas.POSE_STAMPED),
                s0,
                _cdr.encode_pose_stamped(s0, p0, q0, "robot_base"),
            ),
            ChannelData(
                "/biopsy/events",
                _schemas.BIOPSY_EVENT,
                _schemas.full_text(_schemas.BIOPSY_EVENT),
                np.array([0, 1]),
                _cdr.encode_biopsy_events(ev, ["RBL", "RBM"]),
            ),
        ],
        metadata=[("fulcrum_analysis.session", META)],
    )
    assert error_of(path) == (
        f"topic /biopsy/events: stamps go backwards at message 1 ({ev[1]} ns after {ev[0]} ns); "
        "events must be in time order"
    )


def test_truncated_cdr_payload(tmp_path: Path) -> None:
    s0, p0, q0, _t0 = good_arrays()
    payload = _cdr.encode_pose_stamped(s0, p0, q0, "robot_base")[:, :-8]
    path = tmp_path / "short.mcap"
    write_mcap(
        path,
        [
            ChannelData(
                "/probe/pose",
                _schemas.POSE_STAMPED,
                _schemas.full_text(_schemas.POSE_STAMPED),
                s0,
                payload,
            )
        ],
        metadata=[("fulcrum_analysis.session", META)],
    )
    assert error_of(path) == (
        "topic /probe/pose: payload of 76 bytes is too short: a frame_id of 10 characters and "
        "7 doubles need 84 bytes"
    )


def test_inputs_are_not_modified_and_output_is_atomic(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "in.mcap")
    before = path.read_bytes()
    s = read_session(path)
    assert path.read_bytes() == before
    out = tmp_path / "out.mcap"
    write_session(s, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "out.mcap"]
    bad = Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, metadata={"x": 3})  # type: ignore[dict-item]
    with pytest.raises(SessionFormatError, match="is not a string"):
        write_session(bad, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "out.mcap"]
    assert read_session(out).n_samples == N


def test_session_events_written_in_order(tmp_path: Path) -> None:
    s = read_session(write_raw(tmp_path / "a.mcap"))
    assert s.events == (BiopsyEvent(int(STAMP[3]), "RBL"), BiopsyEvent(int(STAMP[8]), "T1"))


@pytest.mark.parametrize("claimed", [0, 7, 10_000])
def test_wrong_statistics_are_only_a_hint(tmp_path: Path, claimed: int) -> None:
    import struct

    good = write_raw(tmp_path / "good.mcap")
    data = bytearray(good.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    pos = summary_start
    while data[pos] != 0x0B:  # the Statistics record
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    counts = pos + 9 + 42 + 4  # after the fixed fields and the map's byte length
    assert struct.unpack_from("<H", data, counts)[0] == 1  # channel 1 = /probe/pose
    struct.pack_into("<Q", data, counts + 2, claimed)
    struct.pack_into("<I", data, len(data) - 8 - 4, 0)  # no summary CRC any more
    path = tmp_path / "lying.mcap"
    path.write_bytes(bytes(data))
    s = read_session(path)
    ref = read_session(good)
    np.testing.assert_array_equal(s.stamp_ns, ref.stamp_ns)
    np.testing.assert_array_equal(s.wrist_mm, ref.wrist_mm)


def test_summary_crc_mismatch(tmp_path: Path) -> None:
    import struct

    good = write_raw(tmp_path / "good.mcap")
    data = bytearray(good.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    data[summary_start + 12] ^= 0x20  # inside the first summary record
    path = tmp_path / "summary.mcap"
    path.write_bytes(bytes(data))
    msg = error_of(path, CorruptFileError)
    assert msg.startswith("summary CRC mismatch (stored 0x")
    assert msg.endswith(
        "); the file is corrupt; --salvage would recover 1 complete chunk: 102 messages (50 on "
        "/probe/pose, 50 on /probe/tip, 2 on /biopsy/events) over 0.098 s of log time"
    )


def test_event_in_a_gap_of_the_pose_stream(tmp_path: Path) -> None:
    # 500 Hz but no pose between samples 20 and 21 for 5 s: an event there has no pose
    stamp = STAMP.copy()
    stamp[21:] += 5_000_000_000
    ev = [int(stamp[3]), int(stamp[20]) + 2_500_000_000]
    path = write_raw(tmp_path / "gap.mcap", stamp=stamp, ev_stamp=ev)
    assert error_of(path) == (
        "biopsy event T1 at t = 2.54 s falls in a gap of the pose stream: its nearest pose "
        "sample is 2.5 s away, more than the 0.05 s allowed (max(2 x median sample period, "
        "0.05 s)); the pose at the core is unknown"
    )
    late = [int(STAMP[3]), int(STAMP[-1]) + 60_000_000]
    path = write_raw(tmp_path / "late.mcap", ev_stamp=late)
    assert error_of(path) == (
        "biopsy event T1 at t = 0.158 s is outside the recorded poses (0 to 0.098 s): its "
        "nearest pose sample is 0.06 s away, more than the 0.05 s allowed (max(2 x median "
        "sample period, 0.05 s)); the pose at the core is unknown"
    )


@pytest.mark.parametrize("scale", [1000.0, 100.0])
def test_positions_in_millimetres_are_refused(tmp_path: Path, scale: float) -> None:
    _s0, pos, _q0, tip = good_arrays()
    far = float(np.linalg.norm(pos * scale, axis=1).max())
    path = write_raw(tmp_path / "mm.mcap", pos=pos * scale, tip=tip * scale)
    assert error_of(path) == (
        f"topic /probe/pose: wrist positions up to {far:.4g} m from the robot base (more than "
        "10 m): lengths in the file must be metres (is it in millimetres?)"
    )
    # the tip alone in millimetres
    far = float(np.linalg.norm(tip * scale, axis=1).max())
    path = write_raw(tmp_path / "tipmm.mcap", tip=tip * scale)
    assert error_of(path) == (
        f"topic /probe/tip: tip positions up to {far:.4g} m from the robot base (more than "
        "10 m): lengths in the file must be metres (is it in millimetres?)"
    )


def test_positions_within_ten_metres_are_read(tmp_path: Path) -> None:
    _s0, pos, quat, _t0 = good_arrays()
    pos = pos / np.linalg.norm(pos, axis=1)[:, None] * 9.7  # a big cell, but metres
    tip = pos + 0.25 * quaternion_to_axis(quat)
    s = read_session(write_raw(tmp_path / "big.mcap", pos=pos, tip=tip))
    assert float(np.linalg.norm(s.wrist_mm, axis=1).max()) == pytest.approx(9700.0)


def test_tip_distance_must_match_probe_length(tmp_path: Path) -> None:
    _s0, pos, quat, _t0 = good_arrays()
    tip = pos + 0.26 * quaternion_to_axis(quat)  # 4 % longer than probe_length_m = 0.25
    path = write_raw(tmp_path / "long.mcap", tip=tip)
    assert error_of(path) == (
        "topic /probe/tip: the median wrist-to-tip distance |T - W| is 0.26 m but the metadata "
        "probe_length_m is 0.25 m (off by 4 %, more than 2 %): check that both are in metres "
        "and describe the same probe"
    )
    # probe_length_m written in millimetres
    path = write_raw(tmp_path / "lenmm.mcap", meta={**META, "probe_length_m": "250"})
    assert error_of(path) == (
        "topic /probe/tip: the median wrist-to-tip distance |T - W| is 0.2499 m but the "
        "metadata probe_length_m is 250 m (off by 99.9 %, more than 2 %): check that both are "
        "in metres and describe the same probe"
    )
    # within 2 %: read; without probe_length_m: not compared
    assert read_session(write_raw(tmp_path / "ok.mcap", tip=pos + 0.254 * quaternion_to_axis(quat)))
    meta = {k: v for k, v in META.items() if k != "probe_length_m"}
    assert read_session(write_raw(tmp_path / "nolen.mcap", tip=tip, meta=meta))


def test_pose_and_tip_must_share_one_frame(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "frames.mcap", tip_frame="camera")
    assert error_of(path) == (
        "topic /probe/tip is in frame 'camera', topic /probe/pose in frame 'robot_base': the "
        "tip and the pose must be in one and the same frame"
    )
    # any name is accepted when both use it (labs name their base frame)
    s = read_session(
        write_raw(tmp_path / "lab.mcap", pose_frame="base_link", tip_frame="base_link")
    )
    assert s.n_samples == N
    # and without a tip topic, the pose's frame alone
    assert read_session(write_raw(tmp_path / "pose.mcap", pose_frame="world", with_tip=False))


def test_topics_must_differ() -> None:
    from fulcrum_analysis.errors import InvalidInputError
    from fulcrum_analysis.io import SessionTopics

    with pytest.raises(InvalidInputError) as info:
        SessionTopics(pose="/probe/tip")
    assert str(info.value) == (
        "the pose and tip topics are both '/probe/tip': each stream needs its own topic "
        "(--pose-topic, --tip-topic, --events-topic)"
    )
    with pytest.raises(InvalidInputError) as info:
        SessionTopics(events="/probe/pose")
    assert str(info.value) == (
        "the pose and events topics are both '/probe/pose': each stream needs its own topic "
        "(--pose-topic, --tip-topic, --events-topic)"
    )
    with pytest.raises(InvalidInputError) as info:
        SessionTopics(tip="/biopsy/events")
    assert str(info.value) == (
        "the tip and events topics are both '/biopsy/events': each stream needs its own topic "
        "(--pose-topic, --tip-topic, --events-topic)"
    )


def test_pose_topic_naming_the_tip_topic_says_its_type(tmp_path: Path) -> None:
    from fulcrum_analysis.io import SessionTopics

    path = write_raw(tmp_path / "s.mcap")
    with pytest.raises(SessionFormatError) as info:
        read_session(path, topics=SessionTopics(pose="/probe/tip", tip="/no/tip"))
    assert str(info.value) == (
        f"{path}: topic /probe/tip has type 'geometry_msgs/msg/PointStamped' (message encoding "
        "'cdr'), expected geometry_msgs/msg/PoseStamped in CDR"
    )
