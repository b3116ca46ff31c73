"""The probe pose from a TF tree: the chain of transforms between two frames, composed.

``/tf`` carries dynamic transforms (stamped samples of a parent-to-child pose), ``/tf_static``
constant ones. :func:`chain` walks from each of the two frames up to their common ancestor
(every frame has at most one parent, as in tf2), then composes the edges along the way: static
edges as constants, dynamic edges sampled at the stamps of the chain's busiest dynamic edge
(the others interpolated there: linear in translation, slerp in rotation). All of it is numpy
over the samples; the Python loops run over the few edges of the chain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.io._cdr import TransformBlock
from fulcrum_analysis.io._format import (
    QUATERNION_NORM_TOLERANCE,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    quaternion_multiply,
    rotate,
    row_norms,
)

__all__ = ["Transforms", "chain"]


@dataclass(frozen=True)
class Transforms:
    """Transforms of one topic: each the child frame's pose in the parent frame.

    Attributes
    ----------
    stamp_ns : (m,) int64
        Sample times, ns.
    values : (m, 7) float64
        Translation (m), rotation quaternion x y z w.
    parent, child : (m,) object
        Frame names.
    arrival : (m,) int64
        Position of each transform's message among the topic's messages, as recorded (log
        time, file order): which of two samples of one edge at one stamp came first.
    """

    stamp_ns: np.ndarray
    values: np.ndarray
    parent: np.ndarray
    child: np.ndarray
    arrival: np.ndarray

    @staticmethod
    def of(block: TransformBlock, stamp_ns: np.ndarray, message_index: np.ndarray) -> Transforms:
        """The transforms of a decoded block, with the sample times chosen for them and the
        position of each of the block's messages among the topic's (``RawBatch.index``)."""
        names = np.array(block.frames, dtype=object)
        arrival = np.asarray(message_index, dtype=np.int64)[block.message]
        return Transforms(stamp_ns, block.values, names[block.parent], names[block.child], arrival)

    @staticmethod
    def join(parts: list[Transforms]) -> Transforms:
        """All the parts as one."""
        if not parts:
            empty = np.zeros(0, dtype=object)
            none = np.zeros(0, np.int64)
            return Transforms(none, np.zeros((0, 7)), empty, empty, none)
        return Transforms(
            np.concatenate([p.stamp_ns for p in parts]),
            np.concatenate([p.values for p in parts]),
            np.concatenate([p.parent for p in parts]),
            np.concatenate([p.child for p in parts]),
            np.concatenate([p.arrival for p in parts]),
        )


def _normalise(q: np.ndarray, path: str, what: str, topic: str, stamp: np.ndarray) -> np.ndarray:
    """``q`` normalised; a rotation off unit norm by more than the pose topic's tolerance is
    refused as the PoseStamped path refuses it (tf2 drops such a transform, it does not fix
    it), naming the topic, the edge and the sample's stamp."""
    norm = row_norms(q)  # no overflow warning for a component of 1e200
    if not np.isfinite(q).all() or (norm < 1e-9).any():
        raise SessionFormatError(
            f"{what}: a rotation is not finite or has zero norm; every transform needs a unit "
            "quaternion",
            path=path,
        )
    off = np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE
    if off.any():
        j = int(np.flatnonzero(off)[0])
        raise SessionFormatError(
            f"topic {topic}: {what}: rotation quaternion at stamp {int(stamp[j])} ns has norm "
            f"{norm[j]:.6g}, expected 1 within {QUATERNION_NORM_TOLERANCE:g} (tf2 drops such a "
            "transform)",
            path=path,
        )
    return q / norm[:, None]


def _slerp(q: np.ndarray, stamp: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Rotations ``q`` (m, 4) sampled at ``stamp`` (m,), interpolated at ``at`` (n,)."""
    if q.shape[0] == 1:
        return np.repeat(q, at.size, axis=0)
    j = np.clip(np.searchsorted(stamp, at, side="right") - 1, 0, stamp.size - 2)
    s = ((at - stamp[j]) / (stamp[j + 1] - stamp[j]).astype(np.float64))[:, None]
    a, b = q[j], q[j + 1].copy()
    dot = np.einsum("ij,ij->i", a, b)
    b[dot < 0] *= -1.0  # the short way round
    dot = np.abs(dot).clip(max=1.0)
    theta = np.arccos(dot)[:, None]
    sin = np.sin(theta)
    near = sin[:, 0] < 1e-9
    wa = np.where(
        near[:, None], 1.0 - s, np.sin((1.0 - s) * theta) / np.where(near[:, None], 1.0, sin)
    )
    wb = np.where(near[:, None], s, np.sin(s * theta) / np.where(near[:, None], 1.0, sin))
    out = wa * a + wb * b
    return np.asarray(out / np.linalg.norm(out, axis=1)[:, None])


class _Edge:
    """One parent -> child edge: constant (static) or sampled (dynamic).

    A dynamic edge sampled twice at one stamp keeps the sample that arrived first, as tf2 does
    (its cache ignores the later one, warning ``TF_REPEATED_DATA``); :attr:`repeated` counts
    the stamps whose samples differ (a republished same value is no conflict) and the samples
    so dropped, and gives the first such stamp.
    """

    def __init__(
        self, stamp: np.ndarray, values: np.ndarray, static: bool, arrival: np.ndarray
    ) -> None:
        order = np.lexsort((arrival, stamp))  # by stamp, then as recorded
        stamp, values = stamp[order], values[order]
        self.repeated: tuple[int, int, int] | None = None
        if static:
            stamp, values = stamp[-1:], values[-1:]  # the latest static value holds
        else:
            first = np.r_[True, stamp[1:] != stamp[:-1]]
            if not first.all():
                # each sample against the first of its stamp
                head = np.maximum.accumulate(np.where(first, np.arange(stamp.size), 0))
                differs = (values != values[head]).any(axis=1)
                if differs.any():
                    self.repeated = (
                        int(np.unique(stamp[differs]).size),
                        int(differs.sum()),
                        int(stamp[differs][0]),
                    )
            stamp, values = stamp[first], values[first]
        self.static = static
        self.stamp = stamp
        self.values = values

    def at(self, when: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translation (n, 3) and rotation (n, 4) at the times ``when`` (n,)."""
        if self.static or self.stamp.size == 1:
            n = when.size
            return np.repeat(self.values[:, :3], n, 0), np.repeat(self.values[:, 3:], n, 0)
        t = self.stamp.astype(np.float64)
        w = when.astype(np.float64)
        trans = np.stack([np.interp(w, t, self.values[:, i]) for i in range(3)], axis=1)
        return trans, _slerp(self.values[:, 3:], self.stamp, when)


def _ancestors(frame: str, parent: dict[str, str], path: str) -> list[str]:
    line = [frame]
    while line[-1] in parent:
        up = parent[line[-1]]
        if up in line:
            loop = " -> ".join([*line[line.index(up) :], up])
            raise SessionFormatError(
                f"the TF tree has a loop ({loop}): every frame needs one parent and no frame "
                "may be its own ancestor",
                path=path,
            )
        line.append(up)
    return line


def chain(
    dynamic: Transforms,
    static: Transforms,
    base: str,
    probe: str,
    path: str,
    notes: list[str] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose of ``probe`` in ``base`` over time, composed along the TF tree.

    Parameters
    ----------
    dynamic, static : Transforms
        The transforms of ``/tf`` and of ``/tf_static``.
    base, probe : str
        The frames (``--pose-frames BASE PROBE``).
    path : str
        The recording (for error messages).
    notes : list of str, optional
        Gets a note per ``/tf_static`` edge published with different values (the latest by
        stamp holds) and per ``/tf`` edge sampled with different values at one stamp (the
        first by arrival holds, as in tf2).

    Returns
    -------
    stamp_ns : (n,) int64
        The stamps of the chain's busiest dynamic edge, within the time span of every dynamic
        edge of the chain.
    position_m : (n, 3) float64
    orientation_xyzw : (n, 4) float64

    Raises
    ------
    SessionFormatError
        A frame with two parents, a loop, no chain between the frames (naming the frames
        found), a chain without a dynamic edge, a non-unit rotation.
    """
    edges: dict[tuple[str, str], _Edge] = {}
    parent: dict[str, str] = {}
    for tf, is_static in ((static, True), (dynamic, False)):
        pairs = np.stack([tf.parent, tf.child], axis=1) if tf.parent.size else np.zeros((0, 2))
        for p, c in {(str(a), str(b)) for a, b in pairs.tolist()}:
            if parent.get(c, p) != p:
                raise SessionFormatError(
                    f"frame {c!r} has two parents in the TF tree ({parent[c]!r} and {p!r})",
                    path=path,
                )
            parent[c] = p
            sel = (tf.parent == p) & (tf.child == c)
            vals = tf.values[sel].copy()
            topic = TF_STATIC_TOPIC if is_static else TF_TOPIC
            what = f"transform {p} -> {c}"
            vals[:, 3:] = _normalise(vals[:, 3:], path, what, topic, tf.stamp_ns[sel])
            edge = _Edge(tf.stamp_ns[sel], vals, is_static, tf.arrival[sel])
            if is_static and notes is not None:
                distinct = np.unique(vals, axis=0).shape[0]
                if distinct > 1:
                    notes.append(
                        f"topic {topic}: {what} published with {distinct} different values; "
                        f"the latest (stamp {int(edge.stamp[0])} ns) holds"
                    )
            if edge.repeated is not None and notes is not None:
                stamps, dropped, at = edge.repeated
                notes.append(
                    f"topic {topic}: {what}: {stamps} stamp(s) carry different values (the "
                    f"first at {at} ns); at each the first by arrival holds and the {dropped} "
                    "later sample(s) are dropped, as tf2 does (TF_REPEATED_DATA)"
                )
            edges[(p, c)] = edge
    frames = sorted(set(parent) | set(parent.values()))
    up_probe = _ancestors(probe, parent, path)
    up_base = _ancestors(base, parent, path)
    common = next((f for f in up_probe if f in up_base), None)
    if base not in frames or probe not in frames or common is None:
        raise SessionFormatError(
            f"no chain of transforms from {base!r} to {probe!r} in /tf and /tf_static; frames "
            f"found: {', '.join(frames) if frames else 'none'}",
            path=path,
        )
    # from the common ancestor down to each frame
    down_probe = [edges[(up_probe[i + 1], up_probe[i])] for i in range(up_probe.index(common))][
        ::-1
    ]
    down_base = [edges[(up_base[i + 1], up_base[i])] for i in range(up_base.index(common))][::-1]
    moving = [e for e in down_probe + down_base if not e.static]
    if not moving:
        raise SessionFormatError(
            f"the chain from {base!r} to {probe!r} is all static (/tf_static): no motion to "
            "analyse; the probe's transform must be on /tf",
            path=path,
        )
    busiest = max(moving, key=lambda e: e.stamp.size)
    lo = max(int(e.stamp[0]) for e in moving)
    hi = min(int(e.stamp[-1]) for e in moving)
    stamp = busiest.stamp[(busiest.stamp >= lo) & (busiest.stamp <= hi)]
    n = stamp.size

    def compose(down: list[_Edge]) -> tuple[np.ndarray, np.ndarray]:
        pos = np.zeros((n, 3))
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        for e in down:
            t, q = e.at(stamp)
            pos = pos + rotate(rot, t)
            rot = quaternion_multiply(rot, q)
        return pos, rot

    p_probe, q_probe = compose(down_probe)
    p_base, q_base = compose(down_base)
    inv = q_base * np.array([-1.0, -1.0, -1.0, 1.0])
    position = rotate(inv, p_probe - p_base)
    orientation = quaternion_multiply(inv, q_probe)
    return stamp.astype(np.int64), position, orientation
