"""Write sessions as lab recordings with rosbags' own serialisers and writers (test helper).

Independent of the toolkit's writer: every message is built as a rosbags message object,
serialised by rosbags (CDR, or ROS 1 through ``cdr_to_ros1``) and written by
``rosbags.rosbag2.Writer`` (sqlite3 or mcap storage) or ``rosbags.rosbag1.Writer``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fulcrum_analysis.io import axis_to_quaternion
from fulcrum_analysis.session import Session

POSE = "geometry_msgs/msg/PoseStamped"
POINT = "geometry_msgs/msg/PointStamped"
TF = "tf2_msgs/msg/TFMessage"
EVENT = "fulcrum_msgs/msg/BiopsyEvent"
KINDS = ("sqlite3", "mcap", "ros1")

#: (topic, type, [(log time ns, payload CDR)]) of one stream.
Stream = tuple[str, str, list[tuple[int, bytes]]]


def typestore() -> Any:
    """The ROS 2 Humble types plus ``fulcrum_msgs/msg/BiopsyEvent``."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg("builtin_interfaces/Time stamp\nstring site\n", EVENT))
    return ts


TS = typestore()
_T = TS.types


def _time(ns: int) -> Any:
    return _T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int, frame: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame)


def _quat(q: Sequence[float]) -> Any:
    return _T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def _point(p: Sequence[float]) -> Any:
    return _T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])


def _transform(ns: int, parent: str, child: str, p: Sequence[float], q: Sequence[float]) -> Any:
    vec = _T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2])
    return _T["geometry_msgs/msg/TransformStamped"](
        header=_header(ns, parent),
        child_frame_id=child,
        transform=_T["geometry_msgs/msg/Transform"](translation=vec, rotation=_quat(q)),
    )


def _ser(msg: Any, kind: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of rows ``x y z w`` (independent of the package's own)."""
    ax, ay, az, aw = np.moveaxis(np.atleast_2d(a), 1, 0)
    bx, by, bz, bw = np.moveaxis(np.atleast_2d(b), 1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` rotated by the rows of ``q``."""
    qv = np.concatenate([v, np.zeros((v.shape[0], 1))], axis=1)
    conj = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return quat_multiply(quat_multiply(q, qv), conj)[:, :3]


#: Takes the probe frame's -x to its +z (Ry(90 deg)): ``q * MINUS_X`` has -x along u.
MINUS_X = np.array([0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)])


def pose_streams(
    session: Session,
    *,
    probe_axis: str = "+z",
    tf: bool = False,
    frame: str = "robot_base",
    tool: np.ndarray | None = None,
) -> list[Stream]:
    """The session's streams as ROS 2 messages: pose (or TF), tip, events.

    ``probe_axis="-x"`` rotates every orientation so that its -x axis is the probe axis;
    ``tool`` (a unit quaternion ``x y z w``) right-multiplies every orientation by it, so that
    the probe axis in the pose frame is ``tool``'s inverse applied to +z (any direction).
    ``tf=True`` writes ``/tf_static`` (robot_base -> flange, constant) and ``/tf`` (flange ->
    probe, every sample) instead of the pose topic.
    """
    q = axis_to_quaternion(session.axis)
    if probe_axis == "-x":
        q = quat_multiply(q, MINUS_X)
    if tool is not None:
        q = quat_multiply(q, np.tile(tool, (q.shape[0], 1)))
    w = session.wrist_mm / 1000.0
    stamps = session.stamp_ns.tolist()
    out: list[Stream] = []
    if tf:
        flange_p = np.array([0.1, -0.2, 0.3])
        flange_q = np.array([0.1, 0.2, -0.3, 0.9]) / np.linalg.norm([0.1, 0.2, -0.3, 0.9])
        inv = flange_q * np.array([-1.0, -1.0, -1.0, 1.0])
        n = w.shape[0]
        rel_p = quat_rotate(np.tile(inv, (n, 1)), w - flange_p)
        rel_q = quat_multiply(np.tile(inv, (n, 1)), q)
        static = _T[TF](transforms=[_transform(stamps[0], frame, "flange", flange_p, flange_q)])
        out.append(("/tf_static", TF, [(stamps[0], _ser(static, "cdr"))]))
        msgs = [
            (ns, _ser(_T[TF](transforms=[_transform(ns, "flange", "probe", p, r)]), "cdr"))
            for ns, p, r in zip(stamps, rel_p.tolist(), rel_q.tolist(), strict=True)
        ]
        out.append(("/tf", TF, msgs))
    else:
        pose = [
            (
                ns,
                _ser(
                    _T[POSE](
                        header=_header(ns, frame),
                        pose=_T["geometry_msgs/msg/Pose"](position=_point(p), orientation=_quat(r)),
                    ),
                    "cdr",
                ),
            )
            for ns, p, r in zip(stamps, w.tolist(), q.tolist(), strict=True)
        ]
        out.append(("/probe/pose", POSE, pose))
    tip = [
        (ns, _ser(_T[POINT](header=_header(ns, frame), point=_point(p)), "cdr"))
        for ns, p in zip(stamps, (session.tip_mm / 1000.0).tolist(), strict=True)
    ]
    out.append(("/probe/tip", POINT, tip))
    events = [
        (e.stamp_ns, _ser(_T[EVENT](stamp=_time(e.stamp_ns), site=e.site), "cdr"))
        for e in session.events
    ]
    out.append(("/biopsy/events", EVENT, events))
    return out


def write_bag(path: Path, kind: str, streams: Iterable[Stream]) -> Path:
    """Write the streams as a rosbag2 folder (``sqlite3``, ``mcap``) or a ROS 1 bag (``ros1``)."""
    streams = list(streams)
    if kind == "ros1":
        with Ros1Writer(path) as writer:
            conns = [writer.add_connection(t, ty, typestore=TS) for t, ty, _ in streams]
            merged = sorted(
                (ns, i, raw) for i, (_, _, msgs) in enumerate(streams) for ns, raw in msgs
            )
            for ns, i, raw in merged:
                writer.write(conns[i], ns, TS.cdr_to_ros1(raw, streams[i][1]))
        return path
    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    with Rosbag2Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = [writer.add_connection(t, ty, typestore=TS) for t, ty, _ in streams]
        merged = sorted((ns, i, raw) for i, (_, _, msgs) in enumerate(streams) for ns, raw in msgs)
        for ns, i, raw in merged:
            writer.write(conns[i], ns, raw)
    return path
