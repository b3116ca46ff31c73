"""Robot models: the serial chain of a URDF between two links.

The URDF is parsed by ``yourdfpy`` (a maintained parser of the full URDF format); this module
turns the joints on the path from the base link to the probe link into a
:class:`~fulcrum_analysis.core.kinematics.KinematicChain` in millimetres. Meshes are never loaded:
only the kinematics matter here.
"""

from __future__ import annotations

import functools
import io
import logging
import os
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.kinematics import (
    JOINT_KINDS,
    ChainJoint,
    KinematicChain,
    KinematicParameter,
)
from fulcrum_analysis.errors import InvalidInputError, MissingFileError, RobotModelError
from fulcrum_analysis.io._format import JOINTS_TOPIC

__all__ = [
    "JOINTS_TOPIC",
    "KINEMATIC_SD_KEYS",
    "JointLog",
    "RobotModel",
    "RobotSpec",
    "free_wrist_urdf",
    "load_chain",
    "load_robot",
    "read_encoder_noise_sd",
    "read_kinematic_sd",
    "rotation_to_quaternion",
]

_MM_PER_M = 1000.0


def free_wrist_urdf() -> Path:
    """The example robot ``free-wrist.urdf`` (data_schema/robots/): in an installed wheel it
    is packaged as ``fulcrum_analysis/_data/free-wrist.urdf``, in a source tree it is read from
    ``data_schema/robots/``."""
    from fulcrum_analysis._resources import data_file

    return data_file("free-wrist.urdf")


def _yourdfpy(path: str) -> Any:
    """The URDF parser, an optional dependency (the ``robot`` extra): its dependency on
    ``trimesh[easy]`` would double the base install for the few who load joint logs."""
    try:
        import yourdfpy
    except ImportError as err:
        raise RobotModelError(
            "reading a robot model needs the optional URDF parser yourdfpy: "
            "python -m pip install 'fulcrum-analysis[robot]'",
            path=path,
        ) from err
    return yourdfpy


@contextmanager
def _quiet_parser() -> Iterator[None]:
    # yourdfpy logs its parse errors (and retries) before raising; the error we raise says it
    logger = logging.getLogger("yourdfpy")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(level)


def _names(names: list[str]) -> str:
    return ", ".join(repr(n) for n in names[:5]) + (", ..." if len(names) > 5 else "")


def _check_tree(robot: Any, path: str) -> None:
    """Refuse a model that is not a tree of links: a link or joint named twice, a joint
    between links the model does not define, a link with two parent joints, a loop anywhere
    (a later joint would silently win over an earlier one, another chain than the drawn one)."""
    for what, names in (("link", [lk.name for lk in robot.links]),
                        ("joint", [j.name for j in robot.joints])):  # fmt: skip
        twice = sorted(n for n, k in Counter(names).items() if k > 1)
        if twice:
            raise RobotModelError(
                f"{what} {_names(twice)} defined more than once: a model names each {what} once",
                path=path,
            )
    links = {lk.name for lk in robot.links}
    parent_of: dict[str, str] = {}
    for j in robot.joints:
        for end in ("parent", "child"):
            if getattr(j, end) not in links:
                raise RobotModelError(
                    f"joint {j.name!r} has {end} link {getattr(j, end)!r}, which the model does "
                    "not define",
                    path=path,
                )
        if j.child in parent_of:
            raise RobotModelError(
                f"link {j.child!r} is the child of two joints ({parent_of[j.child]!r} and "
                f"{j.name!r}): a model is a tree, each link has one parent joint",
                path=path,
            )
        parent_of[j.child] = j.name
    children: dict[str, list[str]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j.child)
    reached = [lk for lk in links if lk not in parent_of]  # the roots, then all below them
    seen = set(reached)
    while reached:
        for child in children.get(reached.pop(), []):
            if child not in seen:
                seen.add(child)
                reached.append(child)
    loop = sorted(links - seen)
    if loop:
        raise RobotModelError(
            f"the joints form a loop, not a tree (links {_names(loop)} are on or below it)",
            path=path,
        )


def load_chain(path: str | os.PathLike[str], base_link: str, tip_link: str) -> KinematicChain:
    """The chain of joints of a URDF from ``base_link`` to ``tip_link``.

    Parameters
    ----------
    path : path-like
        The URDF file.
    base_link : str
        The link whose frame poses are expressed in (the session's ``robot_base``).
    tip_link : str
        The probe link, a descendant of ``base_link``.

    Returns
    -------
    KinematicChain
        Joint origins converted from metres to millimetres; prismatic coordinates are then mm.

    Raises
    ------
    MissingFileError
        No such file.
    RobotModelError
        The file does not parse as URDF; a link is not in the model; ``tip_link`` does not
        descend from ``base_link``; a joint of the chain is ``mimic``, ``floating`` or
        ``planar``.
    """
    spath = os.fspath(path)
    return _chain_of(_parse(spath), spath, base_link, tip_link)


def _parse(spath: str) -> Any:
    """The robot of a URDF file, parsed once by yourdfpy and checked to be a tree (a model of
    20,000 joints costs a parse of some 60 us a joint: it is parsed once per load); the file is
    read once, its bytes checked as XML, then parsed."""
    if not os.path.isfile(spath):
        raise MissingFileError("no such robot model (URDF) file", path=spath)
    yourdfpy = _yourdfpy(spath)
    with open(spath, "rb") as fh:
        data = fh.read()
    try:
        # yourdfpy falls back on a recovering XML parser: a truncated file would load as a
        # smaller robot, so the file must first be well-formed XML
        ElementTree.fromstring(data)
        with _quiet_parser():
            urdf = yourdfpy.URDF.load(
                io.BytesIO(data), mesh_dir=os.path.dirname(spath), build_scene_graph=False,
                load_meshes=False,
            )  # fmt: skip
    except Exception as err:  # lxml, KeyError, AttributeError...: any failure is "does not parse"
        if isinstance(err, KeyError):
            detail = f"a required attribute {err.args[0]!r} is missing"
        else:
            detail = " ".join(str(err).split()) or type(err).__name__
        raise RobotModelError(f"not a URDF robot model that parses ({detail})", path=spath) from err
    _check_tree(urdf.robot, spath)
    return urdf.robot


def _chain_of(robot: Any, spath: str, base_link: str, tip_link: str) -> KinematicChain:
    """:func:`load_chain` of a parsed robot."""
    links = {link.name for link in robot.links}
    for role, name in (("base", base_link), ("probe", tip_link)):
        if name not in links:
            raise RobotModelError(
                f"no link {name!r} (the {role} link) in robot {robot.name!r}; links: "
                f"{', '.join(sorted(links))}",
                path=spath,
            )
    by_child = {j.child: j for j in robot.joints}
    path_joints = []
    link = tip_link
    while link != base_link:
        joint = by_child.get(link)
        if joint is None:
            raise RobotModelError(
                f"no chain from link {base_link!r} to link {tip_link!r}: {tip_link!r} does not "
                f"descend from {base_link!r} (its root is {link!r})",
                path=spath,
            )
        path_joints.append(joint)
        link = joint.parent
        if len(path_joints) > len(robot.joints):
            raise RobotModelError("the joints form a loop, not a tree", path=spath)
    chain = []
    for joint in reversed(path_joints):
        if joint.mimic is not None:
            raise RobotModelError(
                f"joint {joint.name!r} mimics joint {joint.mimic.joint!r}: mimic joints are not "
                "supported; give the joint its own coordinate in the model and the log",
                path=spath,
            )
        if joint.type not in JOINT_KINDS:
            raise RobotModelError(
                f"joint {joint.name!r} has type {joint.type!r}; the chain from {base_link!r} to "
                f"{tip_link!r} may hold {', '.join(JOINT_KINDS)} joints",
                path=spath,
            )
        origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
        axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None else joint.axis
        if np.shape(axis) != (3,):
            raise RobotModelError(
                f"joint {joint.name!r}: its axis has {np.size(axis)} numbers, expected three "
                '(<axis xyz="x y z"/>)',
                path=spath,
            )
        try:
            chain.append(
                ChainJoint(
                    name=joint.name,
                    kind=joint.type,
                    parent=joint.parent,
                    child=joint.child,
                    origin_mm=origin[:3, 3] * _MM_PER_M,
                    origin_rotation=origin[:3, :3],
                    axis=axis,
                )
            )
        except InvalidInputError as err:
            raise RobotModelError(err.message, path=spath) from err
    return KinematicChain(tuple(chain), base_link)


# -- joint logs ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class JointLog:
    """A joint log to write (:func:`fulcrum_analysis.io.write_session`, ``joints=``).

    Attributes
    ----------
    names : tuple of str
        Joint names, one per column.
    positions : (n, k) float64
        Positions as ROS logs them: rad for rotary joints, m for prismatic ones.
    """

    names: tuple[str, ...]
    positions: np.ndarray


@dataclass(frozen=True)
class RobotSpec:
    """How to get W, u and T from a joint log: the robot model and its links.

    Attributes
    ----------
    urdf : str
        The URDF file.
    base_link : str
        The link of the session's base frame.
    probe_link : str
        The probe link: its origin is the tip, one of its axes (``--probe-axis``, default +z)
        the probe axis u.
    wrist_link : str or None
        The link whose origin is the wrist centre W (default: the centre of the chain's
        spherical wrist, see :meth:`KinematicChain.spherical_wrist_link`).
    joints_topic : str
        The ``sensor_msgs/msg/JointState`` topic.
    """

    urdf: str
    base_link: str
    probe_link: str
    wrist_link: str | None = None
    joints_topic: str = JOINTS_TOPIC

    def to_json_dict(self) -> dict[str, str | None]:
        """The spec, for the ``analyze --json`` document."""
        return {
            "urdf": self.urdf,
            "base_link": self.base_link,
            "probe_link": self.probe_link,
            "wrist_link": self.wrist_link,
            "joints_topic": self.joints_topic,
        }


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A loaded robot model: the chain from the base to the probe link, and the wrist link.

    Attributes
    ----------
    spec : RobotSpec
        What was asked for.
    chain : KinematicChain
        From ``spec.base_link`` to ``spec.probe_link``, mm.
    wrist_link : str
        The link whose origin is W.
    all_joints : frozenset of str
        Every joint of the URDF (a log may carry joints off the chain, not unknown ones).
    """

    spec: RobotSpec
    chain: KinematicChain
    wrist_link: str
    all_joints: frozenset[str]

    @property
    def name(self) -> str:
        """The URDF's file name, for messages."""
        return os.path.basename(self.spec.urdf)

    def coordinates(
        self, names: Sequence[str], positions: np.ndarray, path: str, topic: str
    ) -> np.ndarray:
        """The chain's coordinates from a joint log's columns (rad, and mm for prismatic).

        Parameters
        ----------
        names : sequence of str
            The log's joint names, one per column of ``positions``.
        positions : (n, k) float64
            Joint positions as logged (rad, m).
        path, topic : str
            The log file and topic, named in errors.

        Returns
        -------
        (n, m) float64
            Columns in ``chain.joint_names`` order.

        Raises
        ------
        RobotModelError
            A logged joint the URDF lacks, a chain joint the log lacks, a joint logged twice,
            a non-finite position of a chain joint.
        """
        for name in names:
            if name not in self.all_joints:
                raise RobotModelError(
                    f"topic {topic}: joint {name!r} is not in the robot model {self.name} "
                    f"(its joints: {', '.join(sorted(self.all_joints))})",
                    path=path,
                )
        seen: dict[str, int] = {}
        for i, name in enumerate(names):
            if name in seen:
                raise RobotModelError(
                    f"topic {topic}: joint {name!r} is logged twice (columns {seen[name]} and {i})",
                    path=path,
                )
            seen[name] = i
        kinds = {j.name: j.kind for j in self.chain.joints}
        q = np.empty((positions.shape[0], len(self.chain.joint_names)))
        for col, name in enumerate(self.chain.joint_names):
            if name not in seen:
                raise RobotModelError(
                    f"topic {topic}: no position for joint {name!r} of the chain from "
                    f"{self.spec.base_link!r} to {self.spec.probe_link!r} ({self.name}); "
                    f"joints logged: {', '.join(names) or 'none'}",
                    path=path,
                )
            values = positions[:, seen[name]]
            bad = ~np.isfinite(values)
            if bad.any():
                raise RobotModelError(
                    f"topic {topic}: joint {name!r} is not finite (NaN or Inf) at message "
                    f"{int(np.flatnonzero(bad)[0])} ({int(bad.sum())} of {values.size} messages)",
                    path=path,
                )
            q[:, col] = values * _MM_PER_M if kinds[name] == "prismatic" else values
        return q

    @fill_doc
    def poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """W, the probe frame and its origin by forward kinematics.

        Parameters
        ----------
        %(joint_q)s

        Returns
        -------
        wrist_mm : (n, 3) float64
            Origin of the wrist link, mm.
        probe_rotation : (n, 3, 3) float64
            Rotation of the probe link.
        probe_mm : (n, 3) float64
            Origin of the probe link, mm.
        """
        wrist, probe = self.chain.forward_links(q, [self.wrist_link, self.chain.tip_link])
        return wrist.position_mm, probe.rotation, probe.position_mm


@functools.lru_cache(maxsize=8)
def _load_model(spec: RobotSpec, mtime_ns: int) -> RobotModel:
    robot = _parse(spec.urdf)
    chain = _chain_of(robot, spec.urdf, spec.base_link, spec.probe_link)
    wrist = spec.wrist_link
    if wrist is None:
        wrist = chain.spherical_wrist_link()
        if wrist is None:
            raise RobotModelError(
                f"the chain from {spec.base_link!r} to {spec.probe_link!r} has no spherical "
                "wrist (three rotary joints whose axes meet) to take W from: name the wrist "
                "link with --wrist-link",
                path=spec.urdf,
            )
    elif wrist not in chain.links:
        raise RobotModelError(
            f"wrist link {wrist!r} is not on the chain from {spec.base_link!r} to "
            f"{spec.probe_link!r} (links: {', '.join(chain.links)})",
            path=spec.urdf,
        )
    return RobotModel(spec, chain, wrist, frozenset(j.name for j in robot.joints))


def load_robot(spec: RobotSpec) -> RobotModel:
    """Load (once per file version) the robot model a :class:`RobotSpec` names.

    Raises
    ------
    MissingFileError, RobotModelError
        As :func:`load_chain`; also a wrist link not on the chain, or none to be found.
    """
    if not os.path.isfile(spec.urdf):
        raise MissingFileError("no such robot model (URDF) file", path=spec.urdf)
    return _load_model(spec, os.stat(spec.urdf).st_mtime_ns)


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions ``x y z w`` of rotation matrices (Shepperd's method, vectorised).

    Parameters
    ----------
    rotation : (n, 3, 3) float64
        Rotation matrices.

    Returns
    -------
    (n, 4) float64
    """
    r = rotation
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    diag = np.stack([r[:, 0, 0], r[:, 1, 1], r[:, 2, 2], trace], axis=1)
    pick = np.argmax(diag, axis=1)  # the largest of 4 w^2, 4 x^2, ... for a stable division
    q = np.empty((r.shape[0], 4))
    for k in range(4):
        m = pick == k
        if not m.any():
            continue
        s = r[m]
        if k == 3:
            w = np.sqrt(1.0 + trace[m]) * 2.0
            q[m] = np.stack(
                [(s[:, 2, 1] - s[:, 1, 2]) / w, (s[:, 0, 2] - s[:, 2, 0]) / w,
                 (s[:, 1, 0] - s[:, 0, 1]) / w, 0.25 * w], axis=1)  # fmt: skip
            continue
        i, j, h = k, (k + 1) % 3, (k + 2) % 3
        f = np.sqrt(1.0 + s[:, i, i] - s[:, j, j] - s[:, h, h]) * 2.0
        out = np.empty((s.shape[0], 4))
        out[:, i] = 0.25 * f
        out[:, j] = (s[:, j, i] + s[:, i, j]) / f
        out[:, h] = (s[:, h, i] + s[:, i, h]) / f
        out[:, 3] = (s[:, h, j] - s[:, j, h]) / f
        q[m] = out
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# -- the kinematic sd file (--kinematic-sd) ----------------------------------------------------

#: Keys of a ``--kinematic-sd`` file and the parameters each applies to.
KINEMATIC_SD_KEYS = {
    "encoder_offset_sd_deg": "the zero of every rotary joint's encoder, deg",
    "prismatic_offset_sd_mm": "the zero of every prismatic joint's encoder, mm",
    "link_length_sd_mm": "the length of every link (joint origin with a translation), mm",
    "encoder_noise_sd_deg": "per-sample noise of every rotary joint's reading, deg",
    "prismatic_noise_sd_mm": "per-sample noise of every prismatic joint's reading, mm",
}
#: The keys of per-sample noise (independent from sample to sample), apart from the constants.
_NOISE_KEYS = ("encoder_noise_sd_deg", "prismatic_noise_sd_mm")


def read_kinematic_sd(path: str | os.PathLike[str], chain: KinematicChain) -> np.ndarray:
    """The standard deviations of a chain's constant kinematic parameters, from a YAML or JSON
    file (its noise keys are :func:`read_encoder_noise_sd`'s).

    The file is a mapping with any of the keys of :data:`KINEMATIC_SD_KEYS`; each value is a
    number (every joint of that kind) or a mapping of joint name to number (those joints;
    ``"*"`` for the others)::

        encoder_offset_sd_deg: 0.1
        link_length_sd_mm: {"*": 0.2, probe_shaft: 0.5}
        encoder_noise_sd_deg: 0.1

    Parameters
    ----------
    path : path-like
        The file (JSON is YAML too).
    chain : KinematicChain
        The chain whose :attr:`~KinematicChain.parameters` the result follows.

    Returns
    -------
    (p,) float64
        sd per parameter, rad for rotary offsets, mm otherwise (0 where the file says nothing).

    Raises
    ------
    MissingFileError
        No such file.
    InvalidInputError
        Not YAML/JSON, an unknown key, a joint not on the chain (or of the wrong kind), a
        negative or non-numeric sd.
    """
    return _read_sd(path, chain, noise=False)


def read_encoder_noise_sd(path: str | os.PathLike[str], chain: KinematicChain) -> np.ndarray:
    """The per-sample encoder noise of a ``--kinematic-sd`` file (``encoder_noise_sd_deg``,
    ``prismatic_noise_sd_mm``): (p,) over ``chain.parameters``, the sd of each reading of the
    joint of each offset parameter (rad, mm), 0 for lengths and where the file says nothing.
    Raises as :func:`read_kinematic_sd`."""
    return _read_sd(path, chain, noise=True)


def _read_sd(path: str | os.PathLike[str], chain: KinematicChain, *, noise: bool) -> np.ndarray:
    import yaml

    spath = os.fspath(path)
    if not os.path.isfile(spath):
        raise MissingFileError("no such kinematic sd file", path=spath)
    try:
        with open(spath, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        detail = " ".join(str(err).split())
        raise InvalidInputError(f"not a YAML or JSON file ({detail})", path=spath) from err
    if not isinstance(doc, dict):
        raise InvalidInputError(
            f"expected a mapping with keys {', '.join(KINEMATIC_SD_KEYS)}", path=spath
        )
    for key in doc:
        if key not in KINEMATIC_SD_KEYS:
            raise InvalidInputError(
                f"unknown key {key!r}; expected {', '.join(KINEMATIC_SD_KEYS)}", path=spath
            )

    def applies(key: str, par: KinematicParameter, rotary: bool) -> bool:
        if key == "link_length_sd_mm":
            return par.kind == "length"
        return par.kind == "offset" and rotary == key.startswith("encoder_")

    rotary = {j.name: j.rotary for j in chain.joints}
    sd = np.zeros(len(chain.parameters))
    for key, value in doc.items():
        targets = [
            (i, p) for i, p in enumerate(chain.parameters) if applies(key, p, rotary[p.joint])
        ]
        names = {p.joint for _, p in targets}
        table: dict[str, float] = {}
        for joint, number in (value if isinstance(value, dict) else {"*": value}).items():
            if joint != "*" and joint not in names:
                raise InvalidInputError(
                    f"{key}: joint {joint!r} is not one it applies to on the chain "
                    f"({', '.join(sorted(names)) or 'none'})",
                    path=spath,
                )
            if isinstance(number, bool) or not isinstance(number, int | float):
                raise InvalidInputError(f"{key}: {number!r} is not a number", path=spath)
            if not (np.isfinite(number) and number >= 0):
                raise InvalidInputError(f"{key}: sd {number!r} must be >= 0", path=spath)
            table[str(joint)] = float(number)
        if (key in _NOISE_KEYS) != noise:  # checked above, kept by the other reader
            continue
        for i, par in targets:
            value_i = table.get(par.joint, table.get("*", 0.0))
            sd[i] = np.radians(value_i) if key.endswith("_deg") else value_i
    return sd
