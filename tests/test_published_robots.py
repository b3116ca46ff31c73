"""Published robot models (UR5, Franka Panda, Kinova Jaco from example-robot-data 6.0.0, vendored
in tests/data/robots/): the toolkit's forward kinematics against pytransform3d's, and a Panda
joint log written by rosbags whose tool pivots about a planted point (issue 20)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pytransform3d.urdf import UrdfTransformManager
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io.robot import load_chain
from tests._bags import TS, _header, _ser, write_bag
from tests._published_robots import PUBLISHED, joint_limits, panda_pivot
from tests._robots import random_q

#: The joints of each chain, as the URDF names them from base to tip.
CHAIN_JOINTS = {
    "ur5": ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
            "wrist_2_joint", "wrist_3_joint"),
    "panda": tuple(f"panda_joint{i}" for i in range(1, 8)),
    "kinova": tuple(f"j2s6s200_joint_{i}" for i in range(1, 7)),
}  # fmt: skip

#: The point the Panda's tool axis pivots about in the joint log (panda_link0, mm).
PANDA_PIVOT_MM = np.array([463.0, 0.0, 463.0])


def _reference(urdf: Path, names: tuple[str, ...], q: np.ndarray, base: str,
               links: list[str]) -> np.ndarray:  # fmt: skip
    """(len(links), n, 4, 4) base_to_link by pytransform3d, one sample at a time (mm)."""
    tm = UrdfTransformManager()
    tm.load_urdf(urdf.read_text())
    out = np.empty((len(links), q.shape[0], 4, 4))
    for i, row in enumerate(q):
        for name, value in zip(names, row, strict=True):
            tm.set_joint(name, value)
        for k, link in enumerate(links):
            out[k, i] = tm.get_transform(link, base)
    out[..., :3, 3] *= 1000.0
    return out


@pytest.mark.slow
@pytest.mark.parametrize("robot", sorted(PUBLISHED))
def test_forward_kinematics_of_published_arms_matches_pytransform3d(robot: str) -> None:
    urdf, base, tip = PUBLISHED[robot]
    chain = load_chain(urdf, base, tip)
    assert chain.joint_names == CHAIN_JOINTS[robot]
    assert {j.kind for j in chain.joints} <= {"revolute", "continuous", "fixed"}
    q = random_q(joint_limits(urdf, chain.joint_names), 100, seed=20)
    ref = _reference(urdf, chain.joint_names, q, base, [tip])[0]
    got = chain.forward(q).matrices()
    assert np.abs(got[:, :3, 3] - ref[:, :3, 3]).max() < 1e-9  # mm
    assert np.abs(got[:, :3, :3] - ref[:, :3, :3]).max() < 1e-12
    # every link of the chain, in one pass
    frames = chain.forward_links(q[:10], chain.links)
    refs = _reference(urdf, chain.joint_names, q[:10], base, list(chain.links))
    for link, frame, ref_link in zip(chain.links, frames, refs, strict=True):
        assert np.abs(frame.position_mm - ref_link[:, :3, 3]).max() < 1e-9, link
        assert np.abs(frame.rotation - ref_link[:, :3, :3]).max() < 1e-12, link


def _least_squares_point(points: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """The point nearest all lines (p_i, u_i): solve sum(I - u u^T) x = sum(I - u u^T) p."""
    proj = np.eye(3) - axes[:, :, None] * axes[:, None, :]
    return np.linalg.solve(proj.sum(axis=0), (proj @ points[:, :, None]).sum(axis=0)[:, 0])


def _joint_log_bag(path: Path, kind: str, names: tuple[str, ...], q: np.ndarray) -> Path:
    """sensor_msgs/msg/JointState messages at 50 Hz, serialised and written by rosbags."""
    js = TS.types["sensor_msgs/msg/JointState"]
    empty = np.zeros(0)
    stamps = 1_700_000_000 * 10**9 + np.arange(q.shape[0], dtype=np.int64) * 20_000_000
    msgs = [
        (ns, _ser(js(header=_header(ns, "panda_link0"), name=list(names), position=row,
                     velocity=empty, effort=empty), "cdr"))
        for ns, row in zip(stamps.tolist(), np.asarray(q, dtype=np.float64), strict=True)
    ]  # fmt: skip
    return write_bag(path, kind, [("/joint_states", "sensor_msgs/msg/JointState", msgs)])


@pytest.fixture(scope="module")
def panda_log() -> tuple[np.ndarray, np.ndarray]:
    """The Panda's pivoting joint angles, and the least-squares point of its tool axes computed
    independently: W (panda_link8's origin) and u (+z of panda_hand_tcp) by pytransform3d."""
    urdf, base, tip = PUBLISHED["panda"]
    chain = load_chain(urdf, base, tip)
    q, d = panda_pivot(chain, PANDA_PIVOT_MM, n=200)
    wrist, tcp = _reference(urdf, chain.joint_names, q, base, ["panda_link8", tip])
    axes = tcp[:, :3, 2]
    np.testing.assert_allclose(axes, d, rtol=0, atol=1e-12)
    independent = _least_squares_point(wrist[:, :3, 3], axes)
    np.testing.assert_allclose(independent, PANDA_PIVOT_MM, rtol=0, atol=1e-6)
    return q, independent


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_panda_joint_log_pivoting_about_a_point_gives_that_fulcrum(
    tmp_path: Path, kind: str, panda_log: tuple[np.ndarray, np.ndarray]
) -> None:
    """A Panda joint log (no events: a lab recording) analysed with the published model: the
    fulcrum is the planted pivot, and the least-squares point of the tool axes computed
    independently (pytransform3d and numpy), to 1e-6 mm."""
    urdf, base, tip = PUBLISHED["panda"]
    q, independent = panda_log
    name = "panda.bag" if kind == "ros1" else "panda"
    path = _joint_log_bag(tmp_path / name, kind, CHAIN_JOINTS["panda"], q)
    args = ["analyze", str(path), "--json", "-", "--robot", str(urdf), "--base-link", base,
            "--probe-link", tip, "--wrist-link", "panda_link8"]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert (
        "note: no /biopsy/events topic: analysed as a lab recording (fulcrum, its uncertainty, "
        "the moving fulcrum, no per-site errors)" in res.stderr
    )
    doc = json.loads(res.stdout)
    assert doc["source"] == "lab" and doc["sites"] == []
    assert doc["loading"]["robot"]["probe_link"] == "panda_hand_tcp"
    fulcrum = np.asarray(doc["fulcrum_mm"])
    np.testing.assert_allclose(fulcrum, independent, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fulcrum, PANDA_PIVOT_MM, rtol=0, atol=1e-6)
