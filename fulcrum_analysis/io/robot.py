"""Robot models: the serial chain of a URDF between two links.

The URDF is parsed by ``yourdfpy`` (a maintained parser of the full URDF format); this module
turns the joints on the path from the base link to the probe link into a
:class:`~fulcrum_analysis.core.kinematics.KinematicChain` in millimetres. Meshes are never loaded:
only the kinematics matter here.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from xml.etree import ElementTree

import numpy as np

from fulcrum_analysis.core.kinematics import JOINT_KINDS, ChainJoint, KinematicChain
from fulcrum_analysis.errors import InvalidInputError, MissingFileError, RobotModelError

__all__ = ["load_chain"]

_MM_PER_M = 1000.0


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
    if not os.path.isfile(spath):
        raise MissingFileError("no such robot model (URDF) file", path=spath)
    import yourdfpy

    try:
        # yourdfpy falls back on a recovering XML parser: a truncated file would load as a
        # smaller robot, so the file must first be well-formed XML
        ElementTree.parse(spath)
        with _quiet_parser():
            urdf = yourdfpy.URDF.load(spath, build_scene_graph=False, load_meshes=False)
    except Exception as err:  # lxml, KeyError, AttributeError...: any failure is "does not parse"
        if isinstance(err, KeyError):
            detail = f"a required attribute {err.args[0]!r} is missing"
        else:
            detail = " ".join(str(err).split()) or type(err).__name__
        raise RobotModelError(f"not a URDF robot model that parses ({detail})", path=spath) from err
    robot = urdf.robot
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
