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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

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
    names : tuple of str
        ``sensor_msgs/msg/JointState``: the joint names of every message of the group (CDR;
        empty for other types).
    """

    stamp_ns: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]
    frame_ids: tuple[str, ...]
    names: tuple[str, ...] = ()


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


def _joint_state_template(
    frame_id: str, k: int, names: Sequence[str] | None = None
) -> _CdrTemplate:
    t = _CdrTemplate()
    t.header(frame_id)
    t.u32(k)
    for j in range(k):
        t.string(str(j) if names is None else names[j])
    t.u32(k)
    t.doubles("position", k)
    t.u32(0)  # velocity
    t.u32(0)  # effort
    return t


def encode_joint_state(
    stamp_ns: npt.NDArray[np.int64],
    values: npt.NDArray[np.float64],
    frame_id: str,
    names: Sequence[str] | None = None,
) -> npt.NDArray[np.uint8]:
    """CDR payloads of ``sensor_msgs/msg/JointState`` carrying k values per sample.

    ``name`` is ``names`` (default ``["0", "1", ..., "k-1"]``), ``position`` the values,
    ``velocity`` and ``effort`` empty.

    Parameters
    ----------
    stamp_ns : (n,) int64
        Header stamps, ns.
    values : (n, k) float64
        Values, written unchanged.
    frame_id : str
        ``header.frame_id`` of every message.
    names : sequence of str, optional
        The k joint names.

    Returns
    -------
    (n, P) uint8
    """
    values = np.asarray(values, dtype=np.float64)
    if names is not None and len(names) != values.shape[1]:
        raise ValueError(f"{len(names)} joint names for {values.shape[1]} values")
    t = _joint_state_template(frame_id, values.shape[1], names)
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
    head = rows[:, :2] if rows.strides[1] == 1 else np.ascontiguousarray(rows[:, :2])
    if (head.view("<u2")[:, 0] == 0x0100).all():  # 00 01: one comparison a row
        return
    bad = (rows[:, 0] != 0) | (rows[:, 1] != 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        kind = "big-endian CDR" if rows[i, 1] == 0 else f"encapsulation {bytes(rows[i, :2])!r}"
        raise CdrError(
            f"message {i} of the group uses {kind}; only little-endian CDR (00 01) is supported"
        )


def _u32(rows: npt.NDArray[np.uint8], at: int) -> npt.NDArray[np.uint32]:
    cols = rows[:, at : at + 4]
    return (cols if cols.strides[1] == 1 else np.ascontiguousarray(cols)).view("<u4")[:, 0]


def _header_stamp(rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.int64]:
    """The ``builtin_interfaces/Time`` at bytes 4..12 of every row (int32 sec, uint32 nsec), ns."""
    if rows.strides[1] != 1:
        rows = np.ascontiguousarray(rows[:, :12])
    return _join_stamp(rows[:, 4:8].view("<i4")[:, 0], rows[:, 8:12].view("<u4")[:, 0])


def _f8(rows: npt.NDArray[np.uint8], at: int, count: int) -> npt.NDArray[np.float64]:
    """The ``count`` doubles at byte ``at`` of every row: a view of ``rows`` when its rows are
    contiguous bytes (no copy: the caller copies once, into the series it fills)."""
    cols = rows[:, at : at + 8 * count]
    if cols.strides[1] != 1:
        cols = np.ascontiguousarray(cols)
    out = cols.view("<f8")
    return out if out.dtype == np.float64 else out.astype(np.float64)


def _all_like_first(a: npt.NDArray[np.uint8]) -> bool:
    """Whether every row of ``a`` (k, w) equals its first, compared 8, 4, 2, 1 bytes at a time
    (a byte-by-byte comparison of a strided view costs ten times more)."""
    if a.strides[1] != 1:
        a = np.ascontiguousarray(a)
    at, width = 0, a.shape[1]
    for size, kind in ((8, "<u8"), (4, "<u4"), (2, "<u2"), (1, "u1")):
        while width - at >= size:
            col = a[:, at : at + size].view(kind)[:, 0]
            if not (col == col[0]).all():
                return False
            at += size
    return True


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
        text = rows[:, 16 : 16 + slen - 1] if uniform else rows[idx, 16 : 16 + slen - 1]
        # one frame id per topic is the rule: compare with the first before sorting them all
        frames = text[:1] if _all_like_first(text) else np.unique(text, axis=0)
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
    groups = _stamped_groups(rows, n_doubles)
    if len(groups) == 1 and groups[0][0].size == k:  # one frame id (the rule): no scatter
        _, at, names = groups[0]
        stamp = _header_stamp(rows)
        return CdrBlock(stamp, _f8(rows, at, n_doubles), tuple(sorted(set(names))))
    for idx, at, names in groups:
        sub = rows[idx] if idx.size != k else rows
        stamp[idx] = _header_stamp(sub)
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
        names = []
        for _ in range(n_names):
            pos = 4 + _align(pos - 4, 4)
            (nlen,) = struct.unpack_from("<I", first, pos)
            raw = first[pos + 4 : pos + 4 + nlen]
            names.append(raw[:-1].decode("utf-8", errors="replace") if nlen else "")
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
    stamp = _header_stamp(rows)
    return CdrBlock(stamp, _f8(rows, at, n_pos), (frame,), tuple(names))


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
    stamp = _header_stamp(rows)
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


# -- a vectorised cursor: any layout of header, strings, sequences and doubles -------------------


class _Cursor:
    """Reads the same field of every row at once, each row at its own offset.

    ``rows`` is (k, P); ``pos`` (k,) the byte offset of each row's next field. In ``cdr`` the
    rows start with the 4-byte encapsulation header and fields are aligned to their size
    relative to its end; in ``ros1`` there is no header and no alignment. Every read checks
    that it stays inside the payload.
    """

    def __init__(self, rows: npt.NDArray[np.uint8], dialect: str) -> None:
        self.rows = rows
        self.ros1 = dialect == "ros1"
        if not self.ros1:
            _check_encapsulation(rows)
        self.pos = np.full(rows.shape[0], 0 if self.ros1 else 4, dtype=np.int64)
        self._k = np.arange(rows.shape[0])[:, None]

    def take(self, rows: npt.NDArray[np.intp]) -> _Cursor:
        """A cursor over a subset of the rows, at their current offsets."""
        sub = _Cursor.__new__(_Cursor)
        sub.rows, sub.ros1, sub.pos = self.rows[rows], self.ros1, self.pos[rows]
        sub._k = np.arange(rows.size)[:, None]
        return sub

    def _align(self, size: int) -> None:
        if not self.ros1:
            self.pos = 4 + (self.pos - 4 + size - 1) // size * size

    def _bytes(self, n: int, what: str) -> npt.NDArray[np.uint8]:
        end = self.pos + n
        size = self.rows.shape[1]
        if (end > size).any():
            raise CdrError(f"payload of {size} bytes ends inside {what}")
        first = int(self.pos[0]) if self.pos.size else 0
        if (self.pos == first).all():  # one layout for all rows (the rule): a plain slice
            out = self.rows[:, first : first + n]
        else:
            out = self.rows[self._k, self.pos[:, None] + np.arange(n)]
        self.pos = end
        return out

    def u32(self, what: str) -> npt.NDArray[np.int64]:
        self._align(4)
        return np.ascontiguousarray(self._bytes(4, what)).view("<u4")[:, 0].astype(np.int64)

    def stamp(self) -> npt.NDArray[np.int64]:
        self._align(4)
        raw = np.ascontiguousarray(self._bytes(8, "a stamp"))
        sec = raw[:, :4].copy().view("<u4" if self.ros1 else "<i4")[:, 0]
        return _join_stamp(sec, raw[:, 4:].copy().view("<u4")[:, 0])

    def string(self, what: str) -> npt.NDArray[np.int64]:
        """Skip a string; the (k,) index of each row's text among the distinct texts."""
        n = self.u32(what)
        if not self.ros1 and (n < 1).any():
            raise CdrError(f"{what} has length 0 (a CDR string includes its NUL)")
        n_text = n if self.ros1 else n - 1
        size = self.rows.shape[1]
        if (self.pos + n > size).any():
            raise CdrError(f"payload of {size} bytes ends inside {what}")
        start = self.pos
        self.pos = self.pos + n
        return self._text_index(start, n_text)

    def _text_index(self, start: np.ndarray, n: np.ndarray) -> npt.NDArray[np.int64]:
        width = int(n.max()) if n.size else 0
        if n.size and (start == start[0]).all() and (n == width).all():
            text = self.rows[:, int(start[0]) : int(start[0]) + width]  # one layout: a slice
        else:
            cols = np.arange(width)
            idx = np.minimum(start[:, None] + cols, self.rows.shape[1] - 1)
            text = np.where(cols < n[:, None], self.rows[self._k, idx], 0).astype(np.uint8)
        # one frame per topic is the rule: compare with the first before sorting them all
        if (text == text[:1]).all():
            self.texts: tuple[str, ...] = (_utf8(text[0]),) if text.shape[0] else ()
            return np.zeros(text.shape[0], dtype=np.int64)
        uniq, inverse = np.unique(text, axis=0, return_inverse=True)
        self.texts = tuple(_utf8(u) for u in uniq)
        return inverse.reshape(-1).astype(np.int64)

    def doubles(self, count: int, what: str) -> npt.NDArray[np.float64]:
        self._align(8)
        return _f8(self._bytes(8 * count, what), 0, count)  # a view where the rows are


def _utf8(raw: npt.NDArray[np.uint8]) -> str:
    return bytes(raw).rstrip(b"\x00").decode("utf-8", errors="replace")


def _header(cur: _Cursor) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], tuple[str, ...]]:
    """std_msgs/Header: (stamps, index of each row's frame id, the frame ids)."""
    if cur.ros1:
        cur.u32("header.seq")
    stamp = cur.stamp()
    frame = cur.string("header.frame_id")
    return stamp, frame, cur.texts


def _stamped(
    n_doubles: int, child: bool = False
) -> Callable[[npt.NDArray[np.uint8], str], CdrBlock]:
    def decode(rows: npt.NDArray[np.uint8], dialect: str) -> CdrBlock:
        rows = np.asarray(rows, dtype=np.uint8)
        if rows.shape[0] == 0:
            return CdrBlock(np.zeros(0, np.int64), np.zeros((0, n_doubles)), ())
        cur = _Cursor(rows, dialect)
        stamp, _, frames = _header(cur)
        if child:
            cur.string("child_frame_id")
        values = cur.doubles(n_doubles, f"{n_doubles} doubles")
        return CdrBlock(stamp, values, tuple(sorted(frames)))

    return decode


@dataclass(frozen=True)
class TransformBlock:
    """Decoded transforms (of ``tf2_msgs/msg/TFMessage`` or ``TransformStamped`` messages).

    Attributes
    ----------
    message : (m,) int64
        Row (message) each transform came from.
    stamp_ns : (m,) int64
        Header stamps, ns.
    values : (m, 7) float64
        Translation x y z (m), rotation x y z w: the child frame's pose in the parent frame.
    parent, child : (m,) int64
        Index of each transform's frames in ``frames``.
    frames : tuple of str
        Frame names.
    """

    message: npt.NDArray[np.int64]
    stamp_ns: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]
    parent: npt.NDArray[np.int64]
    child: npt.NDArray[np.int64]
    frames: tuple[str, ...]


def _transforms(cur: _Cursor, message: np.ndarray, out: list[tuple[np.ndarray, ...]]) -> None:
    stamp, parent, parents = _header(cur)
    child = cur.string("child_frame_id")
    children = cur.texts
    values = cur.doubles(7, "a transform")
    out.append((message, stamp, values, np.array(parents)[parent], np.array(children)[child]))


def _block(parts: list[tuple[np.ndarray, ...]]) -> TransformBlock:
    if not parts:
        z = np.zeros(0, np.int64)
        return TransformBlock(z, z, np.zeros((0, 7)), z, z, ())
    message, stamp, values, parent, child = (np.concatenate(p) for p in zip(*parts, strict=True))
    frames, inverse = np.unique(np.concatenate([parent, child]), return_inverse=True)
    m = message.size
    order = np.lexsort((stamp, message))
    return TransformBlock(
        message[order],
        stamp[order],
        values[order],
        inverse[:m][order].astype(np.int64),
        inverse[m:][order].astype(np.int64),
        tuple(str(f) for f in frames),
    )


def decode_tf_message(rows: npt.NDArray[np.uint8], dialect: str = "cdr") -> TransformBlock:
    """Decode ``tf2_msgs/msg/TFMessage`` payloads of equal length.

    Messages are grouped by how many transforms they hold; each group is read field by field
    for all its rows at once.

    Parameters
    ----------
    rows : (k, P) uint8
        One payload per row.
    dialect : {"cdr", "ros1"}
        Serialisation.
    """
    rows = np.asarray(rows, dtype=np.uint8)
    parts: list[tuple[np.ndarray, ...]] = []
    if rows.shape[0] == 0:
        return _block(parts)
    cur = _Cursor(rows, dialect)
    count = cur.u32("the transform count")
    if (count * 8 * 7 > rows.shape[1]).any():
        i = int(np.flatnonzero(count * 8 * 7 > rows.shape[1])[0])
        raise CdrError(f"message {i} claims {int(count[i])} transforms in {rows.shape[1]} bytes")
    for c in np.unique(count).tolist():
        idx = np.flatnonzero(count == c)
        sub = cur.take(idx)
        for _ in range(c):
            _transforms(sub, idx, parts)
    return _block(parts)


def decode_transform_stamped(rows: npt.NDArray[np.uint8], dialect: str = "cdr") -> TransformBlock:
    """Decode ``geometry_msgs/msg/TransformStamped`` payloads of equal length.

    Parameters
    ----------
    rows : (k, P) uint8
        One payload per row.
    dialect : {"cdr", "ros1"}
        Serialisation.
    """
    rows = np.asarray(rows, dtype=np.uint8)
    parts: list[tuple[np.ndarray, ...]] = []
    if rows.shape[0]:
        _transforms(_Cursor(rows, dialect), np.arange(rows.shape[0]), parts)
    return _block(parts)


def _joint_state_any(rows: npt.NDArray[np.uint8], dialect: str) -> CdrBlock:
    rows = np.asarray(rows, dtype=np.uint8)
    if dialect == "cdr":
        try:  # the rule: one layout, one set of names in one order, read in one slice
            return decode_joint_state(rows)
        except CdrError as err:
            if "differ in frame_id or joint names" not in err.message:
                raise
    if rows.shape[0] == 0:
        return CdrBlock(np.zeros(0, np.int64), np.zeros((0, 0)), ())
    cur = _Cursor(rows, dialect)
    stamp, _, frames = _header(cur)
    n_names = cur.u32("name[]")
    if (n_names != n_names[0]).any():
        raise CdrError("JointState messages of equal length differ in their number of names")
    # each message's names as ids into one list (every name slot has its own distinct texts)
    names: list[str] = []
    ids = np.empty((rows.shape[0], int(n_names[0])), dtype=np.int64)
    for j in range(ids.shape[1]):
        slot = cur.string("a joint name")
        local = np.array([_name_id(names, text) for text in cur.texts], dtype=np.int64)
        ids[:, j] = local[slot]
    n_pos = cur.u32("position[]")
    if (n_pos != n_pos[0]).any():
        raise CdrError("JointState messages of equal length differ in their number of positions")
    values = cur.doubles(int(n_pos[0]), "position[]")
    if ids.shape[1] and ids.shape[1] != int(n_pos[0]):
        raise CdrError(
            f"JointState messages carry {ids.shape[1]} joint names and {int(n_pos[0])} positions"
        )
    first = ids[0]
    if len(set(first.tolist())) != first.size:
        raise CdrError(f"a JointState message names joint {names[_twice(first)]!r} twice")
    other = np.flatnonzero((ids != first).any(axis=1))
    if other.size:  # the same joints in another order: positions put in the first's order
        values = np.array(values)
        patterns, which = np.unique(ids[other], axis=0, return_inverse=True)
        for p, pattern in enumerate(patterns):
            if sorted(pattern.tolist()) != sorted(first.tolist()):
                a = ", ".join(names[i] for i in first)
                b = ", ".join(names[i] for i in pattern)
                raise CdrError(
                    f"messages name different joints ({a} and {b}); every message of the "
                    "joint log must carry the same joints (in any order)"
                )
            perm = np.argsort(pattern)[np.argsort(np.argsort(first))]
            at = other[which.reshape(-1) == p]
            values[at] = values[at][:, perm]
    joint_names = tuple(names[i] for i in first)
    return CdrBlock(stamp, values, tuple(sorted(frames)), joint_names)


def _name_id(names: list[str], text: str) -> int:
    if text not in names:
        names.append(text)
    return names.index(text)


def _twice(ids: npt.NDArray[np.int64]) -> int:
    seen: set[int] = set()
    for i in ids.tolist():
        if i in seen:
            return int(i)
        seen.add(i)
    raise AssertionError("no name twice")


def _biopsy_events_any(rows: npt.NDArray[np.uint8], dialect: str) -> DecodedEvents:
    rows = np.asarray(rows, dtype=np.uint8)
    if dialect == "cdr":
        return decode_biopsy_events(rows)
    if rows.shape[0] == 0:
        return DecodedEvents(np.zeros(0, np.int64), ())
    cur = _Cursor(rows, dialect)
    stamp = cur.stamp()
    site = cur.string("site")
    texts = cur.texts
    return DecodedEvents(stamp, tuple(texts[i] for i in site.tolist()))


def _fast_or_cursor(
    fast: Callable[[npt.NDArray[np.uint8]], CdrBlock], n_doubles: int
) -> Callable[[npt.NDArray[np.uint8], str], CdrBlock]:
    slow = _stamped(n_doubles)

    def decode(rows: npt.NDArray[np.uint8], dialect: str) -> CdrBlock:
        return fast(rows) if dialect == "cdr" else slow(rows, dialect)

    return decode


@dataclass(frozen=True)
class Codec:
    """How to decode one message type in bulk.

    Attributes
    ----------
    kind : str
        What the decoded values are: ``pose`` (CdrBlock, 7 values: position m, quaternion
        x y z w), ``point`` (CdrBlock, 3 values, m), ``joints`` (CdrBlock, the positions),
        ``transforms`` (TransformBlock, any number per message), ``transform``
        (TransformBlock, one per message: a pose topic may be one), ``events``
        (DecodedEvents).
    decode : callable
        ``decode(rows (k, P) uint8, dialect "cdr" | "ros1")``.
    """

    kind: str
    decode: Callable[[npt.NDArray[np.uint8], str], Any]


#: Every message type the loaders read, by its ROS 2 name (ROS 1 names map onto these through
#: :func:`codec_for`). To read a new type, add a decoder here and say which role takes it in
#: ``fulcrum_analysis.io._mapping.ROLE_KINDS``.
CODECS: dict[str, Codec] = {
    "geometry_msgs/msg/PoseStamped": Codec("pose", _fast_or_cursor(decode_pose_stamped, 7)),
    "geometry_msgs/msg/PointStamped": Codec("point", _fast_or_cursor(decode_point_stamped, 3)),
    "geometry_msgs/msg/TransformStamped": Codec("transform", decode_transform_stamped),
    "tf2_msgs/msg/TFMessage": Codec("transforms", decode_tf_message),
    "sensor_msgs/msg/JointState": Codec("joints", _joint_state_any),
    "fulcrum_msgs/msg/BiopsyEvent": Codec("events", _biopsy_events_any),
}

#: ROS 1 names that are not the ROS 2 name without ``/msg/``.
_ALIASES = {"tf/tfMessage": "tf2_msgs/msg/TFMessage"}


def type_key(name: str) -> str:
    """The :data:`CODECS` key of a type name (``pkg/Type`` or ``pkg/msg/Type``)."""
    name = _ALIASES.get(name, name)
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def codec_for(name: str) -> Codec | None:
    """The codec of a message type (either ROS generation's name), None if unknown."""
    return CODECS.get(type_key(name))
