"""The session format's constants, topic names and geometry (shared by reading and writing).

The file holds metres and quaternions (ROS conventions); a :class:`~fulcrum_analysis.session.
Session` holds millimetres and unit probe axes: the conversions are here and in the mapping.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.core.checks import check_option
from fulcrum_analysis.errors import InvalidInputError

if TYPE_CHECKING:  # the robot model's reader is imported by those who use it (the CLI does not)
    from fulcrum_analysis.io.robot import RobotSpec

#: Name of the metadata record of a session.
METADATA_NAME = "fulcrum_analysis.session"
#: The ``format_version`` this code writes and reads.
FORMAT_VERSION = "1"
#: Frame of every pose and point written.
FRAME_ID = "robot_base"
#: Topic prefix of ground-truth series: ``/truth/<name>`` is a PointStamped (metres) for a
#: 3-column series, a JointState (values unchanged in ``position``) for any other width.
TRUTH_PREFIX = "/truth/"
#: Default topic of the joint log (``sensor_msgs/msg/JointState``), as ROS names it (read with a
#: robot model, :mod:`fulcrum_analysis.io.robot`).
JOINTS_TOPIC = "/joint_states"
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
    named : frozenset of str
        The roles (``"tip"``, ``"events"``) whose topic the user named: those must exist (a
        default topic that is absent is optional, as documented).
    """

    pose: str = "/probe/pose"
    tip: str = "/probe/tip"
    events: str = "/biopsy/events"
    named: frozenset[str] = field(default=frozenset(), compare=False)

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


#: ``--probe-axis`` values: the probe axis u (from W toward the tip) in the pose's own frame.
PROBE_AXES: dict[str, tuple[float, float, float]] = {
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
}
#: Beyond this angle between ``--tip-offset-mm`` and ``--probe-axis``, degrees, the command
#: line says that they disagree (the fulcrum is fitted on the axis, the tip uses the offset).
AXIS_OFFSET_NOTE_DEG = 0.5


def _unit(values: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """``values`` normalised, or None if zero (scaled first: no overflow at 1e308)."""
    big = max(abs(v) for v in values)
    if big == 0.0:
        return None
    x, y, z = (v / big for v in values)
    norm = math.sqrt(x * x + y * y + z * z)
    return x / norm, y / norm, z / norm


def probe_axis_vector(text: str) -> tuple[float, float, float]:
    """The unit probe axis a ``--probe-axis`` value names, in the pose's own frame.

    Parameters
    ----------
    text : str
        A key of :data:`PROBE_AXES` (``+z`` ...) or any direction ``X,Y,Z`` (normalised).

    Raises
    ------
    InvalidInputError
        Not three finite numbers, or the zero vector.
    """
    if text in PROBE_AXES:
        return PROBE_AXES[text]
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise InvalidInputError(
            f"probe axis {text!r}: expected one of {', '.join(PROBE_AXES)} or a direction X,Y,Z "
            "(three finite numbers)"
        )
    unit = _unit((values[0], values[1], values[2]))
    if unit is None:
        raise InvalidInputError(f"probe axis {text!r} is the zero vector: it has no direction")
    return unit


#: ``--pose-frames`` reads these topics (``tf2_msgs/msg/TFMessage``).
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"


#: The ``source`` values :class:`LoadOptions` (``--source``) can impose on a recording.
LOAD_SOURCES = ("clinical", "lab")
#: ``--time``: which stamp of a message is the sample time, the header's or the log's.
LOAD_TIMES = ("header", "log")
#: ``--units`` of a CSV of poses: metres per unit of the position columns.
CSV_UNITS = {"m": 1.0, "mm": 1e-3}
#: ``--time-unit`` of a CSV of poses: nanoseconds per unit of the ``t`` column.
CSV_TIME_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "ns": 1}


def is_csv(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a CSV of poses (a ``.csv`` name that is not a folder)."""
    return os.fspath(path).lower().endswith(".csv") and not os.path.isdir(path)


@dataclass(frozen=True)
class LoadOptions:
    """How to read a recording that is not laid out as the session format says.

    Attributes
    ----------
    topics : SessionTopics
        Topic names.
    pose_frames : (str, str) or None
        ``(BASE, PROBE)``: take the probe pose from ``/tf`` + ``/tf_static`` (the chain of
        transforms from BASE to PROBE) instead of the pose topic.
    probe_axis : str or None
        The probe axis u in the pose's own frame: a key of :data:`PROBE_AXES` or a direction
        ``"X,Y,Z"`` (normalised). None: the direction of ``tip_offset_mm`` when it is given
        and the pose is read (not ``robot``), else +z (:meth:`probe_axis_unit`).
    tip_offset_mm : (float, float, float) or None
        The tip in the probe (pose) frame, mm: ``T = W + R offset``, used without a tip topic
        (with ``robot``: the tip is the probe link's origin plus this offset in its frame).
    time : {"header", "log"}
        A name of :data:`LOAD_TIMES`: which stamp is the sample time, the message header's or
        the log (receive) time.
    patient_id : str or None
        Patient id to use (else the metadata's, else the file or folder name).
    probe_length_mm : float or None
        Wrist-to-tip length for recordings without tip topic nor ``probe_length_m``, mm.
    salvage : bool
        Read every complete, CRC-valid chunk of a truncated or damaged MCAP file instead of
        refusing it (``Session.salvage`` says what was recovered and lost).
    pose_transform : str or None
        PLUS sequence metafiles: the transform that is the probe pose (``ProbeToTracker``);
        default: the only one in the file.
    robot : RobotSpec or None
        Compute W, u and T from a joint log by the forward kinematics of a robot model
        (:mod:`fulcrum_analysis.io.robot`) instead of reading a pose topic.
    source : {"clinical", "lab"} or None
        A name of :data:`LOAD_SOURCES`: what the session is, overriding the metadata's
        ``source`` and the inference (``None``: the metadata's; without our metadata record,
        ``lab`` if there is no events topic, else ``clinical``). A clinical session needs its
        biopsy events; a lab one is analysed without (fulcrum, uncertainty, moving fulcrum: no
        per-site errors).
    csv_units : {"m", "mm"}
        A CSV of poses: unit of its position columns (a key of :data:`CSV_UNITS`).
    csv_time_unit : {"s", "ms", "ns"}
        A CSV of poses: unit of its ``t`` columns (a key of :data:`CSV_TIME_UNITS`).
    events_csv : str or None
        A CSV of poses: the CSV of its biopsy cores (``t``, ``site``); refused with any other
        recording (which carries its events on a topic).
    """

    topics: SessionTopics = field(default_factory=SessionTopics)
    pose_frames: tuple[str, str] | None = None
    probe_axis: str | None = None
    tip_offset_mm: tuple[float, float, float] | None = None
    time: str = "header"
    patient_id: str | None = None
    probe_length_mm: float | None = None
    robot: RobotSpec | None = None
    salvage: bool = False
    source: str | None = None
    pose_transform: str | None = None
    csv_units: str = "m"
    csv_time_unit: str = "s"
    events_csv: str | None = None

    def __post_init__(self) -> None:
        check_option("csv_units", self.csv_units, CSV_UNITS)
        check_option("csv_time_unit", self.csv_time_unit, CSV_TIME_UNITS)
        if self.source is not None:
            check_option("source", self.source, LOAD_SOURCES)
        if self.probe_axis is not None:
            probe_axis_vector(self.probe_axis)
        check_option("time", self.time, LOAD_TIMES)
        if self.probe_length_mm is not None and not (
            math.isfinite(self.probe_length_mm) and self.probe_length_mm > 0
        ):
            raise InvalidInputError(
                f"probe length {self.probe_length_mm!r} mm: expected a positive number"
            )
        if self.tip_offset_mm is not None and not all(math.isfinite(x) for x in self.tip_offset_mm):
            raise InvalidInputError(f"tip offset {self.tip_offset_mm!r} mm: expected 3 numbers")
        if self.probe_axis_from == "tip offset" and self.tip_offset_mm is not None:
            if _unit(self.tip_offset_mm) is None:
                raise InvalidInputError(
                    "tip offset (0, 0, 0) mm: a tip on the wrist centre gives no probe axis; "
                    "name the axis with --probe-axis"
                )

    @property
    def probe_axis_from(self) -> str:
        """Where :meth:`probe_axis_unit` comes from: ``probe axis`` (named), ``tip offset``
        (the direction of ``tip_offset_mm``) or ``default`` (+z)."""
        if self.probe_axis is not None:
            return "probe axis"
        if self.tip_offset_mm is not None and self.robot is None:
            return "tip offset"
        return "default"

    def probe_axis_unit(self) -> tuple[float, float, float]:
        """The unit probe axis u in the pose's (or the probe link's) own frame."""
        if self.probe_axis is not None:
            return probe_axis_vector(self.probe_axis)
        if self.probe_axis_from == "tip offset" and self.tip_offset_mm is not None:
            unit = _unit(self.tip_offset_mm)
            assert unit is not None  # refused in __post_init__
            return unit
        return PROBE_AXES["+z"]

    def axis_offset_angle_deg(self) -> float | None:
        """The angle between the named probe axis and the tip offset, degrees; None unless
        both are given for a pose (with ``robot`` the offset is from the probe link's origin,
        not from W, and says nothing about the axis) and the offset is not zero."""
        if self.probe_axis is None or self.tip_offset_mm is None or self.robot is not None:
            return None
        offset = _unit(self.tip_offset_mm)
        if offset is None:
            return None
        axis = self.probe_axis_unit()
        cross = math.hypot(
            axis[1] * offset[2] - axis[2] * offset[1],
            axis[2] * offset[0] - axis[0] * offset[2],
            axis[0] * offset[1] - axis[1] * offset[0],
        )
        dot = sum(a * o for a, o in zip(axis, offset, strict=True))
        return math.degrees(math.atan2(cross, dot))

    def to_json_dict(self) -> dict[str, object]:
        """How the session was loaded, for the ``analyze --json`` document."""
        return {
            "pose_frames": list(self.pose_frames) if self.pose_frames else None,
            "probe_axis": self.probe_axis,
            "probe_axis_unit": list(self.probe_axis_unit()),
            "probe_axis_from": self.probe_axis_from,
            "tip_offset_mm": list(self.tip_offset_mm) if self.tip_offset_mm else None,
            "time": self.time,
            "robot": self.robot.to_json_dict() if self.robot else None,
            "source": self.source,
            "pose_transform": self.pose_transform,
        }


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
    tiny = norm < 1e-150  # within 1e-150 of -z the squares underflow: the norm would be wrong
    if tiny.any():
        scale = np.max(np.abs(q[tiny]), axis=1)
        flip = scale == 0  # exactly -z: any half-turn about an axis normal to z
        scaled = q[tiny] / np.where(flip, 1.0, scale)[:, None]
        scaled[flip] = (1.0, 0.0, 0.0, 0.0)
        q[tiny] = scaled
        norm[tiny] = np.linalg.norm(scaled, axis=1)
    q /= norm[:, None]
    return q


def norms(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``np.linalg.norm(x, axis=1)`` bit for bit (the squares summed in the same order, left
    to right), column by column: five times faster on rows of 3 or 4 (no reduction over a
    short axis)."""
    total = x[:, 0] * x[:, 0]
    for j in range(1, x.shape[1]):
        total += x[:, j] * x[:, j]
    return np.sqrt(total, out=total)


def row_norms(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The Euclidean norm of each row of ``x``, without overflow.

    Parameters
    ----------
    x : (n, k) float64
        Finite rows (quaternions, positions) as read from a file: a component may be 1e200.

    Returns
    -------
    (n,) float64
        ``np.linalg.norm(x, axis=1)``, bit for bit, where the squares do not overflow; the rows
        whose squares do (a component beyond ~1e154) are computed with ``hypot``, so a file's
        1e200 is reported as 1e200, not as inf, and no RuntimeWarning reaches the user's
        terminal before the one-line error.
    """
    with np.errstate(over="ignore"):
        norm = norms(x)
    big = np.isinf(norm)
    if big.any():
        with np.errstate(over="ignore"):  # beyond 1.8e308 the norm is inf, and says so
            norm[big] = np.hypot.reduce(x[big], axis=1)
    return np.asarray(norm, dtype=np.float64)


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
    u /= norms(u)[:, None]
    return u


def rotate(q: npt.NDArray[np.float64], v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Each vector rotated by its (unit) quaternion.

    Parameters
    ----------
    q : (n, 4) float64
        Unit quaternions ``x y z w``.
    v : (3,) or (n, 3) float64
        Vectors (any unit).

    Returns
    -------
    (n, 3) float64
    """
    xyz, w = q[:, :3], q[:, 3:4]
    t = 2.0 * np.cross(xyz, v)
    return np.asarray(v + w * t + np.cross(xyz, t), dtype=np.float64)


def quaternion_multiply(
    a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Hamilton products ``a b`` (the rotation b, then a), rows ``x y z w``.

    Parameters
    ----------
    a, b : (n, 4) or (4,) float64
        Quaternions.

    Returns
    -------
    (n, 4) float64
    """
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    ax, ay, az, aw = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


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
