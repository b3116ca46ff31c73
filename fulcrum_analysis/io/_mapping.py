"""Step 3 of reading, the **mapping**: decoded streams -> a :class:`Session`, checked once.

:func:`read_streams` drives a source (step 1, :mod:`fulcrum_analysis.io.sources`) with the codec
table (step 2, :data:`fulcrum_analysis.io._cdr.CODECS`): it says which topics it wants for which
role, decodes each batch of payloads in bulk, and keeps the stamps and values per role.
:func:`build_session` turns the streams into a :class:`~fulcrum_analysis.session.Session`:
metadata (or what is inferred without it), the probe pose (from the pose topic, or composed
from ``/tf`` + ``/tf_static``), the tool conventions (probe axis, tip offset), the tip, the
events and the ground truth, with every check of the session format in one pass whatever the
container was. :class:`PoseStream` is the seam for other ways of getting the probe pose (joint
logs and forward kinematics): build one and hand it to :func:`build_session`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.errors import SessionFormatError, UnknownSiteError
from fulcrum_analysis.io import _cdr, _tf
from fulcrum_analysis.io._format import (
    _BLOCK,
    _MM_PER_M,
    _ZERO_NORM,
    FORMAT_VERSION,
    MAX_POSITION_M,
    METADATA_NAME,
    PROBE_LENGTH_TOLERANCE,
    QUATERNION_NORM_TOLERANCE,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TRUTH_COLUMNS_KEY,
    TRUTH_PREFIX,
    LoadOptions,
    ProgressCallback,
    SessionTopics,
    norms,
    parse_probe_length_m,
    quaternion_to_axis,
    rotate,
    row_norms,
)
from fulcrum_analysis.io.robot import RobotSpec, load_robot, rotation_to_quaternion
from fulcrum_analysis.io.sources import RawBatch, Source, Topic
from fulcrum_analysis.session import BiopsyEvent, Session, TruthSeries, seal
from fulcrum_analysis.sites import check_site

__all__ = ["PointStream", "PoseStream", "Streams", "build_session", "lab_note", "read_streams"]

#: The codec kinds each role takes (see :data:`fulcrum_analysis.io._cdr.CODECS`), and the type
#: named in the error when a topic has another one.
ROLE_KINDS: dict[str, tuple[tuple[str, ...], str]] = {
    "pose": (("pose", "transform"), "geometry_msgs/msg/PoseStamped"),
    "tip": (("point",), "geometry_msgs/msg/PointStamped"),
    "events": (("events",), "fulcrum_msgs/msg/BiopsyEvent"),
    "tf": (("transforms",), "tf2_msgs/msg/TFMessage"),
    "truth": (("point", "joints"), "geometry_msgs/msg/PointStamped"),
    "joints": (("joints",), "sensor_msgs/msg/JointState"),
}
#: Serialisations the codecs read.
_DIALECTS = ("cdr", "ros1")


@dataclass
class PoseStream:
    """The probe pose over time, as recorded (file units).

    Attributes
    ----------
    topic : str
        Where it came from (named in error messages).
    stamp_ns : (n,) int64
        Sample times, ns.
    position_m : (n, 3) float64
        Wrist centre W, m.
    orientation_xyzw : (n, 4) float64
        Orientation of the probe frame (quaternion, scalar last, not yet normalised).
    frames : set of str
        ``header.frame_id`` values seen (one expected).
    """

    topic: str
    stamp_ns: np.ndarray
    position_m: np.ndarray
    orientation_xyzw: np.ndarray
    frames: set[str]


@dataclass
class PointStream:
    """A stream of points (the tip), as recorded (metres)."""

    topic: str
    stamp_ns: np.ndarray
    point_m: np.ndarray
    frames: set[str]


@dataclass
class JointStream:
    """A joint log (``sensor_msgs/msg/JointState``), as recorded (rad, m)."""

    topic: str
    stamp_ns: np.ndarray
    positions: np.ndarray
    names: tuple[str, ...]


@dataclass
class Streams:
    """What :func:`read_streams` found in a recording, decoded but not yet checked."""

    path: str
    topics: dict[int, Topic]
    metadata: list[tuple[str, dict[str, str]]]
    has_metadata: bool
    pose: PoseStream | None = None
    tip: PointStream | None = None
    events: list[tuple[np.ndarray, _cdr.DecodedEvents]] | None = None
    transforms: dict[str, list[_tf.Transforms]] = field(default_factory=dict)
    truth: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    zero_header: dict[str, bool] = field(default_factory=dict)
    joints: JointStream | None = None
    #: what the reader (not the mapping) decided and the user should know, one line each
    notes: list[str] = field(default_factory=list)

    def found(self) -> str:
        """The topic names found, for error messages."""
        names = sorted({t.topic for t in self.topics.values()})
        return ", ".join(names) if names else "none"


def lab_note(events_topic: str) -> str:
    """The note of a recording read as a lab session for want of biopsy events."""
    return (
        f"no {events_topic} topic: analysed as a lab recording (fulcrum, its uncertainty, the "
        "moving fulcrum, no per-site errors)"
    )


def _ros_name(topic: Topic) -> Topic:
    """The topic under its ROS 2 name: ROS 1 names may lack the leading slash (``groundtruth``
    is ``/groundtruth``, as ``rostopic`` resolves it in the root namespace)."""
    if topic.encoding == "ros1" and not topic.topic.startswith("/"):
        return dataclasses.replace(topic, topic="/" + topic.topic)
    return topic


def _found(topics: Mapping[int, Topic]) -> str:
    names = sorted({t.topic for t in topics.values()})
    return ", ".join(names) if names else "none"


def _missing_pose(path: str, topics: SessionTopics, found: str) -> SessionFormatError:
    return SessionFormatError(
        f"no {topics.pose} topic (geometry_msgs/msg/PoseStamped, the probe pose); topics "
        f"found: {found}; name the pose topic with --pose-topic",
        path=path,
    )


class _Collector:
    """The ``wanted`` and ``sink`` of one read: roles, codecs, and the series they fill."""

    def __init__(self, path: str, options: LoadOptions, truth: bool) -> None:
        self.path = path
        self.options = options
        self.truth = truth
        t = options.topics
        self.by_topic: dict[str, str] = {t.tip: "tip", t.events: "events"}
        self.joint_names: dict[int, tuple[str, ...]] = {}
        if options.robot is not None:
            # W, u and T all come from the joint log: a pose or tip topic is not read
            del self.by_topic[t.tip]
            self.by_topic[options.robot.joints_topic] = "joints"
        elif options.pose_frames is None:
            self.by_topic[t.pose] = "pose"
        else:
            self.by_topic[TF_TOPIC] = "tf"
            self.by_topic[TF_STATIC_TOPIC] = "tf"
        self.roles: dict[int, tuple[str, _cdr.Codec, str]] = {}  # id -> role, codec, dialect
        self.series: dict[int, _Series] = {}
        self.seen_topic: dict[str, int] = {}
        self.events: list[tuple[np.ndarray, _cdr.DecodedEvents]] = []
        self.transforms: dict[int, list[_tf.Transforms]] = {}
        self.zero_header: dict[int, bool] = {}

    def wanted(self, topic: Topic) -> bool:
        topic = _ros_name(topic)
        role = self.by_topic.get(topic.topic)
        codec = _cdr.codec_for(topic.type_name) if topic.type_name else None
        if role is None and self.truth and topic.topic.startswith(TRUTH_PREFIX):
            if codec is None or codec.kind not in ROLE_KINDS["truth"][0]:
                return False  # ground truth of a type we do not read: ignored, as documented
            if topic.encoding not in _DIALECTS:
                return False
            role = "truth"
        if role is None:
            return False
        kinds, expected = ROLE_KINDS[role]
        if codec is None or codec.kind not in kinds or topic.encoding not in _DIALECTS:
            got = topic.type_name or "no schema"
            raise SessionFormatError(
                f"topic {topic.topic} has type {got!r} (message encoding {topic.encoding!r}),"
                f" expected {expected} in CDR",
                path=self.path,
            )
        if topic.topic in self.seen_topic:
            raise SessionFormatError(
                f"topic {topic.topic} is on two channels ({self.seen_topic[topic.topic]} and "
                f"{topic.id}); expected one",
                path=self.path,
            )
        self.seen_topic[topic.topic] = topic.id
        self.roles[topic.id] = (role, codec, topic.encoding)
        self.zero_header[topic.id] = True
        if role == "tf":
            self.transforms[topic.id] = []
        elif role != "events":
            width = {"pose": 7, "point": 3}.get(codec.kind if role != "pose" else "pose", 0)
            columns = topic.metadata.get(TRUTH_COLUMNS_KEY, "")
            if width == 0 and columns.isdigit():
                width = int(columns)
            expected_n = topic.count if role not in ("truth", "joints") else None
            self.series[topic.id] = _Series(topic.topic, width, expected_n)
        return True

    def sink(self, batch: RawBatch) -> None:
        role, codec, dialect = self.roles[batch.topic_id]
        name = next(t for t, i in self.seen_topic.items() if i == batch.topic_id)
        try:
            block = codec.decode(batch.data, dialect)
        except _cdr.CdrError as err:
            raise SessionFormatError(f"topic {name}: {err.message}", path=self.path) from err
        log = self.options.time == "log"
        if role == "events":
            if log:
                block = _cdr.DecodedEvents(batch.log_time, block.sites)
            self.events.append((batch.index, block))
            return
        if isinstance(block, _cdr.TransformBlock):
            if self.zero_header[batch.topic_id] and block.stamp_ns.any():
                self.zero_header[batch.topic_id] = False
            stamp = batch.log_time[block.message] if log else block.stamp_ns
            if role == "tf":
                self.transforms[batch.topic_id].append(_tf.Transforms.of(block, stamp, batch.index))
                return
            # a TransformStamped pose topic: the child's pose in the parent frame
            frames = tuple(block.frames[i] for i in np.unique(block.parent).tolist())
            index = batch.index[block.message]
            block = _cdr.CdrBlock(stamp, block.values, frames)
        else:
            index = batch.index
            if self.zero_header[batch.topic_id] and block.stamp_ns.any():
                self.zero_header[batch.topic_id] = False
            if log:
                block = _cdr.CdrBlock(batch.log_time, block.values, block.frame_ids, block.names)
        s = self.series[batch.topic_id]
        if role == "joints":
            first = self.joint_names.setdefault(batch.topic_id, block.names)
            if block.names != first and sorted(block.names) == sorted(first):
                # the same joints in another order: the positions in the first messages' order
                where = {joint: j for j, joint in enumerate(block.names)}
                values = block.values[:, [where[joint] for joint in first]]
                block = _cdr.CdrBlock(block.stamp_ns, values, block.frame_ids, first)
            if block.names != first:
                raise SessionFormatError(
                    f"topic {name}: messages name different joints ({', '.join(first)} and "
                    f"{', '.join(block.names)}); every message of the joint log must carry "
                    "the same joints (in any order)",
                    path=self.path,
                )
        if role in ("truth", "joints") and s.width == 0:
            s.width = block.values.shape[1]
        if block.values.shape[1] != s.width:
            raise SessionFormatError(
                f"topic {name}: messages carry {block.values.shape[1]} values, expected "
                f"{s.width} (the channel's {TRUTH_COLUMNS_KEY} or its earlier messages)",
                path=self.path,
            )
        s.frames.update(block.frame_ids)
        s.put(index, block.stamp_ns, block.values)


def read_streams(
    source: Source,
    options: LoadOptions,
    *,
    truth: bool = False,
    progress: ProgressCallback | None = None,
) -> Streams:
    """Read and decode the streams a session needs from an open source.

    Parameters
    ----------
    source : Source
        The recording.
    options : LoadOptions
        Topics and conventions.
    truth : bool
        Also read the ``/truth/...`` topics.
    progress
        Passed to the source.

    Raises
    ------
    SessionFormatError
        A wanted topic of the wrong type, on two channels, or whose payloads do not decode;
        no pose topic (before reading, when the container lists its topics).
    """
    path = source.path
    topics = options.topics
    known = source.known_topics()
    if (
        known
        and options.pose_frames is None
        and options.robot is None
        and not any(_ros_name(t).topic == topics.pose for t in known.values())
    ):
        raise _missing_pose(path, topics, _found(known))
    col = _Collector(path, options, truth)
    scan = source.read(col.wanted, col.sink, progress=progress)
    streams = Streams(path, scan.topics, scan.metadata, scan.has_metadata)
    for cid, (role, _, _) in col.roles.items():
        name = next(t for t, i in col.seen_topic.items() if i == cid)
        streams.zero_header[name] = col.zero_header[cid]
        if role == "tf":
            streams.transforms[name] = col.transforms[cid]
            continue
        if role == "events":
            streams.events = col.events
            continue
        s = col.series[cid]
        stamp, values = s.finish()
        if role == "pose":
            streams.pose = PoseStream(name, stamp, values[:, :3], values[:, 3:], s.frames)
        elif role == "tip":
            streams.tip = PointStream(name, stamp, values, s.frames)
        elif role == "joints":
            streams.joints = JointStream(name, stamp, values, col.joint_names.get(cid, ()))
        else:
            if col.roles[cid][1].kind == "point":
                values = values * _MM_PER_M
            streams.truth[name] = (stamp, values)
    return streams


def _metadata(streams: Streams, options: LoadOptions) -> tuple[dict[str, str], tuple[str, ...]]:
    """The session metadata, and which keys were inferred (recordings without our record)."""
    meta: dict[str, str] = {}
    for name, record in streams.metadata:
        if name == METADATA_NAME:
            meta.update(record)
    version = meta.get("format_version")
    if version is not None and version != FORMAT_VERSION:
        raise SessionFormatError(
            f"{METADATA_NAME} metadata has format_version {version!r}; this version of "
            f"fulcrum-analysis reads format_version {FORMAT_VERSION!r}",
            path=streams.path,
        )
    inferred: list[str] = []
    if options.patient_id is not None:
        meta["patient_id"] = options.patient_id
    if options.probe_length_mm is not None:
        meta["probe_length_m"] = repr(options.probe_length_mm / _MM_PER_M)
    if not streams.has_metadata:
        # every bag a lab made: what our metadata record would say, inferred and said so
        meta.setdefault("format_version", FORMAT_VERSION)
        if "patient_id" not in meta:
            meta["patient_id"] = _name_of(streams.path)
            inferred.append("patient_id")
        if "source" not in meta and options.source is None:
            # no clinical claim without our record: a recording without events is a lab one
            meta["source"] = "clinical" if streams.events is not None else "lab"
            inferred.append("source")
        meta["inferred"] = ",".join(inferred)
    if options.source is not None:
        meta["source"] = options.source  # --source: over the metadata and the inference
    return meta, tuple(inferred)


def _name_of(path: str) -> str:
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        return p.name
    if p.suffix.lower() in (".mha", ".mhd") and p.stem.lower().endswith(".igs"):
        return p.stem[: -len(".igs")]  # PLUS names its sequences NAME.igs.mha
    return p.stem


def _pose_from_joints(streams: Streams, options: LoadOptions, spec: RobotSpec) -> PoseStream:
    """The probe pose at W (orientation of the probe link) by forward kinematics, and the tip
    (the probe link's origin, plus ``--tip-offset-mm`` in its frame) as ``streams.tip``."""
    path = streams.path
    model = load_robot(spec)
    log = streams.joints
    if log is None:
        raise SessionFormatError(
            f"no {spec.joints_topic} topic (sensor_msgs/msg/JointState, the joint log that "
            f"--robot reads); topics found: {streams.found()}; name it with --joints-topic",
            path=path,
        )
    if log.stamp_ns.size and not log.names:
        raise SessionFormatError(
            f"topic {log.topic}: the JointState messages carry no joint names", path=path
        )
    stamp = log.stamp_ns
    q = model.coordinates(log.names, log.positions, path, log.topic)
    wrist_mm, rotation, probe_mm = model.poses(q)
    if options.tip_offset_mm is not None:
        probe_mm = probe_mm + rotation @ np.array(options.tip_offset_mm, dtype=np.float64)
    frames = {spec.base_link}
    topic = f"{log.topic} ({model.name}: {spec.base_link} -> {spec.probe_link})"
    # --time header on a log whose header stamps are all 0: the same advice as for poses
    streams.zero_header[topic] = streams.zero_header.get(log.topic, False)
    streams.tip = PointStream(topic, stamp, probe_mm / _MM_PER_M, frames)
    return PoseStream(topic, stamp, wrist_mm / _MM_PER_M, rotation_to_quaternion(rotation), frames)


def _pose_of(streams: Streams, options: LoadOptions, notes: list[str]) -> PoseStream:
    path, topics = streams.path, options.topics
    if options.robot is not None:
        return _pose_from_joints(streams, options, options.robot)
    if options.pose_frames is not None:
        base, probe = options.pose_frames
        dynamic = streams.transforms.get(TF_TOPIC, [])
        static = streams.transforms.get(TF_STATIC_TOPIC, [])
        if not dynamic and not static:
            raise SessionFormatError(
                f"--pose-frames {base} {probe}: no {TF_TOPIC} or {TF_STATIC_TOPIC} topic "
                f"(tf2_msgs/msg/TFMessage); topics found: {streams.found()}",
                path=path,
            )
        stamp, position, quat = _tf.chain(
            _tf.Transforms.join(dynamic), _tf.Transforms.join(static), base, probe, path, notes
        )
        return PoseStream(f"{TF_TOPIC} ({base} -> {probe})", stamp, position, quat, {base})
    if streams.pose is None:
        raise _missing_pose(path, topics, streams.found())
    return streams.pose


def _check_header_stamps(streams: Streams, pose: PoseStream, options: LoadOptions) -> None:
    if options.time == "header" and streams.zero_header.get(pose.topic, False):
        raise SessionFormatError(
            f"topic {pose.topic}: every header stamp is 0 (the recorder left them empty): "
            "use the log time as sample time with --time log",
            path=streams.path,
        )


@fill_doc
def build_session(
    streams: Streams, options: LoadOptions | None = None
) -> tuple[Session, str, tuple[str, ...]]:
    """Check the streams of a recording and make them a session (mm, unit probe axes).

    Parameters
    ----------
    streams : Streams
        What :func:`read_streams` decoded (or another producer of a :class:`PoseStream`).
    %(load_options)s

    Returns
    -------
    session : Session
    frame : str
        The frame of the pose (and tip).
    inferred : tuple of str
        Metadata keys inferred because the container has no metadata record.

    Raises
    ------
    SessionFormatError, UnknownSiteError
        Every problem :func:`fulcrum_analysis.io.read_session` documents.
    """
    options = options or LoadOptions()
    path, topics = streams.path, options.topics
    meta, inferred = _metadata(streams, options)
    notes: list[str] = list(streams.notes)
    for role, stream, topic in (
        ("tip", streams.tip, topics.tip),
        ("events", streams.events, topics.events),
    ):
        if role in topics.named and stream is None:
            raise SessionFormatError(
                f"no {topic} topic (named with --{role}-topic); topics found: {streams.found()}",
                path=path,
            )
    pose = _pose_of(streams, options, notes)
    stamp = pose.stamp_ns
    if stamp.size == 0:
        raise SessionFormatError(f"topic {pose.topic} has no messages", path=path)
    _check_header_stamps(streams, pose, options)
    _check_finite(pose.position_m, path, pose.topic, "position")
    _check_finite(pose.orientation_xyzw, path, pose.topic, "orientation")
    jitter = _order_jitter(pose, streams.tip)
    if jitter is not None:
        notes.append(jitter)
        stamp = pose.stamp_ns
    _check_increasing(stamp, path, pose.topic, options.time)
    frame = _frame_of(pose.topic, pose.frames, path)
    _check_metres(pose.position_m, path, pose.topic, "wrist")
    wrist_mm = pose.position_m * _MM_PER_M
    along = np.array(options.probe_axis_unit())
    plus_z = bool((along == (0.0, 0.0, 1.0)).all())
    offset = np.array(options.tip_offset_mm or (0.0, 0.0, 0.0), dtype=np.float64)
    # block by block: the temporaries of the rotation stay small (peak memory)
    axis = np.empty((stamp.size, 3), dtype=np.float64)
    tip_from_offset = np.empty((stamp.size, 3)) if options.tip_offset_mm is not None else None
    for a in range(0, stamp.size, _BLOCK):
        q = _normalised(pose.orientation_xyzw[a : a + _BLOCK], path, pose.topic, first=a)
        axis[a : a + _BLOCK] = quaternion_to_axis(q) if plus_z else rotate(q, along)
        if tip_from_offset is not None:
            tip_from_offset[a : a + _BLOCK] = wrist_mm[a : a + _BLOCK] + rotate(q, offset)
    # the (n, 7) array of the decoded poses is no longer needed (peak memory)
    pose.position_m = pose.orientation_xyzw = np.zeros((0, 3))
    del q

    if streams.tip is not None:
        tip_mm = _tip_of(streams.tip, stamp, frame, pose.topic, path)
        if "probe_length_m" in meta:
            _check_probe_length(wrist_mm, tip_mm, meta["probe_length_m"], path, streams.tip.topic)
    elif tip_from_offset is not None:
        tip_mm = tip_from_offset
    else:
        tip_mm = wrist_mm + _probe_length_mm(meta, path, topics) * axis

    biopsies = _events_of(streams, meta, topics)
    if streams.events is None and meta.get("source") == "lab":
        notes.append(lab_note(topics.events))
    truth_series = {}
    for topic, (t_stamp, values) in streams.truth.items():
        if values.size:
            _check_finite(values, path, topic, "value")
        truth_series[topic[len(TRUTH_PREFIX) :]] = TruthSeries(t_stamp, values)
    session = Session(  # the arrays are this read's own: handed over, not copied
        stamp_ns=seal(stamp),
        wrist_mm=seal(wrist_mm),
        axis=seal(axis),
        tip_mm=seal(tip_mm),
        events=tuple(biopsies),
        metadata=meta,
        truth=truth_series,
        source_path=path,
        notes=tuple(notes),
        # checked above, once: the pose finite (so W, within MAX_POSITION_M, and u), the stamps
        # strictly increasing, u a unit quaternion's rotation of a unit axis, the events in order
        _read_checked=True,
    )
    return session, frame, inferred


def _tip_of(
    tip: PointStream, stamp: np.ndarray, frame: str, pose_topic: str, path: str
) -> np.ndarray:
    if tip.stamp_ns.shape != stamp.shape:
        raise SessionFormatError(
            f"topic {tip.topic} has {tip.stamp_ns.size} messages, {pose_topic} has "
            f"{stamp.size}: tip stamps must match pose stamps one for one",
            path=path,
        )
    diff = tip.stamp_ns != stamp
    if diff.any():
        i = int(np.flatnonzero(diff)[0])
        raise SessionFormatError(
            f"topic {tip.topic}: stamp of message {i} is {int(tip.stamp_ns[i])} ns, the pose "
            f"at that index is stamped {int(stamp[i])} ns: tip stamps must match pose "
            "stamps",
            path=path,
        )
    _check_finite(tip.point_m, path, tip.topic, "point")
    tip_frame = _frame_of(tip.topic, tip.frames, path)
    if tip_frame != frame:
        raise SessionFormatError(
            f"topic {tip.topic} is in frame {tip_frame!r}, topic {pose_topic} in frame "
            f"{frame!r}: the tip and the pose must be in one and the same frame",
            path=path,
        )
    _check_metres(tip.point_m, path, tip.topic, "tip")
    tip.point_m *= _MM_PER_M  # in place: the array is ours (peak memory)
    return tip.point_m


def _events_of(
    streams: Streams, meta: Mapping[str, str], topics: SessionTopics
) -> list[BiopsyEvent]:
    path = streams.path
    biopsies: list[BiopsyEvent] = []
    if streams.events is not None:
        events = streams.events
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
            f"events are required; topics found: {streams.found()}; --source lab analyses it "
            "without them (no per-site errors)",
            path=path,
        )
    return biopsies


# -- the checks ---------------------------------------------------------------------------------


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
        """Place decoded rows (``values`` may be a view of a chunk: it is copied, once)."""
        self.filled += index.size
        if self.parts is not None:
            self.parts.append((index, np.array(stamp), np.array(values, dtype=np.float64)))
            return
        if index.size and int(index.max()) >= self.stamp.shape[0]:
            size = max(int(index.max()) + 1, 2 * self.stamp.shape[0])
            grown = np.empty(size, dtype=np.int64)
            grown[: self.stamp.shape[0]] = self.stamp
            self.stamp = grown
            more = np.empty((size, self.width), dtype=np.float64)
            more[: self.values.shape[0]] = self.values
            self.values = more
        k = index.size
        if k and int(index[-1]) - int(index[0]) == k - 1 and (np.diff(index) == 1).all():
            at = slice(int(index[0]), int(index[0]) + k)  # consecutive messages: no scatter
            self.stamp[at] = stamp
            self.values[at] = values
            return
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
    with np.errstate(all="ignore"):  # a NaN or an Inf makes the sum one: one pass, no (n, k)
        if np.isfinite(values.sum()):  # mask (finite values summing past 1.8e308 look below)
            return
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SessionFormatError(
            f"topic {topic}: {what} is not finite (NaN or Inf) at message {i} "
            f"({int(bad.sum())} of {values.shape[0]} messages)",
            path=path,
        )


#: A pose stamp that steps back by less than this (ns) is recorder jitter: the samples are put in
#: stamp order (stably) with a note; a larger step back, or a repeated stamp, is refused.
JITTER_NS = 1000


def _order_jitter(pose: PoseStream, tip: PointStream | None) -> str | None:
    """Order the pose (and its tip, stamped alike) by stamp if every step back is jitter.

    Real recorders' header stamps step back by some hundred nanoseconds now and then (a stamp
    taken before a lock, published after): less than :data:`JITTER_NS` is taken for that and
    ordered stably, with a note saying how many steps and the largest; the sample times move by
    less than a microsecond. Returns the note, or ``None`` if nothing was reordered.
    """
    stamp = pose.stamp_ns
    if stamp.size < 2:
        return None
    steps = np.diff(stamp)
    back = steps < 0
    if not back.any() or (steps == 0).any() or int(-steps[back].min()) >= JITTER_NS:
        return None
    order = np.argsort(stamp, kind="stable")
    if tip is not None and np.array_equal(tip.stamp_ns, stamp):
        tip.stamp_ns, tip.point_m = tip.stamp_ns[order], tip.point_m[order]
    pose.stamp_ns = stamp[order]
    pose.position_m = pose.position_m[order]
    pose.orientation_xyzw = pose.orientation_xyzw[order]
    largest = int(-steps[back].min())
    count = int(back.sum())
    return (
        f"topic {pose.topic}: header stamps step back {count} time(s), by at most {largest} ns "
        f"(under {JITTER_NS} ns: recorder jitter): the samples are taken in stamp order"
    )


def _check_increasing(stamp: np.ndarray, path: str, topic: str, time: str = "header") -> None:
    if stamp.size > 1:
        steps = np.diff(stamp)
        bad = steps <= 0
        if bad.any():
            i = int(np.flatnonzero(bad)[0]) + 1
            how = "repeat" if steps[i - 1] == 0 else "go backwards"
            hint = (
                "; --time log takes the log (receive) time as sample time instead"
                if time == "header"
                else ""
            )
            raise SessionFormatError(
                f"topic {topic}: header stamps {how} at message {i} ({int(stamp[i])} ns after "
                f"{int(stamp[i - 1])} ns); samples must be in strictly increasing time order"
                f"{hint}",
                path=path,
            )


def _normalised(q: np.ndarray, path: str, topic: str, first: int = 0) -> np.ndarray:
    """``q`` (rows ``first``...) normalised in place; zero or non-unit norms are errors."""
    norm = row_norms(q)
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
    with np.errstate(over="ignore"):
        squares = np.einsum("ij,ij->i", points, points)
    far = float(np.sqrt(squares.max()))
    if math.isinf(far):  # a coordinate beyond ~1e154: say how far, not inf
        far = float(row_norms(points[np.isinf(squares)]).max())
    return far


def _check_metres(points_m: np.ndarray, path: str, topic: str, what: str) -> None:
    far = _max_distance_m(points_m)
    if far > MAX_POSITION_M:
        raise SessionFormatError(
            f"topic {topic}: {what} positions up to {far:.4g} m from the robot base (more than "
            f"{MAX_POSITION_M:g} m): lengths in the file must be metres (is it in millimetres?)",
            path=path,
        )


def _frame_of(topic: str, frames: set[str], path: str) -> str:
    if len(frames) > 1:
        found = ", ".join(repr(f) for f in sorted(frames))
        raise SessionFormatError(
            f"topic {topic}: messages are in {len(frames)} frames ({found}); every pose and "
            "point of a session must be in one and the same frame",
            path=path,
        )
    return next(iter(frames), "")


def _check_probe_length(
    wrist_mm: np.ndarray, tip_mm: np.ndarray, raw: str, path: str, tip_topic: str
) -> None:
    length_m = parse_probe_length_m(raw)
    if length_m is None:
        return  # a malformed probe_length_m is a metadata problem: validate reports it
    dist = np.empty(wrist_mm.shape[0], dtype=np.float64)
    for a in range(0, dist.size, _BLOCK):  # small temporaries (peak memory)
        dist[a : a + _BLOCK] = norms(tip_mm[a : a + _BLOCK] - wrist_mm[a : a + _BLOCK])
    median_m = float(np.median(dist)) / _MM_PER_M
    off = abs(median_m - length_m) / length_m
    if off > PROBE_LENGTH_TOLERANCE:
        raise SessionFormatError(
            f"topic {tip_topic}: the median wrist-to-tip distance |T - W| is {median_m:.4g} m "
            f"but the metadata probe_length_m is {length_m:g} m (off by {100 * off:.3g} %, more "
            f"than {100 * PROBE_LENGTH_TOLERANCE:g} %): check that both are in metres and "
            "describe the same probe",
            path=path,
        )
