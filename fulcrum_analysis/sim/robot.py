"""The example free-wrist robot's inverse kinematics: a session's W, u, T as a joint log.

``simulate cohort --log joints`` writes each synthetic session as the ``sensor_msgs/msg/
JointState`` stream of ``data_schema/robots/free-wrist.urdf`` (described in
``data_schema/robots/README.md``). The joint coordinates are solved in closed form from the
simulated W, u and T; the geometry (column position, link offsets, probe length) is read from the
URDF itself, whose structure is checked, so the model and the solver cannot drift apart.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.kinematics import KinematicChain
from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.io.robot import JointLog, free_wrist_urdf, load_chain
from fulcrum_analysis.session import Session

__all__ = ["FREE_WRIST_BASE", "FREE_WRIST_PROBE", "FreeWrist", "free_wrist", "joint_log"]

#: Base and probe links of free-wrist.urdf (``--base-link``, ``--probe-link``).
FREE_WRIST_BASE = "robot_base"
FREE_WRIST_PROBE = "probe_tip"
_STRUCTURE = (
    ("column_mount", "fixed", None),
    ("column_yaw", "revolute", (0, 0, 1)),
    ("lift", "prismatic", (0, 0, 1)),
    ("reach", "prismatic", (0, 1, 0)),
    ("wrist_mount", "fixed", None),
    ("wrist_yaw", "revolute", (0, 0, 1)),
    ("wrist_pitch", "revolute", (1, 0, 0)),
    ("wrist_roll", "continuous", (0, 0, 1)),
    ("probe_slide", "prismatic", (0, 0, 1)),
    ("probe_shaft", "fixed", None),
)


@dataclass(frozen=True, eq=False)
class FreeWrist:
    """The free-wrist chain and the numbers its inverse kinematics needs (mm).

    Attributes
    ----------
    chain : KinematicChain
        ``robot_base`` to ``probe_tip``.
    column_mm : (3,) float64
        The column's foot in ``robot_base``.
    radius_mm : float
        Distance from the column axis to W at zero reach.
    height_mm : float
        Height of W above the column's foot at zero lift.
    probe_mm : float
        Length of the probe from W to the tip at zero slide.
    """

    chain: KinematicChain
    column_mm: npt.NDArray[np.float64]
    radius_mm: float
    height_mm: float
    probe_mm: float

    @fill_doc
    def solve(
        self,
        wrist_mm: npt.NDArray[np.float64],
        axis: npt.NDArray[np.float64],
        tip_mm: npt.NDArray[np.float64],
    ) -> npt.NDArray[np.float64]:
        """Joint coordinates that put the wrist centre at W, the probe along u, its tip at T.

        Parameters
        ----------
        wrist_mm : (n, 3) float64
            W, mm.
        %(unit_axis)s
        tip_mm : (n, 3) float64
            T, mm.

        Returns
        -------
        (n, 7) float64
            ``chain.joint_names`` order: rad for the rotary joints, mm for the prismatic ones;
            ``wrist_roll`` is 0 (it does not move W, u or T).
        """
        rel = wrist_mm - self.column_mm
        yaw = np.arctan2(-rel[:, 0], rel[:, 1])
        reach = np.hypot(rel[:, 0], rel[:, 1]) - self.radius_mm
        lift = rel[:, 2] - self.height_mm
        phi = np.arctan2(-axis[:, 0], axis[:, 1])
        pitch = np.arcsin(np.clip(axis[:, 2], -1.0, 1.0))
        slide = np.linalg.norm(tip_mm - wrist_mm, axis=1) - self.probe_mm
        zero = np.zeros_like(yaw)
        return np.column_stack([yaw, lift, reach, phi - yaw, pitch, zero, slide])


@functools.cache
def free_wrist() -> FreeWrist:
    """The example robot, loaded from ``free-wrist.urdf`` and checked against the solver's
    assumptions.

    Raises
    ------
    SimulationError
        The URDF's joints are not those the closed-form solution is written for.
    """
    path = free_wrist_urdf()
    chain = load_chain(path, FREE_WRIST_BASE, FREE_WRIST_PROBE)
    got = [(j.name, j.kind) for j in chain.joints]
    if got != [(name, kind) for name, kind, _ in _STRUCTURE] or any(
        axis is not None and not np.allclose(j.axis, axis)
        for j, (_, _, axis) in zip(chain.joints, _STRUCTURE, strict=True)
    ):
        raise SimulationError(f"{path}: not the free-wrist chain the inverse kinematics solves")
    joints = {j.name: j for j in chain.joints}
    # the offsets along the arm, up the column and down the probe, the rotations of the
    # positioning links being identity (checked)
    for name in ("column_mount", "lift", "reach", "wrist_mount", "probe_slide", "probe_shaft"):
        if not np.allclose(joints[name].origin_rotation, np.eye(3)):
            raise SimulationError(f"{path}: joint {name!r} must not turn its child link")
    reach, lift, mount = joints["reach"], joints["lift"], joints["wrist_mount"]
    if abs(reach.origin_mm[0]) + abs(lift.origin_mm[0]) + abs(lift.origin_mm[1]) > 0:
        raise SimulationError(f"{path}: the arm must stay in the column's y-z plane")
    return FreeWrist(
        chain=chain,
        column_mm=joints["column_mount"].origin_mm,
        radius_mm=float(reach.origin_mm[1] + mount.origin_mm[1]),
        height_mm=float(lift.origin_mm[2] + reach.origin_mm[2] + mount.origin_mm[2]),
        probe_mm=float(joints["probe_shaft"].origin_mm[2]),
    )


def joint_log(session: Session) -> JointLog:
    """A session's pose as the free-wrist robot's joint log (rad, m).

    Parameters
    ----------
    session : Session
        W, u and T (mm) of every sample.

    Returns
    -------
    JointLog
        The chain's joints, positions as ROS logs them.
    """
    robot = free_wrist()
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    kinds = {j.name: j.kind for j in robot.chain.joints}
    names = robot.chain.joint_names
    scale = np.array([1e-3 if kinds[n] == "prismatic" else 1.0 for n in names])
    return JointLog(names, q * scale)
