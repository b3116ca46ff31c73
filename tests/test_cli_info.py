"""``fulcrum-analysis info`` and ``validate`` on real fixtures, our files and bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import check_metadata, write_session
from fulcrum_analysis.session import BiopsyEvent, Session

runner = CliRunner()


def session(meta: dict[str, str] | None = None) -> Session:
    n = 100
    rng = np.random.default_rng(4)
    stamp = 5 * 10**9 + np.arange(n, dtype=np.int64) * 10**7  # 100 Hz
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = rng.normal(size=(n, 3)) * 10
    base = {"patient_id": "P007", "source": "synthetic", "probe_length_m": "0.3"}
    return Session(
        stamp,
        wrist,
        axis,
        wrist + 300 * axis,
        events=(BiopsyEvent(int(stamp[10]), "RBL"), BiopsyEvent(int(stamp[20]), "T1")),
        metadata=base if meta is None else meta,
    )


def run(*args: str):
    return runner.invoke(app, list(args))


def test_info_describes_our_session(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_session(session(), path)
    r = run("info", str(path))
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0] == f"file:        {path}"
    assert "profile:     ros2" in lines
    assert "messages:    202" in lines
    assert "duration:    0.990 s" in lines
    assert "start:       1970-01-01T00:00:05.000000000Z (5000000000 ns)" in lines
    assert any(
        line.startswith("  (1) /probe/pose ")
        and " 100 msgs (100.0 Hz)" in line
        and line.endswith("geometry_msgs/msg/PoseStamped [cdr]")
        for line in lines
    )
    assert any(line.startswith("  (3) /biopsy/events ") and " 2 msgs " in line for line in lines)
    i = lines.index("  fulcrum_analysis.session:")
    assert lines[i + 1 : i + 5] == [
        "    format_version: 1",
        "    patient_id: P007",
        "    probe_length_m: 0.3",
        "    source: synthetic",
    ]


def test_info_on_every_conformance_fixture(fixtures_dir: Path) -> None:
    files = sorted((fixtures_dir / "mcap-conformance").glob("*.mcap"))
    assert files
    for path in files:
        r = run("info", str(path))
        assert r.exit_code == 0, (path, r.output)
        expected = json.loads(path.with_suffix(".json").read_text())["records"]
        n_msg = sum(rec["type"] == "Message" for rec in expected)
        assert f"messages:    {n_msg}" in r.output.splitlines()
        for rec in expected:
            fields = dict(rec["fields"])
            if rec["type"] == "Channel":
                assert f"({fields['id']}) {fields['topic']}" in r.output
            if rec["type"] == "Attachment":
                assert f"  {fields['name']} ({fields['media_type']}, " in r.output
            if rec["type"] == "Metadata":
                assert f"  {fields['name']}:" in r.output


def test_info_and_validate_on_bad_files_print_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"PK\x03\x04 not an mcap at all" * 3)
    r = run("info", str(bad))
    assert r.exit_code == 1
    assert r.output == (
        f"error: {bad}: not an MCAP file: it starts with b'PK\\x03\\x04 not', "
        "expected the MCAP magic b'\\x89MCAP0\\r\\n'\n"
    )
    missing = tmp_path / "missing.mcap"
    r = run("info", str(missing))
    assert (r.exit_code, r.output) == (1, f"error: {missing}: does not exist\n")
    good = tmp_path / "good.mcap"
    write_session(session(), good)
    r = run("validate", str(good), str(bad), str(missing))
    assert r.exit_code == 1
    assert r.output.splitlines() == [
        f"ok: {good}",
        f"invalid: {bad}: not an MCAP file: it starts with b'PK\\x03\\x04 not', expected the MCAP "
        "magic b'\\x89MCAP0\\r\\n'",
        f"invalid: {missing}: does not exist",
    ]


def test_validate_ok_exits_zero(tmp_path: Path) -> None:
    paths = []
    for i in range(3):
        paths.append(tmp_path / f"s{i}.mcap")
        write_session(session(), paths[-1], compression=("zstd", "lz4", "none")[i])  # type: ignore[arg-type]
    r = run("validate", *map(str, paths))
    assert r.exit_code == 0
    assert r.output.splitlines() == [f"ok: {p}" for p in paths]


def test_validate_reports_metadata_problems(tmp_path: Path) -> None:
    path = tmp_path / "meta.mcap"
    write_session(session({"source": "hospital", "probe_length_m": "long"}), path)
    r = run("validate", str(path))
    assert r.exit_code == 1
    assert r.output == (
        # the tip topic is there, so the loader itself does not need probe_length_m
        f"invalid: {path}: metadata fulcrum_analysis.session has no patient_id; metadata source is "
        "'hospital', expected one of clinical, synthetic, lab; metadata probe_length_m is "
        "'long', expected a positive number of metres\n"
    )


def test_validate_with_custom_topics(tmp_path: Path, fixtures_dir: Path) -> None:
    path = tmp_path / "s.mcap"
    write_session(session(), path)
    r = run("validate", str(path), "--pose-topic", "/robot/pose")
    assert r.exit_code == 1
    assert r.output == (
        f"invalid: {path}: no /robot/pose topic (geometry_msgs/msg/PoseStamped, the probe pose); "
        "topics found: /biopsy/events, /probe/pose, /probe/tip; name the pose topic with "
        "--pose-topic\n"
    )
    # the tip topic set to the pose topic's name: one topic cannot be two streams
    r = run("validate", str(path), "--tip-topic", "/probe/pose")
    assert (r.exit_code, r.output) == (
        1,
        "error: the pose and tip topics are both '/probe/pose': each stream needs its own "
        "topic (--pose-topic, --tip-topic, --events-topic)\n",
    )
    # swapped: each topic exists, with the other one's type
    r = run("validate", str(path), "--tip-topic", "/probe/pose", "--pose-topic", "/probe/tip")
    assert r.exit_code == 1
    assert r.output == (
        f"invalid: {path}: topic /probe/pose has type 'geometry_msgs/msg/PoseStamped' (message "
        "encoding 'cdr'), expected geometry_msgs/msg/PointStamped in CDR\n"
    )
    conf = fixtures_dir / "mcap-conformance" / "OneMessage.mcap"
    r = run("validate", str(conf), "--pose-topic", "example")
    assert r.exit_code == 1
    assert r.output == (
        f"invalid: {conf}: topic example has type 'Example' (message encoding 'a'), expected "
        "geometry_msgs/msg/PoseStamped in CDR; no fulcrum_analysis.session metadata record "
        "(format_version, patient_id, source)\n"
    )


def test_validate_finds_a_corrupt_chunk_the_indexes_would_skip(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_session(session(), path, compression="none")
    data = bytearray(path.read_bytes())
    at = data.index(b"P007")  # not inside a chunk: the metadata record
    assert at
    from fulcrum_analysis.io.mcap import McapReader

    with McapReader(path) as reader:
        start = reader.chunk_indexes[0].chunk_start_offset
    data[start + 80] ^= 0x01
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(data))
    r = run("validate", str(bad))
    assert r.exit_code == 1
    assert r.output.startswith(f"invalid: {bad}: chunk at offset {start}: CRC mismatch (stored ")


@pytest.mark.parametrize(
    ("meta", "problems"),
    [
        ({"format_version": "1", "patient_id": "A", "source": "lab"}, []),
        (
            {
                "format_version": "1",
                "patient_id": "A",
                "source": "lab",
                "probe_length_m": "0.2",
                "robot": "Apollo V1",
            },
            [],
        ),
        (
            {"format_version": "2", "patient_id": "A", "source": "lab"},
            ["metadata format_version is '2', expected '1'"],
        ),
        (
            {"format_version": "1", "patient_id": " ", "source": "lab"},
            ["metadata patient_id is empty, expected a pseudonym"],
        ),
        (
            {"format_version": "1", "patient_id": "A", "source": "lab", "probe_length_m": "0"},
            ["metadata probe_length_m is '0', expected a positive number of metres"],
        ),
        (
            {"format_version": "1", "patient_id": "A", "source": "lab", "probe_length_m": "1_0"},
            ["metadata probe_length_m is '1_0', expected a positive number of metres"],
        ),
        (
            {"format_version": "1", "patient_id": "A", "source": "lab", "probe_length_m": "inf"},
            ["metadata probe_length_m is 'inf', expected a positive number of metres"],
        ),
        (
            {"format_version": "1", "patient_id": "A", "source": "lab", "probe_length_m": "-0.3"},
            ["metadata probe_length_m is '-0.3', expected a positive number of metres"],
        ),
        ({"format_version": "1", "patient_id": "A", "source": "lab", "probe_length_m": "3e-1"}, []),
        (
            {"format_version": "1", "patient_id": "A", "source": "usa"},
            ["metadata source is 'usa', expected one of clinical, synthetic, lab"],
        ),
        (
            {"patient_id": "A", "source": "lab"},
            ["metadata fulcrum_analysis.session has no format_version"],
        ),
    ],
)
def test_metadata_rules_agree_with_the_json_schema(
    repo_dir: Path, meta: dict[str, str], problems: list[str]
) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((repo_dir / "data_schema" / "session-metadata.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    assert check_metadata(meta) == problems
    assert jsonschema.Draft202012Validator(schema).is_valid(meta) == (not problems)


def test_info_prints_metadata_from_the_file_on_one_line(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    meta = {"patient_id": "P1", "source": "lab", "probe_length_m": "0.3", "note": "a\nb\x1b[2J"}
    write_session(session(meta), path)
    r = run("info", str(path))
    assert r.exit_code == 0
    assert "    note: a\\nb\\x1b[2J" in r.output.splitlines()


def test_validate_refuses_an_event_without_a_pose_near_it(tmp_path: Path) -> None:
    from tests.test_io_errors import STAMP, write_raw

    stamp = STAMP.copy()
    stamp[21:] += 5_000_000_000
    path = write_raw(
        tmp_path / "gap.mcap", stamp=stamp, ev_stamp=[int(stamp[3]), int(stamp[20]) + 2_500_000_000]
    )
    r = run("validate", str(path))
    assert (r.exit_code, r.output) == (
        1,
        f"invalid: {path}: biopsy event T1 at t = 2.54 s falls in a gap of the pose stream: its "
        "nearest pose sample is 2.5 s away, more than the 0.05 s allowed (max(2 x median sample "
        "period, 0.05 s)); the pose at the core is unknown\n",
    )
    # and analyze refuses it with the same message, naming the file
    r = run("analyze", str(path))
    assert r.exit_code == 1
    assert r.output.splitlines()[-1] == (
        f"error: {path}: biopsy event T1 at t = 2.54 s falls in a gap of the pose stream: its "
        "nearest pose sample is 2.5 s away, more than the 0.05 s allowed (max(2 x median sample "
        "period, 0.05 s)); the pose at the core is unknown"
    )


def test_validate_notes_a_base_frame_not_named_robot_base(tmp_path: Path) -> None:
    from tests.test_io_errors import write_raw

    lab = write_raw(tmp_path / "lab.mcap", pose_frame="base_link", tip_frame="base_link")
    ours = tmp_path / "ours.mcap"
    write_session(session(), ours)
    r = run("validate", str(lab), str(ours))
    assert (r.exit_code, r.output) == (
        0,
        f"ok: {lab} (frame 'base_link', not robot_base)\nok: {ours}\n",
    )
    mixed = write_raw(tmp_path / "mixed.mcap", pose_frame="base_link", tip_frame="world")
    r = run("validate", str(mixed))
    assert (r.exit_code, r.output) == (
        1,
        f"invalid: {mixed}: topic /probe/tip is in frame 'world', topic /probe/pose in frame "
        "'base_link': the tip and the pose must be in one and the same frame\n",
    )


def test_validate_refuses_a_session_in_millimetres(tmp_path: Path) -> None:
    from tests.test_io_errors import good_arrays, write_raw

    _s, pos, _q, tip = good_arrays()
    path = write_raw(tmp_path / "mm.mcap", pos=pos * 1000, tip=tip * 1000)
    far = float(np.linalg.norm(pos * 1000, axis=1).max())
    r = run("validate", str(path))
    assert (r.exit_code, r.output) == (
        1,
        f"invalid: {path}: topic /probe/pose: wrist positions up to {far:.4g} m from the robot "
        "base (more than 10 m): lengths in the file must be metres (is it in millimetres?)\n",
    )


def test_info_cuts_long_metadata_values_unless_full(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    long = "{" + ", ".join(f'"k{i}": {i}' for i in range(400)) + "}"
    meta = {"patient_id": "P1", "source": "synthetic", "probe_length_m": "0.3", "sim_params": long}
    write_session(session(meta), path)
    r = run("info", str(path))
    assert r.exit_code == 0
    lines = r.output.splitlines()
    assert f"    sim_params: {long[:100]}... ({len(long):,} characters)" in lines
    assert len(long) > 3000 and all(len(line) < 200 for line in lines)
    assert "    probe_length_m: 0.3" in lines
    r = run("info", str(path), "--full")
    assert r.exit_code == 0
    assert f"    sim_params: {long}" in r.output.splitlines()
    # exactly 100 characters: not cut
    write_session(session({**meta, "sim_params": "x" * 100}), path)
    assert f"    sim_params: {'x' * 100}" in run("info", str(path)).output.splitlines()


# -- counts: what the file holds, not what its metadata claims (issue 22) -----------------------


def _digests(path: Path) -> dict[str, str]:
    import hashlib

    files = sorted(path.iterdir()) if path.is_dir() else [path]
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files}


def _counts_line(path: Path) -> list[str]:
    """info's ``counts:`` lines (none for a file whose metadata agrees), the input unchanged."""
    before = _digests(path)
    r = run("info", str(path))
    assert r.exit_code == 0, r.output
    assert _digests(path) == before
    return [line for line in r.output.splitlines() if line.startswith("counts:")]


def _chunk_info_data(data: bytes) -> list[int]:
    """Where the (conn, count) pairs of each ROS 1 chunk info record (op 6) begin."""
    import struct

    from tests.test_io_hostile_bags import field

    at = struct.unpack_from("<Q", data, field(data, b"index_pos"))[0]
    out = []
    while at < len(data):
        (hlen,) = struct.unpack_from("<I", data, at)
        header = data[at + 4 : at + 4 + hlen]
        (dlen,) = struct.unpack_from("<I", data, at + 4 + hlen)
        if b"op=\x06" in header:
            out.append(at + 8 + hlen)
        at += 8 + hlen + dlen
    return out


def test_info_says_where_a_ros1_index_disagrees_with_its_index_data(tmp_path: Path) -> None:
    import struct

    from tests.test_io_hostile_bags import ros1_bag

    good = ros1_bag(tmp_path / "good.bag")
    assert _counts_line(good) == []
    data = bytearray(good.read_bytes())
    (pairs,) = _chunk_info_data(bytes(data))  # one chunk
    conn, count = struct.unpack_from("<II", data, pairs)
    assert (conn, count) == (0, 400)  # /probe/pose
    struct.pack_into("<I", data, pairs + 4, 405)
    bad = tmp_path / "forged.bag"
    bad.write_bytes(bytes(data))
    assert _counts_line(bad) == [
        "counts:      from the index data, not the index's chunk infos, whose numbers differ: "
        "/probe/pose 405 (400 found)"
    ]
    lines = run("info", str(bad)).output.splitlines()
    assert any(line.startswith("  (0) /probe/pose ") and " 400 msgs " in line for line in lines)


@pytest.mark.parametrize("kind", ["sqlite3", "mcap"])
def test_info_counts_a_rosbag2_folders_data_not_its_metadata_yaml(
    tmp_path: Path, kind: str
) -> None:
    from tests._bags import pose_streams, write_bag

    bag = write_bag(tmp_path / kind, kind, pose_streams(session()))
    assert _counts_line(bag) == []
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    # the topics' counts in metadata.yaml: /probe/pose, /probe/tip, /biopsy/events
    assert text.count("message_count: 100\n") == 2 and text.count("message_count: 2\n") == 1
    meta.write_text(text.replace("message_count: 100\n", "message_count: 60\n", 1))
    assert _counts_line(bag) == [
        "counts:      from the data files, not metadata.yaml, whose numbers differ: "
        "/probe/pose 60 (100 found)"
    ]
    lines = run("info", str(bag)).output.splitlines()
    assert "messages:    202" in lines
    assert any(line.startswith("  (1) /probe/pose ") and " 100 msgs " in line for line in lines)


def test_info_says_where_an_mcap_summary_disagrees_with_its_data(tmp_path: Path) -> None:
    import struct

    from tests._hostile import forged_statistics

    good = tmp_path / "good.mcap"
    write_session(session(), good)
    assert _counts_line(good) == []
    # fewer than held, the summary CRC recomputed (more is refused as a file cut short)
    fewer = tmp_path / "fewer.mcap"
    fewer.write_bytes(forged_statistics(good.read_bytes(), 60))
    assert _counts_line(fewer) == [
        "counts:      from the data section, not the summary's statistics, whose numbers "
        "differ: /probe/pose 60 (100 found)"
    ]
    # more than held in a summary without a CRC (a hint only, read as such)
    data = bytearray(forged_statistics(good.read_bytes(), 150))
    struct.pack_into("<I", data, len(data) - 8 - 4, 0)
    more = tmp_path / "more.mcap"
    more.write_bytes(bytes(data))
    assert _counts_line(more) == [
        "counts:      from the data section, not the summary's statistics, whose numbers "
        "differ: /probe/pose 150 (100 found)"
    ]
