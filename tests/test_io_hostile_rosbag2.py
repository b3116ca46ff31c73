"""Hostile rosbag2 folders (issue 22): forged counts, another layout under a known type's name,
rows that hold no message, compressed data that would inflate without bound.

Each folder is written here by rosbags' writer from a valid session, then damaged in one way;
each case checks the exact one-line error, exit 1, and that no file of the folder changed.
"""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.writer import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io._schemas import POSE_STAMPED, ROS2_TYPE_HASHES, full_text
from tests._bags import TS, pose_streams
from tests._hostile import zstd_zeros
from tests.test_io_hostile_bags import run_measured, session

runner = CliRunner()
POSE_HASH = ROS2_TYPE_HASHES[POSE_STAMPED]


def folder(path: Path, kind: str = "sqlite3", *, pose_store=TS, compression: str = "") -> Path:
    """The session as a rosbag2 folder by rosbags' writer (the pose topic's type registered
    from ``pose_store``; ``compression`` ``file`` or ``message``: zstd)."""
    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    streams = pose_streams(session())
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compression:
        mode = getattr(CompressionMode, compression.upper())
        writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        conns = [
            writer.add_connection(t, ty, typestore=pose_store if ty == POSE_STAMPED else TS)
            for t, ty, _ in streams
        ]
        merged = sorted((ns, i, raw) for i, (_, _, msgs) in enumerate(streams) for ns, raw in msgs)
        for ns, i, raw in merged:
            writer.write(conns[i], ns, raw)
    return path


def digests(path: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir())}


def refused(path: Path, *extra: str) -> str:
    """The one line of stderr of ``analyze path`` (which must exit 1, the folder unchanged)."""
    before = digests(path)
    result = runner.invoke(app, ["analyze", str(path), *extra])
    assert result.exit_code == 1, result.output
    assert digests(path) == before
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("error: "), result.stderr
    return result.stderr[len("error: ") : -1]


def test_the_type_hashes_are_those_rosbags_computes_from_the_definitions() -> None:
    for name, known in ROS2_TYPE_HASHES.items():
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(full_text(name), name) if "fulcrum" in name else {})
        hashes = {get_typestore(s).hash_rihs01(name) for s in (Stores.ROS2_HUMBLE,
                                                               Stores.ROS2_JAZZY)} \
            if "fulcrum" not in name else {store.hash_rihs01(name)}  # fmt: skip
        assert hashes == {known}, name


@pytest.mark.parametrize(
    ("count", "problem"),
    [
        (str(10**27), f"message_count {10**27} is more than the folder's data files"),
        ("2000000000", "message_count 2000000000 is more than the folder's data files"),
        ("-5", "message_count -5 is not a number of messages (a whole number >= 0)"),
        ("lots", "message_count 'lots' is not a number of messages (a whole number >= 0)"),
    ],
)
def test_a_forged_message_count_is_refused_naming_the_field(
    tmp_path: Path, count: str, problem: str
) -> None:
    bag = folder(tmp_path / "bag")
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    old = "  - message_count: 400\n    topic_metadata:\n      name: /probe/pose\n"
    assert text.count(old) == 1
    meta.write_text(text.replace(old, old.replace("400", count)))
    err = refused(bag)
    size = (bag / "bag.db3").stat().st_size
    tail = (
        f" ({size:,} bytes) can hold; the metadata is damaged or forged"
        if "more" in problem
        else "; the metadata is damaged"
    )
    assert err == f"{meta}: topic /probe/pose: {problem}{tail}"


def w_first_store():
    """A typestore whose PoseStamped has its orientation's w first (another layout)."""
    text = full_text(POSE_STAMPED)
    xyzw = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1"
    assert text.count(xyzw) == 1
    store = get_typestore(Stores.EMPTY)
    store.register(
        get_types_from_msg(text.replace(xyzw, "float64 w 1\n" + xyzw[:-12]), POSE_STAMPED)
    )
    return store


@pytest.mark.parametrize("kind", ["sqlite3", "mcap"])
def test_another_layout_under_a_known_name_is_refused_naming_the_topic(
    tmp_path: Path, kind: str
) -> None:
    store = w_first_store()
    other = store.hash_rihs01(POSE_STAMPED)
    assert other != POSE_HASH
    bag = folder(tmp_path / kind, kind, pose_store=store)
    assert refused(bag) == (
        f"{bag}: topic /probe/pose: its type_description_hash {other} is not that of "
        f"{POSE_STAMPED} ({POSE_HASH}): its message definition describes another layout than "
        "the type's name; refusing to decode it by the name"
    )
    # without the hash in metadata.yaml (as Humble writes it): the storage's definition says it
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(other, "''"))
    if kind == "sqlite3":  # the database keeps the hash too: only its definition left
        with sqlite3.connect(bag / f"{kind}.db3") as db:
            db.execute("UPDATE topics SET type_description_hash = ''")
            db.execute("UPDATE message_definitions SET type_description_hash = ''")
        db.close()
    assert refused(bag) == (
        f"{bag}: topic /probe/pose: its message definition in the storage (hash {other}) is "
        f"not that of {POSE_STAMPED} ({POSE_HASH}): it describes another layout than the "
        "type's name; refusing to decode it by the name"
    )
    good = folder(tmp_path / f"good-{kind}", kind)
    assert runner.invoke(app, ["analyze", str(good)]).exit_code == 0


@pytest.mark.parametrize(
    ("value", "shown", "column"),
    [("NULL", "NULL", "data"), ("'forty'", "TEXT", "data"), ("'soon'", "TEXT", "timestamp")],
)
def test_a_row_that_holds_no_message_is_refused_naming_it(
    tmp_path: Path, value: str, shown: str, column: str
) -> None:
    bag = folder(tmp_path / "bag")
    db_file = bag / "bag.db3"
    with sqlite3.connect(db_file) as db:  # an older schema, without NOT NULL
        db.executescript(
            "ALTER TABLE messages RENAME TO old;"
            "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER,"
            " data BLOB);"
            "INSERT INTO messages SELECT * FROM old; DROP TABLE old;"
            f"UPDATE messages SET {column} = {value} WHERE id = 7;"
        )
    db.close()
    want = "the message's bytes (a blob)" if column == "data" else "an integer of ns"
    assert refused(bag) == (
        f"{db_file}: table messages, row id 7: its {column} is {shown}, not {want}; the "
        "database is damaged"
    )


@pytest.mark.parametrize("mode", ["file", "message"])
def test_a_compressed_folder_loads_as_the_uncompressed_one(tmp_path: Path, mode: str) -> None:
    plain = runner.invoke(app, ["analyze", str(folder(tmp_path / "plain"))])
    packed = runner.invoke(app, ["analyze", str(folder(tmp_path / "packed", compression=mode))])
    assert packed.exit_code == plain.exit_code == 0, packed.output
    assert packed.stdout.split("\n", 2)[2] == plain.stdout.split("\n", 2)[2]  # after the names


@pytest.mark.slow  # a child process: its imports take most of the 8 s
@pytest.mark.parametrize("mode", ["file", "message"])
def test_a_compressed_bomb_is_refused_in_bounded_time_and_memory(tmp_path: Path, mode: str) -> None:
    bag = folder(tmp_path / "bag", compression=mode)
    bomb = zstd_zeros(256 << 20)  # 256 MiB of zeros from some 10 KB: 15 times the budget
    if mode == "file":
        (data,) = bag.glob("*.zstd")
        data.write_bytes(bomb)
        where = data
        what = "the compressed data file"
    else:
        where = bag / "bag.db3"
        with sqlite3.connect(where) as db:
            db.execute("UPDATE messages SET data = ? WHERE id = 3", (bomb,))
        db.close()
        what = "message 3"
    before = digests(bag)
    code, err, seconds, rss_mb = run_measured(bag)
    assert (code, err) == (1, (
        f"error: {where}: {what}: zstd data inflates to more than 16 times the folder's data "
        "files (+16 MiB); refused unread (a decompression bomb)\n"
    ))  # fmt: skip
    assert seconds < 5 and rss_mb < 500, (seconds, rss_mb)
    print(f"{mode} bomb of 256 MiB: {seconds:.2f} s, peak RSS {rss_mb:.0f} MB")
    assert digests(bag) == before
