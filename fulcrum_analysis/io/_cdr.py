"""Vectorised CDR (ROS 2 serialisation) of the few message types of the session format.

A ROS 2 message on the wire is a 4-byte encapsulation header (``00 01 00 00`` for little-endian
plain CDR) followed by the fields, each aligned to its own size *relative to the end of the
encapsulation header*. The types used here have at most one variable-length part before the
numbers (``header.frame_id``), so every message of a topic with one frame id has the same
length and the same layout. That lets us encode or decode a whole topic at once: one template
message built field by field, tiled with numpy, stamps and doubles written at fixed byte offsets;
and on the way in, payloads of equal layout gathered into a ``(k, P)`` byte array and viewed as
integers and doubles. No Python object per message.

Types handled (their ``ros2msg`` schemas are in :mod:`fulcrum_analysis.io._schemas`):

- ``geometry_msgs/msg/PoseStamped``: header + position (3 f8) + orientation (4 f8, x y z w);
- ``geometry_msgs/msg/PointStamped``: header + point (3 f8);
- ``sensor_msgs/msg/JointState``: header + name[] + position[] + velocity[] + effort[]
  (used for ground-truth series that are not 3-D points);
- ``fulcrum_msgs/msg/BiopsyEvent``: stamp + site (variable length; few per session).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import SessionFormatError

__all__ = [
    "CDR_LE",
    "CdrBlock",
    "decode_biopsy_events",
    "decode_joint_state",
    "decode_point_stamped",
    "decode_pose_stamped",
    "encode_biopsy_events",
    "encode_joint_state",
    "encode_point_stamped",
    "encode_pose_stamped",
    "split_stamp_ns",
]

#: Encapsulation header of little-endian plain CDR (the ROS 2 default).
CDR_LE = b"\x00\x01\x00\x00"
_NS_PER_S = 1_000_000_000
_INT32_MAX = 2**31 - 1
_INT32_MIN = -(2**31)


def _align(offset: int, size: int) -> int:
    """Round ``offset`` (counted from the end of the encapsulation header) up to ``size``."""
    return (offset + size - 1) // size * size


def split_stamp_ns(stamp_ns: npt.NDArray[np.int64]) -> tuple[np.ndarray, np.ndarray]:
    """Split stamps into ``builtin_interfaces/Time`` (sec int32, nanosec uint32 in [0, 1e9)).

    Parameters
    ----------
    stamp_ns : (n,) int64
        Stamps, ns.

    Returns
    -------
    sec : (n,) int32
    nanosec : (n,) uint32
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    sec = np.floor_divide(stamp_ns, _NS_PER_S)
    if sec.size and (sec.min() < _INT32_MIN or sec.max() > _INT32_MAX):
        raise SessionFormatError(
            "stamp_ns out of the range of builtin_interfaces/Time (int32 seconds): "
            f"found {int(stamp_ns.min())}..{int(stamp_ns.max())} ns"
        )
    nsec = stamp_ns - sec * _NS_PER_S
    return sec.astype(np.int32), nsec.astype(np.uint32)


def _join_stamp(sec: np.ndarray, nsec: np.ndarray) -> npt.NDArray[np.int64]:
    return sec.astype(np.int64) * _NS_PER_S + nsec.astype(np.int64)


@dataclass(frozen=True)
class CdrBlock:
    """Decoded header of a group of messages: stamps and the frame ids seen.

    Attributes
    ----------
    stamp_ns : (k,) int64
        Header stamps, ns.
    values : (k, m) float64
        The message's doubles in field order (units of the file: metres for points).
    frame_ids : tuple of str
        The distinct ``header.frame_id`` values of the group.
    """

    stamp_ns: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]
    frame_ids: tuple[str, ...]


# -- a tiny scalar CDR writer, used to build one template message per topic ----------------


class _CdrTemplate:
    """Builds one little-endian CDR message and remembers where its fields are."""

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE)
        self.fields: dict[str, int] = {}

    @property
    def pos(self) -> int:
        return len(self.buf) - 4

    def pad(self, size: int) -> None:
        self.buf += b"\x00" * (_align(self.pos, size) - self.pos)

    def mark(self, name: str) -> None:
        self.fields[name] = len(self.buf)

    def u32(self, value: int) -> None:
        self.pad(4)
        self.buf += struct.pack("<I", value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf += raw

    def stamp(self, name: str = "stamp") -> None:
        self.pad(4)
        self.mark(name)
        self.buf += b"\x00" * 8

    def doubles(self, name: str, count: int) -> None:
        self.pad(8)
        self.mark(name)
        self.buf += b"\x00" * (8 * count)

    def header(self, frame_id: str) -> None:
        self.stamp()
        self.string(frame_id)


def _tile(
    template: _CdrTemplate,
    stamp_ns: npt.NDArray[np.int64],
    doubles: Sequence[tuple[str, np.ndarray]],
) -> npt.NDArray[np.uint8]:
    n = int(np.asarray(stamp_ns).shape[0])
    size = len(template.buf)
    if n == 0:
        return np.zeros((0, size), dtype=np.uint8)
    out = np.tile(np.frombuffer(bytes(template.buf), dtype=np.uint8), (n, 1))
    sec, nsec = split_stamp_ns(stamp_ns)
    at = template.fields["stamp"]
    out[:, at : at + 4] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    out[:, at + 4 : at + 8] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    for name, values in doubles:
        at = template.fields[name]
        vals = np.ascontiguousarray(values, dtype="<f8").reshape(n, -1)
        out[:, at : at + 8 * vals.shape[1]] = vals.view(np.uint8).reshape(n, -1)
    assert out.shape == (n, size)
    return out


def encode_pose_stamped(
    stamp_ns: npt.NDArray[np.int64],
    position_m: npt.NDArray[np.float64],
    orientation_xyzw: npt.NDArray[np.float64],
    frame_id: str,
) -> npt.NDArray[np.uint8]:
    """CDR payloads of ``geometry_msgs/msg/PoseStamped`` messages.

    Parameters
    ----------
    stamp_ns : (n,) int64
        Header stamps, ns.
    position_m : (n, 3) float64
        Positions, m.
    orientation_xyzw : (n, 4) float64
        Orientations as quaternions, scalar last.
    frame_id : str
        ``header.frame_id`` of every message.

    Returns
    -------
    (n, P) uint8
        One payload per row (all the same length P).
    """
    t = _CdrTemplate()
    t.header(frame_id)
    t.doubles("position", 3)
    t.doubles("orientation", 4)
    return _tile(t, stamp_ns, [("position", position_m), ("orientation", orientation_xyzw)])


def encode_point_stamped(
    stamp_ns: npt.NDArray[np.int64], point_m: npt.NDArray[np.float64], frame_id: str
) -> npt.NDArray[np.uint8]:
    """CDR payloads of ``geometry_msgs/msg/PointStamped`` messages.

    Parameters
    ----------
    stamp_ns : (n,) int64
        Header stamps, ns.
    point_m : (n, 3) float64
        Points, m.
    frame_id : str
        ``header.frame_id`` of every message.

    Returns
    -------
    (n, P) uint8
    """
    t = _CdrTemplate()
    t.header(frame_id)
    t.doubles("point", 3)
    return _tile(t, stamp_ns, [("point", point_m)])


def _joint_state_template(frame_id: str, k: int) -> _CdrTemplate:
    t = _CdrTemplate()
    t.header(frame_id)
    t.u32(k)
    for j in range(k):
        t.string(str(j))
    t.u32(k)
    t.doubles("position", k)
    t.u32(0)  # velocity
    t.u32(0)  # effort
    return t


def encode_joint_state(
    stamp_ns: npt.NDArray[np.int64], values: npt.NDArray[np.float64], frame_id: str
) -> npt.NDArray[np.uint8]:
    """CDR payloads of ``sensor_msgs/msg/JointState`` carrying k values per sample.

    ``name`` is ``["0", "1", ..., "k-1"]``, ``position`` the values, ``velocity`` and
    ``effort`` empty.

    Parameters
    ----------
    stamp_ns : (n,) int64
        Header stamps, ns.
    values : (n, k) float64
        Values, written unchanged.
    frame_id : str
        ``header.frame_id`` of every message.

    Returns
    -------
    (n, P) uint8
    """
    values = np.asarray(values, dtype=np.float64)
    t = _joint_state_template(frame_id, values.shape[1])
    return _tile(t, stamp_ns, [("position", values)])


def encode_biopsy_events(stamp_ns: Sequence[int], sites: Sequence[str]) -> list[bytes]:
    """CDR payloads of ``fulcrum_msgs/msg/BiopsyEvent`` (one per event; a handful per session).

    Parameters
    ----------
    stamp_ns : sequence of int
        Event stamps, ns.
    sites : sequence of str
        Site labels.
    """
    sec, nsec = split_stamp_ns(np.asarray(stamp_ns, dtype=np.int64))
    out = []
    for s, ns, site in zip(sec.tolist(), nsec.tolist(), sites, strict=True):
        raw = site.encode("utf-8") + b"\x00"
        out.append(CDR_LE + struct.pack("<iII", s, ns, len(raw)) + raw)
    return out


# -- decoding -------------------------------------------------------------------------------


class CdrError(SessionFormatError):
    """A payload does not decode as the type its channel declares (wrapped by the loader)."""


def _check_encapsulation(rows: npt.NDArray[np.uint8]) -> None:
    if rows.shape[1] < 4:
        raise CdrError(f"payload of {rows.shape[1]} bytes is shorter than the CDR header")
    bad = (rows[:, 0] != 0) | (rows[:, 1] != 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        kind = "big-endian CDR" if rows[i, 1] == 0 else f"encapsulation {bytes(rows[i, :2])!r}"
        raise CdrError(
            f"message {i} of the group uses {kind}; only little-endian CDR (00 01) is supported"
        )


def _u32(rows: npt.NDArray[np.uint8], at: int) -> npt.NDArray[np.uint32]:
    return np.ascontiguousarray(rows[:, at : at + 4]).view("<u4")[:, 0]


def _f8(rows: npt.NDArray[np.uint8], at: int, count: int) -> npt.NDArray[np.float64]:
    out = np.ascontiguousarray(rows[:, at : at + 8 * count]).view("<f8")
    return out.astype(np.float64, copy=False)


def _stamped_groups(
    rows: npt.NDArray[np.uint8], n_doubles: int
) -> list[tuple[npt.NDArray[np.intp], int, tuple[str, ...]]]:
    """Group rows by frame-id length: (row indices, offset of the doubles, frame ids seen)."""
    size = rows.shape[1]
    if size < 16:
        raise CdrError(f"payload of {size} bytes is too short for a std_msgs/Header")
    _check_encapsulation(rows)
    strlen = _u32(rows, 12)
    groups = []
    uniform = bool((strlen == strlen[0]).all())
    for slen in [int(strlen[0])] if uniform else np.unique(strlen).tolist():
        idx = np.arange(rows.shape[0]) if uniform else np.flatnonzero(strlen == slen)
        if slen == 0:
            raise CdrError("header.frame_id has length 0 (a CDR string includes its NUL)")
        at = 4 + _align(12 + slen, 8)
        need = at + 8 * n_doubles
        if size < need:
            raise CdrError(
                f"payload of {size} bytes is too short: a frame_id of {slen - 1} characters "
                f"and {n_doubles} doubles need {need} bytes"
            )
        text = rows[idx, 16 : 16 + slen - 1]
        # one frame id per topic is the rule: compare with the first before sorting them all
        frames = text[:1] if (text == text[0]).all() else np.unique(text, axis=0)
        names = tuple(bytes(f).decode("utf-8", errors="replace") for f in frames)
        groups.append((idx, at, names))
    return groups


def _decode_stamped(rows: npt.NDArray[np.uint8], n_doubles: int) -> CdrBlock:
    rows = np.asarray(rows, dtype=np.uint8)
    k = rows.shape[0]
    stamp = np.empty(k, dtype=np.int64)
    values = np.empty((k, n_doubles), dtype=np.float64)
    frames: set[str] = set()
    if k == 0:
        return CdrBlock(stamp, values, ())
    for idx, at, names in _stamped_groups(rows, n_doubles):
        sub = rows[idx] if idx.size != k else rows
        stamp[idx] = _join_stamp(np.ascontiguousarray(sub[:, 4:8]).view("<i4")[:, 0], _u32(sub, 8))
        values[idx] = _f8(sub, at, n_doubles)
        frames.update(names)
    return CdrBlock(stamp, values, tuple(sorted(frames)))


def decode_pose_stamped(rows: npt.NDArray[np.uint8]) -> CdrBlock:
    """Decode ``geometry_msgs/msg/PoseStamped`` payloads of equal length.

    Parameters
    ----------
    rows : (k, P) uint8
        One CDR payload per row.

    Returns
    -------
    CdrBlock
        ``values`` is (k, 7): position x y z (m), then orientation x y z w.
    """
    return _decode_stamped(rows, 7)


def decode_point_stamped(rows: npt.NDArray[np.uint8]) -> CdrBlock:
    """Decode ``geometry_msgs/msg/PointStamped`` payloads of equal length.

    Parameters
    ----------
    rows : (k, P) uint8
        One CDR payload per row.

    Returns
    -------
    CdrBlock
        ``values`` is (k, 3): the point, m.
    """
    return _decode_stamped(rows, 3)


def decode_joint_state(rows: npt.NDArray[np.uint8]) -> CdrBlock:
    """Decode ``sensor_msgs/msg/JointState`` payloads of equal length (the ``position`` field).

    Every row must have the same header length, names and counts as the first (as written by
    :func:`encode_joint_state`); ``velocity`` and ``effort`` are ignored.

    Parameters
    ----------
    rows : (k, P) uint8
        One CDR payload per row.

    Returns
    -------
    CdrBlock
        ``values`` is (k, m): the positions.
    """
    rows = np.asarray(rows, dtype=np.uint8)
    k, size = rows.shape
    if k == 0:
        return CdrBlock(np.zeros(0, np.int64), np.zeros((0, 0)), ())
    _check_encapsulation(rows)
    first = bytes(rows[0])
    try:
        pos = 12
        (slen,) = struct.unpack_from("<I", first, pos)
        frame = first[pos + 4 : pos + 4 + slen - 1].decode("utf-8", errors="replace")
        pos = 4 + _align(pos - 4 + 4 + slen, 4)
        (n_names,) = struct.unpack_from("<I", first, pos)
        pos += 4
        for _ in range(n_names):
            pos = 4 + _align(pos - 4, 4)
            (nlen,) = struct.unpack_from("<I", first, pos)
            pos += 4 + nlen
        pos = 4 + _align(pos - 4, 4)
        (n_pos,) = struct.unpack_from("<I", first, pos)
        pos += 4
        at = 4 + _align(pos - 4, 8)
        if at + 8 * n_pos > size:
            raise CdrError(f"JointState payload of {size} bytes holds no {n_pos} positions")
    except struct.error as err:
        raise CdrError(f"JointState payload of {size} bytes does not decode: {err}") from err
    if (rows[:, 12:at] != rows[0, 12:at]).any():
        raise CdrError("JointState messages of equal length differ in frame_id or joint names")
    stamp = _join_stamp(np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0], _u32(rows, 8))
    return CdrBlock(stamp, _f8(rows, at, n_pos), (frame,))


@dataclass(frozen=True)
class DecodedEvents:
    """Decoded ``fulcrum_msgs/msg/BiopsyEvent`` messages.

    Attributes
    ----------
    stamp_ns : (k,) int64
        Event stamps, ns.
    sites : tuple of str
        Site labels (not yet checked).
    """

    stamp_ns: npt.NDArray[np.int64]
    sites: tuple[str, ...]


def decode_biopsy_events(rows: npt.NDArray[np.uint8]) -> DecodedEvents:
    """Decode ``fulcrum_msgs/msg/BiopsyEvent`` payloads of equal length.

    Parameters
    ----------
    rows : (k, P) uint8
        One CDR payload per row.
    """
    rows = np.asarray(rows, dtype=np.uint8)
    k, size = rows.shape
    if k == 0:
        return DecodedEvents(np.zeros(0, np.int64), ())
    if size < 16:
        raise CdrError(f"payload of {size} bytes is too short for a BiopsyEvent")
    _check_encapsulation(rows)
    stamp = _join_stamp(np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0], _u32(rows, 8))
    slen = _u32(rows, 12).astype(np.int64)
    if (slen < 1).any() or (16 + slen > size).any():
        i = int(np.flatnonzero((slen < 1) | (16 + slen > size))[0])
        raise CdrError(
            f"site string of message {i} claims {int(slen[i])} bytes in a payload of {size}"
        )
    sites = tuple(
        bytes(rows[i, 16 : 16 + int(slen[i]) - 1]).decode("utf-8", errors="replace")
        for i in range(k)
    )
    return DecodedEvents(stamp, sites)
