"""The ``ros2msg`` schema texts of the session format's message types.

A ``ros2msg`` schema is the ``.msg`` text of the type followed by the text of every type it uses,
recursively, each introduced by a line of 80 ``=`` and a line ``MSG: pkg/msg/Type`` (rosbag2's
"complete message definition"). The texts below keep the fields (and the defaults) of the
ROS 2 definitions, with short comments of our own.
"""

from __future__ import annotations

__all__ = [
    "BIOPSY_EVENT",
    "JOINT_STATE",
    "POINT_STAMPED",
    "POSE_STAMPED",
    "ROS1_MD5SUMS",
    "ROS2_TYPE_HASHES",
    "SEPARATOR",
    "full_text",
]

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
BIOPSY_EVENT = "fulcrum_msgs/msg/BiopsyEvent"

SEPARATOR = "=" * 80

#: .msg text of every type, and the types each one refers to directly.
_TEXT: dict[str, str] = {
    "builtin_interfaces/msg/Time": (
        "# A point in time: seconds and nanoseconds since the epoch of the clock.\n"
        "int32 sec\n"
        "# Always in [0, 1e9).\n"
        "uint32 nanosec\n"
    ),
    "std_msgs/msg/Header": (
        "# Stamp and coordinate frame of a data sample.\n"
        "builtin_interfaces/Time stamp\n"
        "string frame_id\n"
    ),
    "geometry_msgs/msg/Point": "# A position in 3-D space.\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": (
        "# An orientation as a unit quaternion, scalar last.\n"
        "float64 x 0\n"
        "float64 y 0\n"
        "float64 z 0\n"
        "float64 w 1\n"
    ),
    "geometry_msgs/msg/Pose": (
        "# A position and an orientation.\nPoint position\nQuaternion orientation\n"
    ),
    POSE_STAMPED: "# A pose with its frame and stamp.\nstd_msgs/Header header\nPose pose\n",
    POINT_STAMPED: "# A point with its frame and stamp.\nstd_msgs/Header header\nPoint point\n",
    JOINT_STATE: (
        "# Named values of a set of joints at one instant.\n"
        "std_msgs/Header header\n"
        "\n"
        "string[] name\n"
        "float64[] position\n"
        "float64[] velocity\n"
        "float64[] effort\n"
    ),
    BIOPSY_EVENT: (
        "# One biopsy core, stamped at the instant it is taken.\n"
        "builtin_interfaces/Time stamp\n"
        "# Systematic label (RBL ... LAM) or targeted label (T1, T2, ...).\n"
        "string site\n"
    ),
}

_DEPS: dict[str, tuple[str, ...]] = {
    "builtin_interfaces/msg/Time": (),
    "std_msgs/msg/Header": ("builtin_interfaces/msg/Time",),
    "geometry_msgs/msg/Point": (),
    "geometry_msgs/msg/Quaternion": (),
    "geometry_msgs/msg/Pose": ("geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion"),
    POSE_STAMPED: ("std_msgs/msg/Header", "geometry_msgs/msg/Pose"),
    POINT_STAMPED: ("std_msgs/msg/Header", "geometry_msgs/msg/Point"),
    JOINT_STATE: ("std_msgs/msg/Header",),
    BIOPSY_EVENT: ("builtin_interfaces/msg/Time",),
}


def _closure(name: str) -> set[str]:
    seen: set[str] = set()
    todo = list(_DEPS[name])
    while todo:
        dep = todo.pop()
        if dep not in seen:
            seen.add(dep)
            todo.extend(_DEPS[dep])
    return seen


def full_text(name: str) -> str:
    """The complete ``ros2msg`` definition of ``name`` (dependencies in name order).

    Parameters
    ----------
    name : str
        A type of this module, e.g. ``"geometry_msgs/msg/PoseStamped"``.
    """
    parts = [_TEXT[name].rstrip("\n")]
    for dep in sorted(_closure(name)):
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{_TEXT[dep].rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


#: The ROS 1 md5sums of the types the loaders decode (keys as in
#: :data:`fulcrum_analysis.io._cdr.CODECS`): of the ROS 1 definition (``std_msgs/Header`` with
#: ``seq``), as ``rosbag record`` writes them, and of the ROS 2 definition, as rosbags writes a
#: ROS 1 bag converted from ROS 2 (the same bytes on the wire: its ROS 1 serialiser puts the
#: ``seq`` back). A connection with another md5sum has another layout (tests/test_io_hostile_bags.py
#: computes each from the definitions with ``rosbags.typesys``).
ROS1_MD5SUMS: dict[str, frozenset[str]] = {
    POSE_STAMPED: frozenset(
        {"d3812c3cbc69362b77dc0b19b345f8f5", "64362206a284db490664e6fd9c66f4b4"}
    ),
    POINT_STAMPED: frozenset(
        {"c63aecb41bfdfd6b7e1fac37c7cbe7bf", "df795529d15d4749727efea650b16909"}
    ),
    "geometry_msgs/msg/TransformStamped": frozenset(
        {"b5764a33bfeb3588febc2682852579b0", "01bbd668bc04b9c3caff2017bb055dc3"}
    ),
    "tf2_msgs/msg/TFMessage": frozenset(
        {"94810edda583a504dfda3829e70d7eec", "e41d186dfe5cb02c6b00c4ad42748258"}
    ),
    JOINT_STATE: frozenset(
        {"3066dcd76a6cfaef579bd0f34173e9fd", "689c3cd70d29e635da58a6c3b86755d7"}
    ),
    BIOPSY_EVENT: frozenset({"94b674b748803a18db371a4a8c7dd7fe"}),
}

#: The ROS 2 type hashes (RIHS01, ``type_description_hash`` in a rosbag2 ``metadata.yaml``) of
#: the types the loaders decode: the same in Humble and Jazzy, computed from the definitions
#: (for ours, :func:`full_text`) by tests/test_io_hostile_bags.py with ``rosbags.typesys``.
ROS2_TYPE_HASHES: dict[str, str] = {
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    POINT_STAMPED: "RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897",
    "geometry_msgs/msg/TransformStamped": (
        "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206"
    ),
    "tf2_msgs/msg/TFMessage": (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    ),
    JOINT_STATE: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    BIOPSY_EVENT: "RIHS01_f3e3962567e938b516da98d3311641329c6fc6808f5bd6b2059392a6b2fd8da1",
}
