"""Reading and writing sessions as ROS 2 MCAP files (the format of data_schema/README.md).

The file holds metres and quaternions (ROS conventions); a :class:`~fulcrum_analysis.session.
Session` holds millimetres and unit probe axes. This module is the only place that converts.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import (
    FulcrumAnalysisError,
    InvalidInputError,
    SessionFormatError,
    UnknownSiteError,
)
from fulcrum_analysis.io import _cdr, _schemas
from fulcrum_analysis.io._mcap import ChannelData, McapChannel, McapReader, McapSchema, MessageBatch
from fulcrum_analysis.io._mcap import write_mcap as _write_mcap
from fulcrum_analysis.session import BiopsyEvent, Session, TruthSeries
from fulcrum_analysis.sites import check_site

__all__ = [
    "FORMAT_VERSION",
    "FRAME_ID",
    "MAX_POSITION_M",
    "METADATA_NAME",
    "PROBE_LENGTH_TOLERANCE",
    "QUATERNION_NORM_TOLERANCE",
    "TRUTH_COLUMNS_KEY",
    "TRUTH_PREFIX",
    "SessionTopics",
    "axis_to_quaternion",
    "parse_probe_length_m",
    "quaternion_to_axis",
    "read_session",
    "write_session",
]

#: Name of the metadata record of a session.
METADATA_NAME = "fulcrum_analysis.session"
#: The ``format_version`` this code writes and reads.
FORMAT_VERSION = "1"
#: Frame of every pose and point written.
FRAME_ID = "robot_base"
#: Topic prefix of ground-truth series: ``/truth/<name>`` is a PointStamped (metres) for a
#: 3-column series, a JointState (values unchanged in ``position``) for any other width.
TRUTH_PREFIX = "/truth/"
#: Channel metadata key of a ground-truth topic: its number of columns.
TRUTH_COLUMNS_KEY = "fulcrum_analysis.columns"
#: How far from 1 a quaternion's norm may be; within it the quaternion is normalised.
QUATERNION_NORM_TOLERANCE = 1e-3
#: Farthest a wrist or tip position may be from the robot base, m. Beyond it the file is taken
#: to be in the wrong unit (millimetres instead of metres): no robot cell is 10 m across.
MAX_POSITION_M = 10.0
#: Largest relative difference between the median ``|T - W|`` of the tip topic and the
#: metadata's ``probe_length_m`` (both present): beyond it one of them is in the wrong unit or
#: describes another probe.
PROBE_LENGTH_TOLERANCE = 0.02
#: Below this norm a quaternion is treated as zero (no orientation at all).
_ZERO_NORM = 1e-9
_MM_PER_M = 1000.0
_BLOCK = 1 << 16

ProgressCallback = Callable[[int, int], None]

# rosbag2's description of the QoS the topics were "offered" with (reliable, transient local
# not needed: volatile, keep-last): the ros2 profile requires the key, `ros2 bag play` reads it.
_QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false\n"
)
_CHANNEL_META = {"offered_qos_profiles": _QOS}


@dataclass(frozen=True)
class SessionTopics:
    """Topic names of a session's streams (override them to read a lab's own recordings).

    Attributes
    ----------
    pose : str
        ``geometry_msgs/msg/PoseStamped`` of the wrist centre and probe orientation (required).
    tip : str
        ``geometry_msgs/msg/PointStamped`` of the measured tip (optional).
    events : str
        ``fulcrum_msgs/msg/BiopsyEvent`` of the biopsy cores (required for clinical sessions).
    """

    pose: str = "/probe/pose"
    tip: str = "/probe/tip"
    events: str = "/biopsy/events"

    def __post_init__(self) -> None:
        # one topic cannot be two streams: the reader would take it for one and miss the other
        names = (("pose", self.pose), ("tip", self.tip), ("events", self.events))
        for i, (role_a, topic_a) in enumerate(names):
            for role_b, topic_b in names[i + 1 :]:
                if topic_a == topic_b:
                    raise InvalidInputError(
                        f"the {role_a} and {role_b} topics are both {topic_a!r}: each stream "
                        "needs its own topic (--pose-topic, --tip-topic, --events-topic)"
                    )


# -- geometry ---------------------------------------------------------------------------------


def axis_to_quaternion(axis: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The shortest rotation that takes +z to each unit axis, as quaternions.

    Parameters
    ----------
    axis : (n, 3) float64
        Unit probe axes.

    Returns
    -------
    (n, 4) float64
        Unit quaternions ``x y z w`` (scalar last, ROS order); +z rotated by each is its axis.
    """
    u = np.asarray(axis, dtype=np.float64)
    ux, uy, uz = u[:, 0], u[:, 1], u[:, 2]
    # q ~ (z x u, 1 + z.u); 1 + uz loses precision near -z, so use (ux^2+uy^2)/(1-uz) there.
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(uz >= 0, 1.0 + uz, (ux * ux + uy * uy) / (1.0 - uz))
    q = np.stack([-uy, ux, np.zeros_like(ux), w], axis=1)
    norm = np.linalg.norm(q, axis=1)
    flip = norm < 1e-300  # exactly -z: any half-turn about an axis normal to z
    q[flip] = (1.0, 0.0, 0.0, 0.0)
    norm[flip] = 1.0
    q /= norm[:, None]
    return q


def quaternion_to_axis(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The +z axis of each (unit) quaternion's rotation.

    Parameters
    ----------
    q : (n, 4) float64
        Unit quaternions ``x y z w``.

    Returns
    -------
    (n, 3) float64
        Unit axes (renormalised against rounding).
    """
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    u = np.stack(
        [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)], axis=1
    )
    u /= np.linalg.norm(u, axis=1)[:, None]
    return u


# -- writing -------------------------------------------------------------------------------


def _truth_channel(name: str, series: TruthSeries) -> ChannelData:
    if not name or any(not (ch.isalnum() or ch in "_/") for ch in name) or name.startswith("/"):
        raise SessionFormatError(
            f"truth series name {name!r}: expected letters, digits, '_' and '/' (it becomes "
            f"the topic {TRUTH_PREFIX}<name>)"
        )
    stamp = series.stamp_ns
    if series.values.shape[1] == 3:
        payload = _cdr.encode_point_stamped(stamp, series.values / _MM_PER_M, FRAME_ID)
        type_name = _schemas.POINT_STAMPED
    else:
        payload = _cdr.encode_joint_state(stamp, series.values, FRAME_ID)
        type_name = _schemas.JOINT_STATE
    # the column count also says what an empty series is (the messages cannot)
    meta = {**_CHANNEL_META, TRUTH_COLUMNS_KEY: str(series.values.shape[1])}
    return ChannelData(
        TRUTH_PREFIX + name, type_name, _schemas.full_text(type_name), stamp, payload, meta
    )


def write_session(
    session: Session,
    path: str | os.PathLike[str],
    *,
    compression: Literal["zstd", "lz4", "none"] = "zstd",
    chunk_size: int = 4 * 1024 * 1024,
    write_tip: bool = True,
    progress: ProgressCallback | None = None,
) -> None:
    """Write a session as a ROS 2 MCAP file (atomically: temporary name, then rename).

    Topics: ``/probe/pose`` (PoseStamped: W in m, orientation taking +z to u), ``/probe/tip``
    (PointStamped, T in m), ``/biopsy/events`` (BiopsyEvent), and every ``session.truth[name]``
    as ``/truth/<name>`` (``geometry_msgs/msg/PointStamped`` in m if it has 3 columns, else
    ``sensor_msgs/msg/JointState`` with the values unchanged in ``position``, e.g. the control
    study's 9-column ``/truth/jacobian``). Log time = header stamp. The metadata record
    ``fulcrum_analysis.session`` holds ``session.metadata`` (with ``format_version`` "1" added
    when missing). Same session, same bytes.

    Parameters
    ----------
    session : Session
        What to write.
    path : path-like
        Output file (replaced if it exists).
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Target uncompressed chunk size, bytes.
    write_tip : bool
        Write ``/probe/tip``. Without it readers compute ``T = W + L u`` from
        ``probe_length_m``, which the metadata must then hold.
    progress
        Called with (chunks written, chunks in total).

    Raises
    ------
    SessionFormatError
        Negative stamps, non-string metadata, a bad truth name, or no ``probe_length_m``
        with ``write_tip=False``.
    """
    meta = {"format_version": FORMAT_VERSION}
    for key, value in session.metadata.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise SessionFormatError(
                f"metadata {key!r}: {value!r} is not a string; the metadata record holds "
                "strings only (convert numbers with str())",
                path=path,
            )
        meta[key] = value
    if not write_tip and "probe_length_m" not in meta:
        raise SessionFormatError(
            "write_tip=False needs probe_length_m in session.metadata (readers compute the "
            "tip from it)",
            path=path,
        )
    stamp = session.stamp_ns
    if stamp[0] < 0:
        raise SessionFormatError(
            f"stamp_ns starts at {int(stamp[0])}: MCAP log times must be >= 0 ns", path=path
        )
    channels = [
        ChannelData(
            SessionTopics.pose,
            _schemas.POSE_STAMPED,
            _schemas.full_text(_schemas.POSE_STAMPED),
            stamp,
            _cdr.encode_pose_stamped(
                stamp, session.wrist_mm / _MM_PER_M, axis_to_quaternion(session.axis), FRAME_ID
            ),
            _CHANNEL_META,
        )
    ]
    if write_tip:
        channels.append(
            ChannelData(
                SessionTopics.tip,
                _schemas.POINT_STAMPED,
                _schemas.full_text(_schemas.POINT_STAMPED),
                stamp,
                _cdr.encode_point_stamped(stamp, session.tip_mm / _MM_PER_M, FRAME_ID),
                _CHANNEL_META,
            )
        )
    ev_stamps = [e.stamp_ns for e in session.events]
    if ev_stamps and min(ev_stamps) < 0:
        raise SessionFormatError("biopsy event stamps must be >= 0 ns", path=path)
    channels.append(
        ChannelData(
            SessionTopics.events,
            _schemas.BIOPSY_EVENT,
            _schemas.full_text(_schemas.BIOPSY_EVENT),
            np.array(ev_stamps, dtype=np.int64),
            _cdr.encode_biopsy_events(ev_stamps, [e.site for e in session.events]),
            _CHANNEL_META,
        )
    )
    for name in sorted(session.truth):
        series = session.truth[name]
        if series.stamp_ns.size and series.stamp_ns.min() < 0:
            raise SessionFormatError(f"truth series {name!r}: stamps must be >= 0 ns", path=path)
        channels.append(_truth_channel(name, series))
    try:
        _write_mcap(
            path,
            channels,
            metadata=[(METADATA_NAME, meta)],
            compression=compression,
            chunk_size=chunk_size,
            progress=progress,
        )
    except FulcrumAnalysisError as err:
        raise err.with_path(path) from None


# -- reading -------------------------------------------------------------------------------


def _type_ok(schema: McapSchema | None, channel: McapChannel, expected: str) -> bool:
    if schema is None or channel.message_encoding != "cdr":
        return False
    return schema.name in (expected, expected.replace("/msg/", "/"))


class _Series:
    """Decoded stamps and values of one topic, placed by message index.

    With the message count known from the file's statistics, the arrays are allocated once and
    filled chunk by chunk (peak memory); the count is only a hint: the arrays grow if the file
    holds more, and are cut to what it holds.
    """

    def __init__(self, topic: str, width: int, expected: int | None) -> None:
        self.topic = topic
        self.width = width
        self.frames: set[str] = set()
        self.filled = 0
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        if expected is None:
            self.parts = []
        else:
            self.stamp = np.empty(expected, dtype=np.int64)
            self.values = np.empty((expected, width), dtype=np.float64)

    def put(self, index: np.ndarray, stamp: np.ndarray, values: np.ndarray) -> None:
        self.filled += index.size
        if self.parts is not None:
            self.parts.append((index, stamp, values))
            return
        if index.size and int(index.max()) >= self.stamp.shape[0]:
            size = max(int(index.max()) + 1, 2 * self.stamp.shape[0])
            grown = np.empty(size, dtype=np.int64)
            grown[: self.stamp.shape[0]] = self.stamp
            self.stamp = grown
            more = np.empty((size, self.width), dtype=np.float64)
            more[: self.values.shape[0]] = self.values
            self.values = more
        self.stamp[index] = stamp
        self.values[index] = values

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        """The (n,) stamps and (n, width) values, in file order; the series lets go of them."""
        if self.parts is not None:
            stamp = np.empty(self.filled, dtype=np.int64)
            values = np.empty((self.filled, self.width), dtype=np.float64)
            for i, st, v in self.parts:
                stamp[i] = st
                values[i] = v
            self.parts = []
            return stamp, values
        # the walk numbers a channel's messages 0, 1, ...: the first `filled` rows are all set
        out = self.stamp[: self.filled], self.values[: self.filled]
        del self.stamp, self.values
        return out


def _check_finite(values: np.ndarray, path: str, topic: str, what: str) -> None:
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SessionFormatError(
            f"topic {topic}: {what} is not finite (NaN or Inf) at message {i} "
            f"({int(bad.sum())} of {values.shape[0]} messages)",
            path=path,
        )


def _check_increasing(stamp: np.ndarray, path: str, topic: str) -> None:
    if stamp.size > 1:
        steps = np.diff(stamp)
        bad = steps <= 0
        if bad.any():
            i = int(np.flatnonzero(bad)[0]) + 1
            how = "repeat" if steps[i - 1] == 0 else "go backwards"
            raise SessionFormatError(
                f"topic {topic}: header stamps {how} at message {i} ({int(stamp[i])} ns after "
                f"{int(stamp[i - 1])} ns); samples must be in strictly increasing time order",
                path=path,
            )


def _normalised(q: np.ndarray, path: str, topic: str, first: int = 0) -> np.ndarray:
    """``q`` (rows ``first``...) normalised in place; zero or non-unit norms are errors."""
    norm = np.linalg.norm(q, axis=1)
    zero = norm < _ZERO_NORM
    if zero.any():
        i = first + int(np.flatnonzero(zero)[0])
        raise SessionFormatError(
            f"topic {topic}: orientation quaternion has zero norm at message {i}; "
            "every pose needs a unit quaternion (x y z w)",
            path=path,
        )
    off = np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE
    if off.any():
        j = int(np.flatnonzero(off)[0])
        i = first + j
        raise SessionFormatError(
            f"topic {topic}: orientation quaternion at message {i} has norm {norm[j]:.6g}, "
            f"expected 1 within {QUATERNION_NORM_TOLERANCE:g}",
            path=path,
        )
    q /= norm[:, None]
    return q


_DECIMAL = re.compile(r"\s*\+?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?\s*\Z")


def parse_probe_length_m(text: str) -> float | None:
    """``probe_length_m`` as a number of metres, or None if it is not a positive decimal.

    The rule is that of ``data_schema/session-metadata.schema.json`` (a plain decimal such as
    ``"0.3"`` or ``"3e-1"``; no sign other than ``+``, no ``inf``/``nan``, no ``_``).
    """
    if not isinstance(text, str) or _DECIMAL.match(text) is None:
        return None
    value = float(text)
    return value if math.isfinite(value) and value > 0 else None


def _probe_length_mm(meta: Mapping[str, str], path: str, topics: SessionTopics) -> float:
    raw = meta.get("probe_length_m")
    if raw is None:
        raise SessionFormatError(
            f"no {topics.tip} topic and no probe_length_m in the {METADATA_NAME} metadata: "
            f"cannot compute the tip; record {topics.tip} or add probe_length_m (metres)",
            path=path,
        )
    length = parse_probe_length_m(raw)
    if length is None:
        raise SessionFormatError(
            f"metadata probe_length_m={raw!r}: expected a positive number of metres", path=path
        )
    return length * _MM_PER_M


def _max_distance_m(points: np.ndarray) -> float:
    """Largest ``norm`` of the rows of ``points`` (n, 3), without an (n, 3) temporary."""
    return float(np.sqrt(np.einsum("ij,ij->i", points, points).max()))


def _check_metres(points_m: np.ndarray, path: str, topic: str, what: str) -> None:
    far = _max_distance_m(points_m)
    if far > MAX_POSITION_M:
        raise SessionFormatError(
            f"topic {topic}: {what} positions up to {far:.4g} m from the robot base (more than "
            f"{MAX_POSITION_M:g} m): lengths in the file must be metres (is it in millimetres?)",
            path=path,
        )


def _frame_of(s: _Series, path: str) -> str:
    if len(s.frames) > 1:
        found = ", ".join(repr(f) for f in sorted(s.frames))
        raise SessionFormatError(
            f"topic {s.topic}: messages are in {len(s.frames)} frames ({found}); every pose and "
            "point of a session must be in one and the same frame",
            path=path,
        )
    return next(iter(s.frames), "")


def _check_probe_length(
    wrist_mm: np.ndarray, tip_mm: np.ndarray, raw: str, path: str, topics: SessionTopics
) -> None:
    length_m = parse_probe_length_m(raw)
    if length_m is None:
        return  # a malformed probe_length_m is a metadata problem: validate reports it
    dist = np.empty(wrist_mm.shape[0], dtype=np.float64)
    for a in range(0, dist.size, _BLOCK):  # small temporaries (peak memory, DESIGN.md §6)
        dist[a : a + _BLOCK] = np.linalg.norm(
            tip_mm[a : a + _BLOCK] - wrist_mm[a : a + _BLOCK], axis=1
        )
    median_m = float(np.median(dist)) / _MM_PER_M
    off = abs(median_m - length_m) / length_m
    if off > PROBE_LENGTH_TOLERANCE:
        raise SessionFormatError(
            f"topic {topics.tip}: the median wrist-to-tip distance |T - W| is {median_m:.4g} m "
            f"but the metadata probe_length_m is {length_m:g} m (off by {100 * off:.3g} %, more "
            f"than {100 * PROBE_LENGTH_TOLERANCE:g} %): check that both are in metres and "
            "describe the same probe",
            path=path,
        )


def read_session(
    path: str | os.PathLike[str],
    *,
    topics: SessionTopics | None = None,
    truth: bool = False,
    progress: ProgressCallback | None = None,
) -> Session:
    """Read a session from a ROS 2 MCAP file (ours, rosbag2's, ``mcap_ros2``'s, ...).

    Positions are converted from metres to millimetres, orientations to the probe axis
    (+z of the pose's frame), the tip is taken from the tip topic or, without one, computed as
    ``W + L u`` with ``L`` = ``probe_length_m`` of the metadata. Any ``header.frame_id`` is
    accepted (labs name their base frame), as long as the pose and tip messages all share it.

    Parameters
    ----------
    path : path-like
        The MCAP file.
    topics : SessionTopics, optional
        Topic names (default: those of the session format).
    truth : bool
        Also read the ``/truth/<name>`` topics into ``Session.truth[name]``: a
        ``geometry_msgs/msg/PointStamped`` topic (a 3-column series, e.g. the true fulcrum)
        converted to mm, a ``sensor_msgs/msg/JointState`` topic (any other number of columns,
        e.g. the control study's 9-column ``/truth/jacobian``) with its positions unchanged.
    progress
        Called with (bytes read, bytes in the data section).

    Returns
    -------
    Session
        With ``source_path`` set to ``path``.

    Raises
    ------
    MissingFileError
        No such file.
    CorruptFileError
        Not MCAP, truncated, CRC mismatch.
    SessionFormatError
        A required topic is missing, a topic has the wrong type, NaN/Inf, a zero-norm
        quaternion, stamps out of order, tip stamps not matching pose stamps, no
        ``probe_length_m`` without tip topic, positions farther than ``MAX_POSITION_M`` from
        the base (a file in millimetres), a median ``|T - W|`` off ``probe_length_m`` by more
        than ``PROBE_LENGTH_TOLERANCE``, pose and tip in different frames, a biopsy event
        without a pose sample near it (see :class:`~fulcrum_analysis.session.Session`), ...
    UnknownSiteError
        A biopsy event has an unknown site label.
    """
    return _read_with_frame(path, topics=topics, truth=truth, progress=progress)[0]


def _read_with_frame(
    path: str | os.PathLike[str],
    *,
    topics: SessionTopics | None = None,
    truth: bool = False,
    progress: ProgressCallback | None = None,
) -> tuple[Session, str]:
    """:func:`read_session`, and the ``frame_id`` of the pose (and tip) messages."""
    topics = topics or SessionTopics()
    spath = os.fspath(path)
    with McapReader(spath) as reader:
        return _read(reader, spath, topics, truth, progress)


def _read(
    reader: McapReader,
    path: str,
    topics: SessionTopics,
    truth: bool,
    progress: ProgressCallback | None,
) -> tuple[Session, str]:
    def found_topics(chans: Mapping[int, McapChannel]) -> str:
        names = sorted({c.topic for c in chans.values()})
        return ", ".join(names) if names else "none"

    def missing_pose(chans: Mapping[int, McapChannel]) -> SessionFormatError:
        return SessionFormatError(
            f"no {topics.pose} topic (geometry_msgs/msg/PoseStamped, the probe pose); topics "
            f"found: {found_topics(chans)}; name the pose topic with --pose-topic",
            path=path,
        )

    if reader.channels and not any(c.topic == topics.pose for c in reader.channels.values()):
        raise missing_pose(reader.channels)
    stats = reader.statistics
    counts = dict(stats.channel_message_counts) if stats is not None else None

    roles: dict[int, tuple[str, str]] = {}  # channel id -> (role, type)
    series: dict[int, _Series] = {}
    events: list[tuple[np.ndarray, _cdr.DecodedEvents]] = []
    seen_topic: dict[str, int] = {}
    expected_type = {
        topics.pose: ("pose", _schemas.POSE_STAMPED),
        topics.tip: ("tip", _schemas.POINT_STAMPED),
        topics.events: ("events", _schemas.BIOPSY_EVENT),
    }

    def wanted(ch: McapChannel, schema: McapSchema | None) -> bool:
        role_type = expected_type.get(ch.topic)
        if role_type is None and truth and ch.topic.startswith(TRUTH_PREFIX):
            for t in (_schemas.POINT_STAMPED, _schemas.JOINT_STATE):
                if _type_ok(schema, ch, t):
                    role_type = ("truth", t)
            if role_type is None:
                return False  # ground truth of a type we do not read: ignored, as documented
        if role_type is None:
            return False
        role, type_name = role_type
        if not _type_ok(schema, ch, type_name):
            got = schema.name if schema is not None else "no schema"
            raise SessionFormatError(
                f"topic {ch.topic} has type {got!r} (message encoding {ch.message_encoding!r}),"
                f" expected {type_name} in CDR",
                path=path,
            )
        if ch.topic in seen_topic:
            raise SessionFormatError(
                f"topic {ch.topic} is on two channels ({seen_topic[ch.topic]} and {ch.id}); "
                "expected one",
                path=path,
            )
        seen_topic[ch.topic] = ch.id
        roles[ch.id] = role_type
        n = counts.get(ch.id, 0) if counts is not None else None
        width = {"pose": 7, "tip": 3}.get(role, 0)
        if role == "truth":
            width = 3 if type_name == _schemas.POINT_STAMPED else 0
            columns = ch.metadata.get(TRUTH_COLUMNS_KEY, "")
            if width == 0 and columns.isdigit():
                width = int(columns)
        if role != "events":
            series[ch.id] = _Series(ch.topic, width, n if role != "truth" else None)
        return True

    def sink(batch: MessageBatch) -> None:
        role, type_name = roles[batch.channel_id]
        topic = series[batch.channel_id].topic if role != "events" else topics.events
        try:
            if role == "events":
                events.append((batch.index, _cdr.decode_biopsy_events(batch.data)))
                return
            if type_name == _schemas.JOINT_STATE:
                block = _cdr.decode_joint_state(batch.data)
            else:
                block = (
                    _cdr.decode_pose_stamped(batch.data)
                    if role == "pose"
                    else _cdr.decode_point_stamped(batch.data)
                )
        except _cdr.CdrError as err:
            raise SessionFormatError(f"topic {topic}: {err.message}", path=path) from err
        s = series[batch.channel_id]
        if role == "truth" and s.width == 0:
            s.width = block.values.shape[1]
        if block.values.shape[1] != s.width:
            raise SessionFormatError(
                f"topic {topic}: messages carry {block.values.shape[1]} values, expected "
                f"{s.width} (the channel's {TRUTH_COLUMNS_KEY} or its earlier messages)",
                path=path,
            )
        s.frames.update(block.frame_ids)
        s.put(batch.index, block.stamp_ns, block.values)

    scan = reader.scan(wanted, sink, progress=progress)
    meta: dict[str, str] = {}
    for name, record in scan.metadata:
        if name == METADATA_NAME:
            meta.update(record)
    version = meta.get("format_version")
    if version is not None and version != FORMAT_VERSION:
        raise SessionFormatError(
            f"{METADATA_NAME} metadata has format_version {version!r}; this version of "
            f"fulcrum-analysis reads format_version {FORMAT_VERSION!r}",
            path=path,
        )

    by_role = {role: cid for cid, (role, _) in roles.items() if role != "truth"}
    if "pose" not in by_role:
        raise missing_pose(scan.channels)
    stamp, pose = series[by_role["pose"]].finish()
    if stamp.size == 0:
        raise SessionFormatError(f"topic {topics.pose} has no messages", path=path)
    _check_finite(pose[:, :3], path, topics.pose, "position")
    _check_finite(pose[:, 3:], path, topics.pose, "orientation")
    _check_increasing(stamp, path, topics.pose)
    frame = _frame_of(series[by_role["pose"]], path)
    _check_metres(pose[:, :3], path, topics.pose, "wrist")
    wrist_mm = pose[:, :3] * _MM_PER_M
    # block by block: the temporaries of the rotation stay small (peak memory, DESIGN.md §6)
    axis = np.empty((stamp.size, 3), dtype=np.float64)
    for a in range(0, stamp.size, _BLOCK):
        q = _normalised(pose[a : a + _BLOCK, 3:], path, topics.pose, first=a)
        axis[a : a + _BLOCK] = quaternion_to_axis(q)
    del pose, q

    if "tip" in by_role:
        tip_stamp, tip_m = series[by_role["tip"]].finish()
        if tip_stamp.shape != stamp.shape:
            raise SessionFormatError(
                f"topic {topics.tip} has {tip_stamp.size} messages, {topics.pose} has "
                f"{stamp.size}: tip stamps must match pose stamps one for one",
                path=path,
            )
        diff = tip_stamp != stamp
        if diff.any():
            i = int(np.flatnonzero(diff)[0])
            raise SessionFormatError(
                f"topic {topics.tip}: stamp of message {i} is {int(tip_stamp[i])} ns, the pose "
                f"at that index is stamped {int(stamp[i])} ns: tip stamps must match pose "
                "stamps",
                path=path,
            )
        del tip_stamp, diff
        _check_finite(tip_m, path, topics.tip, "point")
        tip_frame = _frame_of(series[by_role["tip"]], path)
        if tip_frame != frame:
            raise SessionFormatError(
                f"topic {topics.tip} is in frame {tip_frame!r}, topic {topics.pose} in frame "
                f"{frame!r}: the tip and the pose must be in one and the same frame",
                path=path,
            )
        _check_metres(tip_m, path, topics.tip, "tip")
        tip_m *= _MM_PER_M  # in place: the array is ours
        tip_mm = tip_m
        if "probe_length_m" in meta:
            _check_probe_length(wrist_mm, tip_mm, meta["probe_length_m"], path, topics)
    else:
        tip_mm = wrist_mm + _probe_length_mm(meta, path, topics) * axis

    biopsies: list[BiopsyEvent] = []
    if "events" in by_role:
        order = np.concatenate([i for i, _ in events]) if events else np.zeros(0, np.int64)
        ev_stamp = np.concatenate([d.stamp_ns for _, d in events]) if events else order
        ev_sites = [s for _, d in events for s in d.sites]
        rank = np.argsort(order, kind="stable")
        for k, j in enumerate(rank.tolist()):
            site = ev_sites[j]
            try:
                check_site(site)
            except UnknownSiteError as err:
                raise UnknownSiteError(
                    f"topic {topics.events}, message {k}: {err.message}", path=path
                ) from None
            biopsies.append(BiopsyEvent(int(ev_stamp[j]), site))
        st = [e.stamp_ns for e in biopsies]
        for k in range(1, len(st)):
            if st[k] < st[k - 1]:
                raise SessionFormatError(
                    f"topic {topics.events}: stamps go backwards at message {k} "
                    f"({st[k]} ns after {st[k - 1]} ns); events must be in time order",
                    path=path,
                )
    elif meta.get("source") == "clinical":
        raise SessionFormatError(
            f"no {topics.events} topic in a clinical session (source=clinical): the biopsy "
            f"events are required; topics found: {found_topics(scan.channels)}",
            path=path,
        )

    truth_series: dict[str, TruthSeries] = {}
    for cid, (role, _) in roles.items():
        if role != "truth":
            continue
        s = series[cid]
        t_stamp, values = s.finish()
        if values.size:
            _check_finite(values, path, s.topic, "value")
        if roles[cid][1] == _schemas.POINT_STAMPED:
            values = values * _MM_PER_M
        truth_series[s.topic[len(TRUTH_PREFIX) :]] = TruthSeries(t_stamp, values)

    session = Session(
        stamp_ns=stamp,
        wrist_mm=wrist_mm,
        axis=axis,
        tip_mm=tip_mm,
        events=tuple(biopsies),
        metadata=meta,
        truth=truth_series,
        source_path=path,
    )
    return session, frame
