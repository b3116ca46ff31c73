r"""Serial kinematic chains and their forward kinematics, vectorised over samples.

A :class:`KinematicChain` is the path of joints from a base link to a tip link of a robot model
(built from a URDF by :func:`fulcrum_analysis.io.robot.load_chain`). Each joint is URDF's: a
fixed transform from the parent link's frame to the joint frame (``origin``: a translation, then
the rotation of fixed-axis roll-pitch-yaw angles), followed by the joint's motion along or about
its unit ``axis`` (in the joint frame): a rotation by ``q`` rad for ``revolute`` and
``continuous`` joints, a translation by ``q`` mm for ``prismatic`` ones, nothing for ``fixed``.

Units: millimetres and radians (the io layer converts URDF's and JointState's metres).

Forward kinematics runs over all ``n`` samples at once: one batched rigid-transform product per
joint (the 4x4 product, with the rotation (n, 3, 3) and translation (n, 3) kept apart since the
last row is constant). The motion of a revolute joint is Rodrigues' rotation
``R(q) = cos q (I - k k^T) + sin q [k]x + k k^T``, so ``R_parent R(q)`` is three constant 3x3
products of the stacked rotations (each one BLAS call on an (3n, 3) array) weighted by
``cos q`` and ``sin q``; there is no per-sample Python loop.

The first-order sensitivity of a link's frame to the chain's kinematic parameters (an offset of
each moving joint, the length of each joint's origin translation) is :meth:`KinematicChain.
parameter_jacobian`; :mod:`fulcrum_analysis.core.budget` propagates it to the fulcrum and the
tip errors.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.errors import InvalidInputError

__all__ = [
    "JOINT_KINDS",
    "ChainJoint",
    "Frames",
    "KinematicChain",
    "KinematicParameter",
    "rpy_matrix",
]

FloatArray = npt.NDArray[np.float64]
JointKind = Literal["revolute", "continuous", "prismatic", "fixed"]
#: The joint types a chain may hold (URDF's ``floating`` and ``planar`` have no one axis).
JOINT_KINDS: tuple[str, ...] = ("revolute", "continuous", "prismatic", "fixed")
_ROTARY = ("revolute", "continuous")
#: Samples per block of the forward kinematics: a block's (3, 3, b) arrays fit in the cache.
_BLOCK = 4096
_EYE = np.eye(3)
_EYE.setflags(write=False)
#: Below this length (mm) a joint origin has no direction: it has no link length to perturb.
_MIN_LINK_MM = 1e-9


def rpy_matrix(rpy: npt.ArrayLike) -> FloatArray:
    """URDF's rotation of fixed-axis roll, pitch, yaw angles: ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    rpy : (3,) array_like
        Roll, pitch, yaw, rad.

    Returns
    -------
    (3, 3) float64
        The rotation matrix.
    """
    r, p, y = np.asarray(rpy, dtype=np.float64)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _z_to(k: FloatArray) -> FloatArray:
    """A rotation whose third column is the unit vector ``k``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(k[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, k)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(k, x), k])


@dataclass(frozen=True, eq=False)
class ChainJoint:
    """One joint of a chain, as URDF defines it.

    Attributes
    ----------
    name : str
        Joint name.
    kind : {"revolute", "continuous", "prismatic", "fixed"}
        Joint type.
    parent, child : str
        Parent and child link names.
    origin_mm : (3,) float64
        Translation from the parent link's frame to the joint frame, mm (in the parent frame).
    origin_rotation : (3, 3) float64
        Rotation from the parent link's frame to the joint frame.
    axis : (3,) float64
        Unit joint axis in the joint frame (ignored for fixed joints).
    """

    name: str
    kind: JointKind
    parent: str
    child: str
    origin_mm: FloatArray
    origin_rotation: FloatArray
    axis: FloatArray

    def __post_init__(self) -> None:
        if self.kind not in JOINT_KINDS:
            raise InvalidInputError(
                f"joint {self.name!r} has type {self.kind!r}; a chain holds "
                f"{', '.join(JOINT_KINDS)} joints"
            )
        origin = np.array(self.origin_mm, dtype=np.float64).reshape(3)
        rot = np.array(self.origin_rotation, dtype=np.float64).reshape(3, 3)
        axis = np.array(self.axis, dtype=np.float64).reshape(3)
        # 15 numbers: Python's math is some times faster than numpy's calls on them (a model of
        # 20,000 joints makes as many)
        along = axis.tolist()
        if not all(map(math.isfinite, [*origin.tolist(), *rot.ravel().tolist(), *along])):
            raise InvalidInputError(f"joint {self.name!r}: origin or axis is not finite")
        norm = math.hypot(*along)
        if self.kind != "fixed":
            if norm < 1e-12:
                raise InvalidInputError(f"joint {self.name!r} has a zero axis")
            axis = axis / norm
        for arr in (origin, rot, axis):
            arr.setflags(write=False)
        object.__setattr__(self, "origin_mm", origin)
        object.__setattr__(self, "origin_rotation", rot)
        object.__setattr__(self, "axis", axis)

    @property
    def moves(self) -> bool:
        """Whether the joint has a coordinate (not ``fixed``)."""
        return self.kind != "fixed"

    @property
    def rotary(self) -> bool:
        """Whether the joint rotates (``revolute`` or ``continuous``)."""
        return self.kind in _ROTARY


@dataclass(frozen=True, eq=False)
class Frames:
    """Poses of one link's frame in the chain's base frame, one per sample.

    Attributes
    ----------
    rotation : (n, 3, 3) float64
        Columns are the link frame's x, y, z axes in the base frame.
    position_mm : (n, 3) float64
        Origin of the link frame in the base frame, mm.
    """

    rotation: FloatArray
    position_mm: FloatArray

    def matrices(self) -> FloatArray:
        """(n, 4, 4) homogeneous transforms ``base_to_link`` (translation in mm)."""
        n = self.position_mm.shape[0]
        out = np.zeros((n, 4, 4))
        out[:, :3, :3] = self.rotation
        out[:, :3, 3] = self.position_mm
        out[:, 3, 3] = 1.0
        return out


@dataclass(frozen=True)
class KinematicParameter:
    """One kinematic parameter of a chain that :meth:`KinematicChain.parameter_jacobian` varies.

    Attributes
    ----------
    joint : str
        The joint it belongs to.
    kind : {"offset", "length"}
        ``offset``: a constant added to the joint coordinate (rad for rotary joints, mm for
        prismatic ones: an encoder's zero); ``length``: the length of the joint's origin
        translation, along its own direction, mm (the link length from the parent joint).
    unit : str
        ``"rad"`` or ``"mm"``.
    """

    joint: str
    kind: Literal["offset", "length"]
    unit: str


@dataclass(frozen=True, eq=False)
class KinematicChain:
    """The serial chain of joints from ``base_link`` to ``tip_link``.

    Attributes
    ----------
    joints : tuple of ChainJoint
        In order from the base; each joint's parent is the previous joint's child.
    base_link : str
        The link whose frame the poses are expressed in.
    """

    joints: tuple[ChainJoint, ...]
    base_link: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(self.joints))
        parent = self.base_link
        for j in self.joints:
            if j.parent != parent:
                raise InvalidInputError(
                    f"joint {j.name!r} has parent link {j.parent!r}, expected {parent!r}: the "
                    "joints of a chain must follow one another"
                )
            parent = j.child

    @property
    def tip_link(self) -> str:
        """The last link of the chain."""
        return self.joints[-1].child if self.joints else self.base_link

    @property
    def links(self) -> tuple[str, ...]:
        """The links of the chain from the base link to the tip link."""
        return (self.base_link, *(j.child for j in self.joints))

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the moving joints, the columns of ``q``, in chain order."""
        return tuple(j.name for j in self.joints if j.moves)

    @property
    def parameters(self) -> tuple[KinematicParameter, ...]:
        """What :meth:`parameter_jacobian` varies: an offset of every moving joint, then the
        length of every joint origin with a non-zero translation, in chain order."""
        offsets = [
            KinematicParameter(j.name, "offset", "rad" if j.rotary else "mm")
            for j in self.joints
            if j.moves
        ]
        lengths = [
            KinematicParameter(j.name, "length", "mm")
            for j in self.joints
            if float(np.linalg.norm(j.origin_mm)) > _MIN_LINK_MM
        ]
        return (*offsets, *lengths)

    def spherical_wrist_link(self) -> str | None:
        """The link whose origin is the centre of the chain's (last) spherical wrist, if any.

        A spherical wrist is three consecutive moving joints, all rotary, with no translation
        from the first one's frame to the third one's (fixed joints between them included):
        their axes meet at the first one's origin whatever the angles. The link returned is the
        first wrist joint's child, whose origin is that point (W).
        """
        moving = [i for i, j in enumerate(self.joints) if j.moves]
        for a, b, c in reversed(list(zip(moving, moving[1:], moving[2:], strict=False))):
            if not all(self.joints[i].rotary for i in (a, b, c)):
                continue
            if all(not self.joints[i].origin_mm.any() for i in range(a + 1, c + 1)):
                return self.joints[a].child
        return None

    def _link_index(self, link: str) -> int:
        try:
            return self.links.index(link)
        except ValueError:
            raise InvalidInputError(
                f"link {link!r} is not on the chain from {self.base_link!r} to "
                f"{self.tip_link!r} (links: {', '.join(self.links)})"
            ) from None

    def _coordinates(self, q: npt.ArrayLike) -> FloatArray:
        arr = np.asarray(q, dtype=np.float64)
        m = len(self.joint_names)
        if arr.ndim != 2 or arr.shape[1] != m:
            raise InvalidInputError(
                f"q has shape {arr.shape}, expected (n, {m}): one column per moving joint "
                f"({', '.join(self.joint_names)})"
            )
        if not np.isfinite(arr).all():
            row, col = (int(v[0]) for v in np.nonzero(~np.isfinite(arr)))
            raise InvalidInputError(
                f"q is not finite (NaN or Inf) at sample {row}, joint {self.joint_names[col]!r}"
            )
        return arr

    @functools.cached_property
    def _plan(self) -> tuple[tuple[FloatArray, FloatArray, FloatArray], ...]:
        """Per joint: the constant rotation and translation from the previous working frame to
        this joint's working frame before its motion, and ``V`` (see :meth:`_walk`); the
        products over all the joints at once."""
        if not self.joints:
            return ()
        vs = [_z_to(j.axis) if j.moves else _EYE for j in self.joints]
        v = np.stack(vs)
        v_prev = np.concatenate([_EYE[None], v[:-1]]).transpose(0, 2, 1)
        rot = v_prev @ np.stack([j.origin_rotation for j in self.joints]) @ v
        t = (v_prev @ np.stack([j.origin_mm for j in self.joints])[:, :, None])[:, :, 0]
        return tuple(zip(rot, t, vs, strict=True))

    @functools.cached_property
    def _fixed_runs(self) -> dict[int, tuple[int, FloatArray, FloatArray]]:
        """Runs of three or more consecutive fixed joints: first joint -> (the run's last
        joint, the constants of the joints before it composed). The walk folds them in one
        step (a model of thousands of fixed joints costs one small product per run, not one
        per joint); the last is walked as any joint, so that a link wanted at the run's end
        (the tip) gets its frame there."""
        runs: dict[int, tuple[int, FloatArray, FloatArray]] = {}
        plan = self._plan
        k = 0
        while k < len(self.joints):
            end = k
            while end < len(self.joints) and not self.joints[end].moves:
                end += 1
            if end - k >= 3:
                rot, t = np.eye(3), np.zeros(3)
                for c_rot, c_t, _ in plan[k : end - 1]:
                    t = t + rot @ c_t
                    rot = rot @ c_rot
                runs[k] = (end - 1, rot, t)
            k = max(end, k + 1)
        return runs

    def _walk(
        self, q: FloatArray, stops: Sequence[int], *, every_joint: bool = False
    ) -> tuple[dict[int, Frames], list[tuple[FloatArray, FloatArray]]]:
        """:meth:`_walk_block` over blocks of samples (the block's arrays stay in the CPU's
        cache, which is what makes the walk fast), gathered into (n, ...) arrays."""
        n = q.shape[0]
        out: dict[int, Frames] = {}
        axes: list[tuple[FloatArray, FloatArray]] = []
        for a in range(0, n, _BLOCK):
            b = min(a + _BLOCK, n)
            part, part_axes = self._walk_block(q[a:b], stops, every_joint=every_joint)
            if not out:
                out = {k: Frames(np.empty((n, 3, 3)), np.empty((n, 3))) for k in part}
                axes = [(np.empty((n, 3)), np.empty((n, 3))) for _ in part_axes]
            for k, f in part.items():
                out[k].rotation[a:b] = f.rotation
                out[k].position_mm[a:b] = f.position_mm
            for (ax, org), (pa, po) in zip(axes, part_axes, strict=True):
                ax[a:b] = pa
                org[a:b] = po
        return out, axes

    def _walk_block(
        self, q: FloatArray, stops: Sequence[int], *, every_joint: bool = False
    ) -> tuple[dict[int, Frames], list[tuple[FloatArray, FloatArray]]]:
        """Frames of the links at chain positions ``stops`` (with ``every_joint``: of every
        link), and with ``every_joint`` each joint's axis and origin in the base frame, (n, 3).

        The chain is walked in *working frames*: link frame ``F_k`` times a constant rotation
        ``V_k`` whose z axis is joint k's axis, so that every joint moves about or along its
        working z axis. A joint is then one batched product with a constant (3, 3) rotation and
        (3,) translation (one BLAS call), and a cheap motion: a rotation about z mixes two
        columns by ``cos q, sin q``; a translation along z adds ``q`` times the third column.
        Constants of fixed joints are folded into the next one. The working rotation is held
        as its columns, ``cols[k]`` (3, n), and the position as (3, n): every operation runs on
        contiguous rows.
        """
        n = q.shape[0]
        cols = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, n))  # cols[k] = column k
        pos = np.zeros((3, 1))
        wanted = set(stops)
        out: dict[int, Frames] = {}
        axes: list[tuple[FloatArray, FloatArray]] = []
        pend_r: FloatArray = np.eye(3)
        pend_t: FloatArray = np.zeros(3)
        batched = False

        def link_frame(v: FloatArray) -> Frames:
            # F = W V^T: column j of F is sum_k V[j, k] cols[k]; (n, 3, 3) views of (3, 3, n)
            fcols = cols if v is _EYE else (v @ cols.reshape(3, -1)).reshape(3, 3, n)
            return Frames(fcols.transpose(2, 1, 0), np.broadcast_to(pos, (3, n)).T)

        if 0 in wanted or every_joint:
            out[0] = link_frame(_EYE)
        col = 0
        plan = self._plan
        runs = {} if every_joint else self._fixed_runs
        k = 0
        while k < len(self.joints):
            run = runs.get(k)
            # fixed joints with no link wanted after them: folded at once
            if run is not None and not any(k < w <= run[0] for w in wanted):
                end, r_run, t_run = run
                pend_t = pend_t + pend_r @ t_run
                pend_r = pend_r @ r_run
                k = end
                continue
            j, (c_rot, c_t, v) = self.joints[k], plan[k]
            k += 1
            index = k  # the link after joint k - 1 (0: the base link)
            # fold this joint's constant into the pending one: pend @ [c_rot c_t]
            pend_t = pend_t + pend_r @ c_t
            pend_r = pend_r @ c_rot
            if j.moves or index in wanted or every_joint:
                if batched:
                    flat = cols.reshape(3, -1)
                    pos = pos + (pend_t @ flat).reshape(3, n)
                    cols = (pend_r.T @ flat).reshape(3, 3, n)
                else:
                    r0 = cols[:, :, 0].T  # the constant rotation so far
                    pos = pos + (r0 @ pend_t)[:, None]
                    cols = np.broadcast_to((r0 @ pend_r).T[:, :, None], (3, 3, n))
                pend_r, pend_t = np.eye(3), np.zeros(3)
            if every_joint:
                axes.append((cols[2].T, np.broadcast_to(pos, (3, n)).T))
            if j.moves:
                qj = q[:, col]
                col += 1
                if j.rotary:
                    if not cols.flags.writeable:  # the constant before the first motion
                        cols = cols.copy()
                    # in place: cols is the product just made (views of earlier ones are kept)
                    c = np.cos(qj)
                    s = np.sin(qj)
                    x, y = cols[0], cols[1]
                    sx = x * s
                    x *= c
                    x += y * s
                    y *= c
                    y -= sx
                else:
                    pos = pos + qj * cols[2]
                batched = True
            if index in wanted or every_joint:
                out[index] = link_frame(v)
        return out, axes

    @fill_doc
    def forward(self, q: npt.ArrayLike, link: str | None = None) -> Frames:
        """Forward kinematics: the frame of ``link`` (default: the tip link) at every sample.

        Parameters
        ----------
        %(joint_q)s
        link : str, optional
            A link of the chain (default: :attr:`tip_link`).

        Returns
        -------
        Frames
            ``base_to_link`` at every sample (rotation (n, 3, 3), position (n, 3) mm).

        Raises
        ------
        InvalidInputError
            ``q`` of the wrong shape or not finite, or ``link`` not on the chain.
        """
        return self.forward_links(q, [link or self.tip_link])[0]

    @fill_doc
    def forward_links(self, q: npt.ArrayLike, links: Sequence[str]) -> list[Frames]:
        """:meth:`forward` for several links of the chain in one pass.

        Parameters
        ----------
        %(joint_q)s
        links : sequence of str
            Links of the chain.

        Returns
        -------
        list of Frames
            One per link, in the order asked.
        """
        arr = self._coordinates(q)
        stops = [self._link_index(link) for link in links]
        frames, _ = self._walk(arr, stops)
        return [frames[i] for i in stops]

    def perturbed(
        self,
        offsets: Mapping[str, float] | None = None,
        lengths_mm: Mapping[str, float] | None = None,
    ) -> tuple[KinematicChain, FloatArray]:
        """The chain with its parameters changed, and the coordinate offsets to add to ``q``.

        Parameters
        ----------
        offsets : mapping of str to float, optional
            Joint name to offset of its coordinate (rad or mm).
        lengths_mm : mapping of str to float, optional
            Joint name to change of the length of its origin translation, mm.

        Returns
        -------
        chain : KinematicChain
            The chain with the lengths changed.
        q_offset : (m,) float64
            Add to ``q`` (columns in :attr:`joint_names` order) for the offsets.
        """
        offsets = dict(offsets or {})
        lengths = dict(lengths_mm or {})
        for name in (*offsets, *lengths):
            if name not in {j.name for j in self.joints}:
                raise InvalidInputError(f"joint {name!r} is not on the chain")
        q_offset = np.array([offsets.get(n, 0.0) for n in self.joint_names], dtype=np.float64)
        joints = []
        for j in self.joints:
            dl = lengths.get(j.name, 0.0)
            if dl:
                norm = float(np.linalg.norm(j.origin_mm))
                if norm <= _MIN_LINK_MM:
                    raise InvalidInputError(f"joint {j.name!r} has no link length (origin at 0)")
                j = replace(j, origin_mm=j.origin_mm * (1.0 + dl / norm))
            joints.append(j)
        return KinematicChain(tuple(joints), self.base_link), q_offset

    @fill_doc
    def parameter_jacobian(
        self, q: npt.ArrayLike, link: str | None = None
    ) -> tuple[Frames, FloatArray, FloatArray]:
        """The frame of ``link`` and its first-order sensitivity to :attr:`parameters`.

        A change ``dp`` of the parameters moves the link's origin by ``J_pos @ dp`` and turns
        its frame by the small rotation vector ``J_rot @ dp`` (in the base frame): an axis
        ``u`` of the link turns by ``(J_rot @ dp) x u``. Joints beyond ``link`` do not move it.

        Parameters
        ----------
        %(joint_q)s
        link : str, optional
            A link of the chain (default: the tip link).

        Returns
        -------
        frames : Frames
            The link's frame at every sample.
        j_pos : (n, 3, p) float64
            d(origin)/d(parameter), mm per parameter unit.
        j_rot : (n, 3, p) float64
            d(rotation vector)/d(parameter), rad per parameter unit.
        """
        arr = self._coordinates(q)
        stop = self._link_index(link or self.tip_link)
        frames, joint_axes = self._walk(arr, [stop], every_joint=True)
        target = frames[stop]
        params = self.parameters
        n = arr.shape[0]
        j_pos = np.zeros((n, 3, len(params)))
        j_rot = np.zeros((n, 3, len(params)))
        index = {j.name: i for i, j in enumerate(self.joints)}
        for col, par in enumerate(params):
            i = index[par.joint]
            if i >= stop:  # joint i moves link i + 1 onwards
                continue
            joint = self.joints[i]
            if par.kind == "offset":
                axis_w, origin_w = joint_axes[i]  # (n, 3) in the base frame
                if joint.rotary:
                    j_rot[:, :, col] = axis_w
                    j_pos[:, :, col] = np.cross(axis_w, target.position_mm - origin_w)
                else:
                    j_pos[:, :, col] = axis_w
            else:
                # the origin translation is in the parent link's frame (link i of the chain)
                direction = joint.origin_mm / float(np.linalg.norm(joint.origin_mm))
                j_pos[:, :, col] = frames[i].rotation @ direction
        return target, j_pos, j_rot
