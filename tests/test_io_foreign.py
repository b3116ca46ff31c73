"""Files written by other writers (mcap_ros2's Writer, the mcap Writer in every layout) are read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.writer import Writer as Ros2Writer

from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.io import SessionTopics, _cdr, read_session
from fulcrum_analysis.io.mcap import (
    McapChannel,
    McapReader,
    McapSchema,
    MessageBatch,
)
from tests._mcap_messages import read_messages

# Message definitions typed here as a ROS 2 installation would give them (independent of the
# texts our writer uses), with the rosbag2 separator between the dependencies.
SEP = "=" * 80
POSE_DEF = f"""# A Pose with reference coordinate frame and timestamp
std_msgs/Header header
Pose pose
{SEP}
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp
string frame_id
{SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
{SEP}
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
{SEP}
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
{SEP}
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""
POINT_DEF = f"""std_msgs/Header header
Point point
{SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
{SEP}
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""
EVENT_DEF = f"""builtin_interfaces/Time stamp
string site
{SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
STRING_DEF = "string data\n"

TOPICS = SessionTopics(pose="/lab/tool_pose", tip="/lab/tool_tip", events="/lab/cores")
N = 300


def planted(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    stamp = 1_700_000_000 * 10**9 + np.cumsum(rng.integers(1_000_000, 3_000_000, N))
    pos = rng.normal(scale=0.2, size=(N, 3))
    quat = rng.normal(size=(N, 4))
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    tip = pos + rng.normal(scale=0.3, size=(N, 3))
    return {"stamp": stamp.astype(np.int64), "pos": pos, "quat": quat, "tip": tip}


def stamp_msg(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def messages(p: dict[str, np.ndarray], frames: tuple[str, ...]):
    """(topic, type, message, log_time) in recording order, with an unrelated topic mixed in."""
    out = []
    for i in range(N):
        ns = int(p["stamp"][i])
        frame = frames[i % len(frames)]
        x, y, z = p["pos"][i].tolist()
        qx, qy, qz, qw = p["quat"][i].tolist()
        out.append(
            (
                TOPICS.pose,
                "geometry_msgs/msg/PoseStamped",
                {
                    "header": {"stamp": stamp_msg(ns), "frame_id": frame},
                    "pose": {
                        "position": {"x": x, "y": y, "z": z},
                        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
                    },
                },
                ns + 500,
            )
        )
        tx, ty, tz = p["tip"][i].tolist()
        out.append(
            (
                TOPICS.tip,
                "geometry_msgs/msg/PointStamped",
                {
                    "header": {"stamp": stamp_msg(ns), "frame_id": frame},
                    "point": {"x": tx, "y": ty, "z": tz},
                },
                ns + 700,
            )
        )
        if i % 7 == 0:
            out.append(("/rosout_text", "std_msgs/msg/String", {"data": "x" * (i % 13)}, ns + 800))
        if i in (10, 150, 299):
            out.append(
                (
                    TOPICS.events,
                    "fulcrum_msgs/msg/BiopsyEvent",
                    {"stamp": stamp_msg(ns), "site": {10: "LAM", 150: "T2", 299: "RBL"}[i]},
                    ns + 900,
                )
            )
    return out


DEFS = {
    "geometry_msgs/msg/PoseStamped": POSE_DEF,
    "geometry_msgs/msg/PointStamped": POINT_DEF,
    "fulcrum_msgs/msg/BiopsyEvent": EVENT_DEF,
    "std_msgs/msg/String": STRING_DEF,
}


def check(path: Path, p: dict[str, np.ndarray]) -> None:
    s = read_session(path, topics=TOPICS)
    np.testing.assert_array_equal(s.stamp_ns, p["stamp"])
    np.testing.assert_allclose(s.wrist_mm, p["pos"] * 1000, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.tip_mm, p["tip"] * 1000, rtol=0, atol=1e-9)
    q = p["quat"]
    x, y, z, w = q.T
    u = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    np.testing.assert_allclose(s.axis, u, rtol=0, atol=1e-12)
    assert [(e.stamp_ns, e.site) for e in s.events] == [
        (int(p["stamp"][10]), "LAM"),
        (int(p["stamp"][150]), "T2"),
        (int(p["stamp"][299]), "RBL"),
    ]


@pytest.mark.parametrize(
    "compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
)
def test_mcap_ros2_writer_under_custom_topics(tmp_path: Path, compression: CompressionType) -> None:
    p = planted(1)
    path = tmp_path / "ros2.mcap"
    with path.open("wb") as f:
        w = Ros2Writer(f, chunk_size=4096, compression=compression)
        schemas = {name: w.register_msgdef(name, text) for name, text in DEFS.items()}
        for seq, (topic, kind, msg, log) in enumerate(messages(p, ("base_link",))):
            w.write_message(
                topic, schemas[kind], msg, log_time=log, publish_time=log - 1, sequence=seq
            )
        w.finish()
    check(path, p)
    # and under the default names there is no pose topic: the one-line error lists the topics
    with pytest.raises(
        SessionFormatError,
        match=r"no /probe/pose topic .*topics found: "
        r"/lab/cores, /lab/tool_pose, /lab/tool_tip, /rosout_text;",
    ):
        read_session(path)


LAYOUTS = {
    "chunked-indexed": {},
    "chunked-no-message-index": {"index_types": IndexType.CHUNK},
    "chunked-no-index-no-repeat": {
        "index_types": IndexType.NONE,
        "repeat_channels": False,
        "repeat_schemas": False,
        "use_statistics": False,
        "use_summary_offsets": False,
    },
    "unchunked": {"use_chunking": False},
    "unchunked-bare": {
        "use_chunking": False,
        "index_types": IndexType.NONE,
        "repeat_channels": False,
        "repeat_schemas": False,
        "use_statistics": False,
        "use_summary_offsets": False,
    },
    "data-crc": {"enable_data_crcs": True},
}


def write_layout(
    path: Path, layout: str, p: dict[str, np.ndarray], frames: tuple[str, ...]
) -> None:
    encoders = {name: serialize_dynamic(name, text)[name] for name, text in DEFS.items()}
    with path.open("wb") as f:
        w = McapWriter(f, chunk_size=3000, **LAYOUTS[layout])
        w.start(profile="ros2", library="test")
        sids = {
            name: w.register_schema(name, "ros2msg", text.encode()) for name, text in DEFS.items()
        }
        cids: dict[str, int] = {}
        for seq, (topic, kind, msg, log) in enumerate(messages(p, frames)):
            if topic not in cids:
                cids[topic] = w.register_channel(topic, "cdr", sids[kind])
            w.add_message(
                cids[topic], log_time=log, data=encoders[kind](msg), publish_time=log, sequence=seq
            )
        w.add_metadata(
            "fulcrum_analysis.session", {"format_version": "1", "patient_id": "L1", "source": "lab"}
        )
        w.finish()


def decoded_values(path: Path) -> dict[str, np.ndarray]:
    """Pose and tip values of a file through the loader's own scan and CDR decoders (no rules)."""
    topic_of: dict[int, str] = {}
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {TOPICS.pose: [], TOPICS.tip: []}

    def wanted(ch: McapChannel, schema: McapSchema | None) -> bool:
        topic_of[ch.id] = ch.topic
        return ch.topic in parts

    def sink(b: MessageBatch) -> None:
        topic = topic_of[b.channel_id]
        decode = _cdr.decode_pose_stamped if topic == TOPICS.pose else _cdr.decode_point_stamped
        parts[topic].append((b.index, decode(b.data).values))

    with McapReader(path) as reader:
        reader.scan(wanted, sink)
    out = {}
    for topic, blocks in parts.items():
        index = np.concatenate([i for i, _ in blocks])
        values = np.concatenate([v for _, v in blocks])
        out[topic] = values[np.argsort(index, kind="stable")]
    return out


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_every_container_layout_with_mixed_frame_ids(tmp_path: Path, layout: str) -> None:
    """The mcap Writer in each layout; frame ids of different lengths within one topic."""
    p = planted(2)
    path = tmp_path / f"{layout}.mcap"
    write_layout(path, layout, p, ("map", "base_link", "w"))
    # payloads of three layouts in one topic are all decoded, each at its place
    values = decoded_values(path)
    np.testing.assert_array_equal(values[TOPICS.pose][:, :3], p["pos"])
    np.testing.assert_array_equal(values[TOPICS.pose][:, 3:], p["quat"])
    np.testing.assert_array_equal(values[TOPICS.tip], p["tip"])
    # but a session whose poses are in three frames is refused, every frame named
    with pytest.raises(SessionFormatError) as info:
        read_session(path, topics=TOPICS)
    assert str(info.value) == (
        f"{path}: topic /lab/tool_pose: messages are in 3 frames ('base_link', 'map', 'w'); "
        "every pose and point of a session must be in one and the same frame"
    )
    # the generic reader agrees on every message
    msgs = read_messages(path)
    assert len(msgs) == len(messages(p, ("map",)))
    assert [m.sequence for m in msgs] == list(range(len(msgs)))
    # the same recording in one (lab-named) frame is read in every layout
    one = tmp_path / f"{layout}-one-frame.mcap"
    write_layout(one, layout, p, ("base_link",))
    check(one, p)
    assert read_session(one, topics=TOPICS).metadata["patient_id"] == "L1"
