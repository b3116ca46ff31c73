"""The published robot models vendored in tests/data/robots/ (example-robot-data 6.0.0), and a
joint-space pivoting motion of the Panda arm (its tool axis through a planted point)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from fulcrum_analysis.core.kinematics import KinematicChain

ROBOTS_DIR = Path(__file__).resolve().parent / "data" / "robots"

#: name -> (URDF file, base link, tip link) of each vendored arm's chain.
PUBLISHED = {
    "ur5": (ROBOTS_DIR / "ur5_robot.urdf", "base_link", "tool0"),
    "panda": (ROBOTS_DIR / "panda.urdf", "panda_link0", "panda_hand_tcp"),
    "kinova": (ROBOTS_DIR / "kinova.urdf", "j2s6s200_link_base", "j2s6s200_end_effector"),
}


def joint_limits(urdf: Path, names: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    """The URDF's limits of the named joints, read from the XML (a continuous joint: +-pi).

    Only the robot's own ``<joint>`` elements (a ``<transmission>`` names joints too)."""
    joints = {j.get("name"): j for j in ET.parse(urdf).getroot().findall("joint")}
    out = {}
    for name in names:
        limit = joints[name].find("limit")
        if joints[name].get("type") == "continuous" or limit is None:
            out[name] = (-np.pi, np.pi)
        else:
            out[name] = (float(limit.get("lower")), float(limit.get("upper")))
    return out


#: The Panda's ready pose (rad): the hand pointing down in front of the base.
PANDA_READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])


def panda_pivot(
    chain: KinematicChain, pivot_mm: np.ndarray, n: int = 500
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 7) joint angles whose tool axis (panda_hand_tcp's +z) passes through ``pivot_mm``,
    the tool swept up to ~0.3 rad about it and slid 40 to 80 mm beyond it, by damped least
    squares on the toolkit's forward kinematics; and the (n, 3) unit axes asked for.

    The caller checks the solution with an independent forward kinematics."""
    t = np.linspace(0.0, 2.0 * np.pi, n)
    d = np.column_stack([0.25 * np.sin(t), 0.2 * np.sin(2.0 * t + 0.5), -np.ones(n)])
    d /= np.linalg.norm(d, axis=1)[:, None]
    depth = 60.0 + 20.0 * np.sin(3.0 * t)
    target = pivot_mm + depth[:, None] * d
    q = np.tile(PANDA_READY, (n, 1))

    def residual(q: np.ndarray) -> np.ndarray:
        frame = chain.forward(q)
        z = frame.rotation[:, :, 2]
        return np.concatenate([frame.position_mm - target, 100.0 * (z - d)], axis=1)

    h = 1e-6
    for _ in range(100):
        r = residual(q)
        if np.abs(r).max() < 1e-11:
            break
        jac = np.empty((n, 6, q.shape[1]))
        for k in range(q.shape[1]):
            step = np.zeros(q.shape[1])
            step[k] = h
            jac[:, :, k] = (residual(q + step) - residual(q - step)) / (2.0 * h)
        lam2 = 1e-6
        jjt = jac @ jac.transpose(0, 2, 1) + lam2 * np.eye(6)
        q = q - (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, r[:, :, None]))[:, :, 0]
    return q, d
