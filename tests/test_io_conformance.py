"""The container layer against the MCAP conformance fixtures (tests/data/mcap-conformance)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.io import describe_file, read_session
from fulcrum_analysis.io.mcap import McapReader
from tests._mcap_messages import read_messages
from tests.conftest import FIXTURES

# listed at collection time to parametrize; an absent suite fails in fixture_file
CONFORMANCE = sorted((FIXTURES / "mcap-conformance").glob("*.mcap"))


@pytest.fixture(params=[p.name for p in CONFORMANCE] or ["missing"])
def fixture_file(request: pytest.FixtureRequest, fixtures_dir: Path) -> Path:
    path = fixtures_dir / "mcap-conformance" / request.param
    if not path.exists():
        pytest.fail(f"conformance fixture {path} not found")
    return path


def expected_records(path: Path) -> list[dict]:
    data = json.loads(path.with_suffix(".json").read_text())
    return [{"type": r["type"], **dict(r["fields"])} for r in data["records"]]


def test_the_suite_is_there(fixtures_dir: Path) -> None:
    names = {p.stem for p in (fixtures_dir / "mcap-conformance").glob("*.mcap")}
    assert {
        "NoData",
        "OneAttachment",
        "OneMetadata",
        "OneSchemalessMessage",
        "TenMessages-ch-chx-mx-st-sum",
    } <= names
    assert len(names) == 18


def test_reader_yields_exactly_the_listed_messages(fixture_file: Path) -> None:
    want = [
        (
            int(r["channel_id"]),
            int(r["sequence"]),
            int(r["log_time"]),
            int(r["publish_time"]),
            bytes(int(b) for b in r["data"]),
        )
        for r in expected_records(fixture_file)
        if r["type"] == "Message"
    ]
    got = [
        (m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
        for m in read_messages(fixture_file)
    ]
    assert got == want


def test_describe_lists_channels_schemas_metadata_attachments(fixture_file: Path) -> None:
    records = expected_records(fixture_file)
    d = describe_file(fixture_file)
    channels = {int(r["id"]): r for r in records if r["type"] == "Channel"}
    schemas = {int(r["id"]): r for r in records if r["type"] == "Schema"}
    assert [c.id for c in d.channels] == sorted(channels)
    for c in d.channels:
        r = channels[c.id]
        assert c.topic == r["topic"]
        assert c.message_encoding == r["message_encoding"]
        sid = int(r["schema_id"])
        assert c.schema_name == (schemas[sid]["name"] if sid else "")
    messages = [r for r in records if r["type"] == "Message"]
    assert d.message_count == len(messages)
    for c in d.channels:
        assert c.message_count == sum(int(m["channel_id"]) == c.id for m in messages)
        own = [int(m["log_time"]) for m in messages if int(m["channel_id"]) == c.id]
        assert (c.start_ns, c.end_ns) == ((min(own), max(own)) if own else (None, None))
    times = [int(m["log_time"]) for m in messages]
    assert (d.start_ns, d.end_ns) == ((min(times), max(times)) if times else (None, None))
    assert [(n, dict(v)) for n, v in d.metadata] == [
        (r["name"], r["metadata"]) for r in records if r["type"] == "Metadata"
    ]
    assert [(a.name, a.media_type, a.log_time, a.create_time, a.size) for a in d.attachments] == [
        (r["name"], r["media_type"], int(r["log_time"]), int(r["create_time"]), len(r["data"]))
        for r in records
        if r["type"] == "Attachment"
    ]
    header = next(r for r in records if r["type"] == "Header")
    assert (d.profile, d.library) == (header["profile"], header["library"])
    assert d.has_summary == any(
        r["type"] == "Footer" and r["summary_start"] != "0" for r in records
    )


def test_data_section_crc_is_checked_where_stored(fixture_file: Path) -> None:
    records = expected_records(fixture_file)
    stored = [int(r["data_section_crc"]) for r in records if r["type"] == "DataEnd"]
    with McapReader(fixture_file) as reader:
        scan = reader.scan(check_chunks=True)
    assert scan.data_crc_checked == bool(stored and stored[0])


def test_read_session_refuses_with_one_line_no_pose_topic(fixture_file: Path) -> None:
    with pytest.raises(SessionFormatError) as info:
        read_session(fixture_file)
    msg = str(info.value)
    assert msg.startswith(f"{fixture_file}: no /probe/pose topic")
    assert "\n" not in msg
    topics = sorted({r["topic"] for r in expected_records(fixture_file) if r["type"] == "Channel"})
    assert f"topics found: {', '.join(topics) if topics else 'none'};" in msg
