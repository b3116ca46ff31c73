"""Reading and writing sessions as ROS 2 MCAP files (the format of data_schema/README.md).

The file holds metres and quaternions (ROS conventions); a :class:`~fulcrum_analysis.session.
Session` holds millimetres and unit probe axes. This module is the only place that converts.
"""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any, Literal

import numpy as np

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.budget import KinematicBudget, kinematic_budget
from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError, SessionFormatError
from fulcrum_analysis.io import _cdr, _schemas
from fulcrum_analysis.io._digest import file_sha256, hashing
from fulcrum_analysis.io._format import (
    _CHANNEL_META,
    _MM_PER_M,
    AXIS_OFFSET_NOTE_DEG,
    FORMAT_VERSION,
    FRAME_ID,
    MAX_POSITION_M,
    METADATA_NAME,
    PROBE_AXES,
    PROBE_LENGTH_TOLERANCE,
    QUATERNION_NORM_TOLERANCE,
    TRUTH_COLUMNS_KEY,
    TRUTH_PREFIX,
    LoadOptions,
    ProgressCallback,
    SessionTopics,
    axis_to_quaternion,
    is_csv,
    parse_probe_length_m,
    probe_axis_vector,
    quaternion_to_axis,
)
from fulcrum_analysis.io._mapping import JointStream, Streams, build_session, read_streams
from fulcrum_analysis.io._plus import is_plus_file, read_plus_streams
from fulcrum_analysis.io._salvage import keep_what_pairs, with_salvage_report
from fulcrum_analysis.io.mcap import ChannelData
from fulcrum_analysis.io.mcap import write_mcap as _write_mcap
from fulcrum_analysis.io.robot import (
    JOINTS_TOPIC,
    JointLog,
    load_robot,
    read_encoder_noise_sd,
    read_kinematic_sd,
)
from fulcrum_analysis.io.sources import Source, open_source
from fulcrum_analysis.session import Session, TruthSeries

__all__ = [
    "AXIS_OFFSET_NOTE_DEG",
    "FORMAT_VERSION",
    "FRAME_ID",
    "MAX_POSITION_M",
    "METADATA_NAME",
    "PROBE_AXES",
    "PROBE_LENGTH_TOLERANCE",
    "QUATERNION_NORM_TOLERANCE",
    "TRUTH_COLUMNS_KEY",
    "TRUTH_PREFIX",
    "LoadOptions",
    "LoadedSession",
    "SessionTopics",
    "axis_to_quaternion",
    "convert_recording",
    "file_sha256",
    "hashing",
    "load_csv_session",
    "load_joint_session",
    "load_session",
    "parse_probe_length_m",
    "probe_axis_vector",
    "quaternion_to_axis",
    "read_session",
    "session_kinematic_budget",
    "session_of_streams",
    "write_session",
]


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
    joints: JointLog | None = None,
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
    joints : JointLog, optional
        Write the pose as a joint log instead: ``/joint_states``
        (``sensor_msgs/msg/JointState``, one message per sample, the joints' positions in rad
        and m) replaces ``/probe/pose`` and ``/probe/tip``; readers compute W, u and T from it
        with the robot model (``--robot``).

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
    if joints is not None:
        if joints.positions.shape[0] != stamp.size:
            raise SessionFormatError(
                f"the joint log has {joints.positions.shape[0]} samples, the session {stamp.size}",
                path=path,
            )
        channels = [
            ChannelData(
                JOINTS_TOPIC,
                _schemas.JOINT_STATE,
                _schemas.full_text(_schemas.JOINT_STATE),
                stamp,
                _cdr.encode_joint_state(stamp, joints.positions, "", joints.names),
                _CHANNEL_META,
            )
        ]
    else:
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


@fill_doc
def read_session(
    path: str | os.PathLike[str],
    *,
    topics: SessionTopics | None = None,
    options: LoadOptions | None = None,
    truth: bool = False,
    progress: ProgressCallback | None = None,
    salvage: bool = False,
) -> Session:
    """Read a session from a recording: a ROS 2 MCAP file (ours, rosbag2's, ``mcap_ros2``'s,
    ...), a rosbag2 folder (sqlite3 or mcap storage) or a ROS 1 bag.

    Positions are converted from metres to millimetres, orientations to the probe axis
    (+z of the pose's frame), the tip is taken from the tip topic or, without one, computed as
    ``W + L u`` with ``L`` = ``probe_length_m`` of the metadata. Any ``header.frame_id`` is
    accepted (labs name their base frame), as long as the pose and tip messages all share it.

    Parameters
    ----------
    path : path-like
        The MCAP file.
    %(topics)s
    %(load_options)s
    truth : bool
        Also read the ``/truth/<name>`` topics into ``Session.truth[name]``: a
        ``geometry_msgs/msg/PointStamped`` topic (a 3-column series, e.g. the true fulcrum)
        converted to mm, a ``sensor_msgs/msg/JointState`` topic (any other number of columns,
        e.g. the control study's 9-column ``/truth/jacobian``) with its positions unchanged.
    progress
        Called with (bytes read, bytes in the data section).
    salvage : bool
        Read every complete, CRC-valid chunk of a truncated or damaged MCAP file instead of
        refusing it (as ``options.salvage``); ``Session.salvage`` then says what was recovered
        and what was lost.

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
    if salvage:
        options = replace(options or LoadOptions(), salvage=True)
    return load_session(path, topics=topics, options=options, truth=truth, progress=progress)[0]


LoadedSession = tuple[Session, str, tuple[str, ...]]


def load_session(
    path: str | os.PathLike[str],
    *,
    topics: SessionTopics | None = None,
    options: LoadOptions | None = None,
    truth: bool = False,
    progress: ProgressCallback | None = None,
) -> LoadedSession:
    """:func:`read_session`, with the pose's ``frame_id`` and the metadata keys inferred.

    The three steps of reading: the source (:func:`~fulcrum_analysis.io.sources.open_source`),
    the codecs (driven by :func:`~fulcrum_analysis.io._mapping.read_streams`), the mapping
    (:func:`~fulcrum_analysis.io._mapping.build_session`). A ``.csv`` file is a CSV of poses
    (:func:`~fulcrum_analysis.io._csv.read_csv_streams`, with ``options.csv_units``,
    ``options.csv_time_unit`` and ``options.events_csv``): its columns are the streams.
    """
    options = options or LoadOptions()
    if topics is not None:
        options = replace(options, topics=topics)
    return _load(os.fspath(path), options, truth, progress)[0]


def _load(
    spath: str, options: LoadOptions, truth: bool, progress: ProgressCallback | None
) -> tuple[LoadedSession, JointStream | None]:
    if is_plus_file(spath):  # a tracked tool's PLUS sequence metafile: its header's poses
        return build_session(read_plus_streams(spath, options.pose_transform), options), None
    if is_csv(spath):  # its columns are the streams (the topics and the time choice do not apply)
        from fulcrum_analysis.io._csv import CsvFormat, read_csv_streams  # pandas: on demand

        fmt = CsvFormat(options.csv_units, options.csv_time_unit)
        streams = read_csv_streams(spath, fmt, events=options.events_csv)
        return build_session(streams, options), None
    if options.events_csv is not None:
        raise InvalidInputError(
            f"an events CSV ({options.events_csv}) applies to a CSV of poses only: a recording "
            "carries its biopsy events on a topic (--events-topic)",
            path=spath,
        )
    with open_source(spath, salvage=options.salvage) as source:
        streams = read_streams(source, options, truth=truth, progress=progress)
    return session_of_streams(streams, source, options)


def session_of_streams(
    streams: Streams, source: Source, options: LoadOptions
) -> tuple[LoadedSession, JointStream | None]:
    """The mapping step of :func:`load_session` (the salvage report included) on streams
    already read from ``source``; with the joint log, for a kinematic budget that does not read
    the recording again."""
    if options.salvage:
        keep_what_pairs(streams)
    joints = streams.joints
    session, frame, inferred = build_session(streams, options)
    if options.salvage:
        session = with_salvage_report(session, source, options.topics)
    return (session, frame, inferred), joints


def load_joint_session(
    path: str | os.PathLike[str],
    *,
    options: LoadOptions,
    truth: bool = False,
    progress: ProgressCallback | None = None,
) -> tuple[LoadedSession, JointStream | None]:
    """:func:`load_session` of a recording, with the joint log it was built from (``None``
    without ``options.robot``), for :func:`session_kinematic_budget`: one read of the file."""
    return _load(os.fspath(path), options, truth, progress)


def session_kinematic_budget(
    session: Session,
    options: LoadOptions,
    kinematic_sd: str | os.PathLike[str],
    joints: JointStream | None = None,
) -> KinematicBudget:
    """The kinematic error budget of a joint-space session (``analyze --kinematic-sd``).

    Takes the joint log ``joints`` the session was built from (:func:`load_joint_session`),
    or reads that of ``session.source_path`` again (the session holds W, u, T, not the joint
    coordinates), and propagates the sd of ``kinematic_sd`` (see
    :func:`~fulcrum_analysis.io.robot.read_kinematic_sd`) to A and eps at every biopsy event
    (:func:`~fulcrum_analysis.core.budget.kinematic_budget`).

    Parameters
    ----------
    session : Session
        Loaded with ``options`` (``options.robot`` set) from a file.
    options : LoadOptions
        How it was loaded.
    kinematic_sd : path-like
        The YAML or JSON file of standard deviations.
    joints : JointStream, optional
        The session's joint log, as :func:`load_joint_session` returns it (not read again).

    Returns
    -------
    KinematicBudget

    Raises
    ------
    InvalidInputError
        No robot model in ``options``, a session not read from a file, a bad sd file.
    """
    if options.robot is None or session.source_path is None:
        raise InvalidInputError(
            "a kinematic budget needs a joint-space session loaded from a file with --robot"
        )
    spec = options.robot
    model = load_robot(spec)
    sd = read_kinematic_sd(kinematic_sd, model.chain)
    noise_sd = read_encoder_noise_sd(kinematic_sd, model.chain)
    log = joints
    if log is None:
        col_options = replace(options, topics=replace(options.topics, named=frozenset()))
        with open_source(session.source_path) as source:
            log = read_streams(source, col_options).joints
    if log is None or log.stamp_ns.shape != session.stamp_ns.shape:
        raise SessionFormatError(
            f"topic {spec.joints_topic}: the joint log changed since the session was read",
            path=session.source_path,
        )
    q = model.coordinates(log.names, log.positions, session.source_path, log.topic)
    return kinematic_budget(
        model.chain,
        q,
        sd,
        session.event_indices(),
        wrist_link=model.wrist_link,
        probe_axis=options.probe_axis_unit(),
        tip_offset_mm=options.tip_offset_mm or (0.0, 0.0, 0.0),
        noise_sd=noise_sd,
    )


def load_csv_session(
    path: str | os.PathLike[str],
    *,
    events: str | os.PathLike[str] | None = None,
    units: str = "m",
    time_unit: str = "s",
    options: LoadOptions | None = None,
) -> LoadedSession:
    """A session from a CSV of poses (and one of events), checked as every recording is.

    :func:`load_session` of a ``.csv`` file, with its units and events given here instead of
    in ``options``. The columns are those of ``data_schema/README.md`` ("CSV input").

    Parameters
    ----------
    path : path-like
        The poses CSV.
    events : path-like, optional
        The events CSV (``t``, ``site``).
    units : {"m", "mm"}
        Unit of the position columns.
    time_unit : {"s", "ms", "ns"}
        Unit of the ``t`` columns.
    options : LoadOptions, optional
        Probe axis, tip offset, patient id, probe length (the topics do not apply).

    Returns
    -------
    session, frame, inferred
        As :func:`load_session`.

    Raises
    ------
    SessionFormatError
        A bad CSV (one line, naming the file and the line), or any check of the format.
    """
    if not is_csv(path):
        raise InvalidInputError("is not a .csv file: expected a CSV of poses", path=path)
    options = replace(
        options or LoadOptions(),
        csv_units=units,
        csv_time_unit=time_unit,
        events_csv=None if events is None else os.fspath(events),
    )
    return load_session(path, options=options)


def convert_recording(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    events: str | os.PathLike[str] | None = None,
    units: str | None = None,
    time_unit: str | None = None,
    options: LoadOptions | None = None,
) -> Session:
    """Write a recording (CSV, MCAP, rosbag2 folder, ROS 1 bag) as a session MCAP file.

    The session is read and checked as ``analyze`` reads it (:func:`load_session`), then
    written by :func:`write_session` (atomically). ``events``, ``units`` and ``time_unit``,
    where given, override ``options.events_csv``, ``csv_units`` and ``csv_time_unit``.
    Metadata the container could not hold is inferred and listed under ``inferred``.

    The written file's +z is the probe axis the options chose, in the source's pose frame:
    ``convert_probe_axis`` records it (as named, or the unit direction of the tip offset it was
    taken from), with the other options applied (``convert_*`` keys).

    Returns
    -------
    Session
        What was written.
    """
    options = options or LoadOptions()
    given: dict[str, Any] = {"events_csv": None if events is None else os.fspath(events),
                             "csv_units": units, "csv_time_unit": time_unit}  # fmt: skip
    options = replace(options, **{k: v for k, v in given.items() if v is not None})
    session = load_session(source, options=options)[0]
    csv = is_csv(source)
    applied = _conversion_record(options, options.csv_units if csv else None,
                                 options.csv_time_unit if csv else None)  # fmt: skip
    session = replace(session, metadata={**session.metadata, **applied})
    write_session(session, out)
    return session


def _probe_axis_record(options: LoadOptions) -> str:
    """``convert_probe_axis``: as named (``+z``, ``X,Y,Z``), ``+z`` by default, or the unit
    direction of the tip offset it was taken from."""
    if options.probe_axis_from == "tip offset":
        unit = ",".join(repr(v) for v in options.probe_axis_unit())
        return f"{unit} (the tip offset's direction)"
    return options.probe_axis or "+z"


def _conversion_record(
    options: LoadOptions, units: str | None, time_unit: str | None
) -> dict[str, str]:
    """The options ``convert`` applied, as metadata keys ``convert_...`` (provenance: the file
    written holds the result, W, u and T in metres in the base frame, not the options)."""
    offset = options.tip_offset_mm
    record = {
        "convert_pose": (
            f"tf {options.pose_frames[0]} -> {options.pose_frames[1]}"
            if options.pose_frames
            else options.topics.pose
        ),
        "convert_probe_axis": _probe_axis_record(options),
        "convert_tip_offset_mm": "none" if offset is None else ",".join(repr(v) for v in offset),
        "convert_time": options.time,
    }
    if options.robot is not None:
        record["convert_pose"] = f"joints {options.robot.joints_topic} ({options.robot.urdf})"
    if units is not None:  # a CSV: the pose is its columns
        record["convert_pose"] = "csv columns"
        record["convert_units"] = units
    if time_unit is not None:
        record["convert_time_unit"] = time_unit
    return record
