"""Forward kinematics of URDF chains, against pytransform3d's URDF transform manager."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pytransform3d.urdf import UrdfTransformManager

from fulcrum_analysis.core.kinematics import ChainJoint, KinematicChain, rpy_matrix
from fulcrum_analysis.errors import InvalidInputError, MissingFileError, RobotModelError
from fulcrum_analysis.io.robot import load_chain
from tests._robots import ARM6, ARM6_LIMITS, FREE_WRIST, FREE_WRIST_LIMITS, random_q

ROBOTS = {
    "arm6": (ARM6, "base", "tool", ARM6_LIMITS),
    "free-wrist": (FREE_WRIST.read_text(), "robot_base", "probe_tip", FREE_WRIST_LIMITS),
}


def _write(tmp_path: Path, text: str, name: str = "robot.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _reference(text: str, chain: KinematicChain, q: np.ndarray, base: str, link: str) -> np.ndarray:
    """(n, 4, 4) base_to_link from pytransform3d, one sample at a time (metres -> mm)."""
    tm = UrdfTransformManager()
    tm.load_urdf(text)
    kinds = {j.name: j.kind for j in chain.joints}
    out = np.empty((q.shape[0], 4, 4))
    for i, row in enumerate(q):
        for name, value in zip(chain.joint_names, row, strict=True):
            tm.set_joint(name, value / 1000.0 if kinds[name] == "prismatic" else value)
        out[i] = tm.get_transform(link, base)
    out[:, :3, 3] *= 1000.0
    return out


@pytest.mark.slow
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_forward_kinematics_matches_pytransform3d(tmp_path: Path, robot: str) -> None:
    text, base, tip, limits = ROBOTS[robot]
    chain = load_chain(_write(tmp_path, text), base, tip)
    assert chain.joint_names == tuple(limits)
    q = random_q(limits, 300, seed=12)
    ref = _reference(text, chain, q, base, tip)
    got = chain.forward(q).matrices()
    assert np.abs(got[:, :3, 3] - ref[:, :3, 3]).max() < 1e-9  # mm
    assert np.abs(got[:, :3, :3] - ref[:, :3, :3]).max() < 1e-12
    # every intermediate link too, in one pass
    frames = chain.forward_links(q[:20], chain.links)
    for link, frame in zip(chain.links, frames, strict=True):
        ref_link = _reference(text, chain, q[:20], base, link)
        assert np.abs(frame.position_mm - ref_link[:, :3, 3]).max() < 1e-9, link
        assert np.abs(frame.rotation - ref_link[:, :3, :3]).max() < 1e-12, link


def _with_fixed_run(text: str, parent: str, child: str, n: int, seed: int) -> str:
    """``text`` with ``n`` fixed joints of random origins inserted between two links."""
    rng = np.random.default_rng(seed)
    old = f'<parent link="{parent}"/>\n    <child link="{child}"/>'
    assert text.count(old) == 1
    text = text.replace(old, f'<parent link="run_{child}_{n - 1}"/>\n    <child link="{child}"/>')
    extra = ""
    for i in range(n):
        up = parent if i == 0 else f"run_{child}_{i - 1}"
        xyz = " ".join(f"{v:.4f}" for v in rng.normal(scale=0.05, size=3))
        rpy = " ".join(f"{v:.4f}" for v in rng.normal(scale=0.3, size=3))
        extra += (
            f'<link name="run_{child}_{i}"/><joint name="run_{child}_j{i}" type="fixed">'
            f'<parent link="{up}"/><child link="run_{child}_{i}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/></joint>\n'
        )
    return text.replace("</robot>", extra + "</robot>")


@pytest.mark.slow
def test_runs_of_fixed_joints_walk_as_joint_by_joint(tmp_path: Path) -> None:
    # runs of 6 and 4 fixed joints (folded in one step by the walk, but for their last joint)
    # on the free wrist's chain: every link's frame as pytransform3d's, whether asked alone (in
    # a run, at its end, after it) or with all the others (nothing folded), and the parameter
    # jacobian (every joint walked) as finite differences of the frames
    text = _with_fixed_run(FREE_WRIST.read_text(), "robot_base", "column_base", 6, seed=1)
    text = _with_fixed_run(text, "wrist_gimbal", "probe_holder", 4, seed=2)
    chain = load_chain(_write(tmp_path, text), "robot_base", "probe_tip")
    assert sorted(chain._fixed_runs) == [0, 13]  # the 6 and the 4 with column_mount
    q = random_q(FREE_WRIST_LIMITS, 40, seed=5)
    every = chain.forward_links(q, chain.links)
    for link, frame in zip(chain.links, every, strict=True):
        ref = _reference(text, chain, q, "robot_base", link)
        alone = chain.forward(q, link)
        for got in (frame, alone):
            assert np.abs(got.position_mm - ref[:, :3, 3]).max() < 1e-9, link
            assert np.abs(got.rotation - ref[:, :3, :3]).max() < 1e-12, link
    frames, j_pos, _ = chain.parameter_jacobian(q)
    np.testing.assert_allclose(frames.position_mm, every[-1].position_mm, rtol=0, atol=1e-9)
    k = chain.parameters.index(next(p for p in chain.parameters if p.kind == "offset"))
    step = np.zeros(len(chain.joint_names))
    step[0] = 1e-6
    moved = chain.forward(q + step).position_mm
    np.testing.assert_allclose((moved - frames.position_mm) / 1e-6, j_pos[:, :, k], atol=1e-3)


def test_chain_from_an_inner_link(tmp_path: Path) -> None:
    """A sub-chain (l2 -> tool) and a side branch (base -> camera) of a tree."""
    path = _write(tmp_path, ARM6)
    sub = load_chain(path, "l2", "tool")
    assert sub.joint_names == ("j3", "j4", "j5", "j6")
    q = random_q(ARM6_LIMITS, 50, seed=3)
    full = load_chain(path, "base", "tool").forward_links(q, ["l2", "tool"])
    part = sub.forward(q[:, 2:])
    # base_to_tool = base_to_l2 @ l2_to_tool
    expect = full[0].matrices() @ part.matrices()
    assert np.abs(expect - full[1].matrices()).max() < 1e-9
    cam = load_chain(path, "base", "camera")
    assert cam.joint_names == ("j1", "j2", "j3")
    ref = _reference(ARM6, cam, q[:, :3], "base", "camera")
    assert np.abs(cam.forward(q[:, :3]).matrices() - ref).max() < 1e-9


def test_rpy_is_urdf_fixed_axis_order() -> None:
    r, p, y = 0.3, -0.4, 1.1

    def rx(a: float) -> np.ndarray:
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a: float) -> np.ndarray:
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a: float) -> np.ndarray:
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(rpy_matrix([r, p, y]), rz(y) @ ry(p) @ rx(r), atol=1e-15)


def test_parameter_jacobian_matches_finite_differences(tmp_path: Path) -> None:
    chain = load_chain(_write(tmp_path, ARM6), "base", "tool")
    q = random_q(ARM6_LIMITS, 40, seed=5)
    for link in ("l4", "tool"):
        frames, j_pos, j_rot = chain.parameter_jacobian(q, link)
        h = 1e-6
        for col, par in enumerate(chain.parameters):
            change = {par.joint: h}
            plus, off_p = chain.perturbed(**_kw(par.kind, change))
            minus, off_m = chain.perturbed(**_kw(par.kind, {par.joint: -h}))
            fp = plus.forward(q + off_p, link)
            fm = minus.forward(q + off_m, link)
            dpos = (fp.position_mm - fm.position_mm) / (2 * h)
            np.testing.assert_allclose(j_pos[:, :, col], dpos, atol=1e-5, err_msg=str(par))
            # small rotation: dR R^T = [w]x
            drot = (fp.rotation - fm.rotation) / (2 * h)
            w = np.einsum("nij,nkj->nik", drot, frames.rotation)
            wvec = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1)
            np.testing.assert_allclose(j_rot[:, :, col], wvec, atol=1e-7, err_msg=str(par))


def _kw(kind: str, change: dict[str, float]) -> dict[str, dict[str, float]]:
    return {"offsets": change} if kind == "offset" else {"lengths_mm": change}


def test_forward_refuses_bad_coordinates(tmp_path: Path) -> None:
    chain = load_chain(_write(tmp_path, ARM6), "base", "tool")
    with pytest.raises(InvalidInputError) as err:
        chain.forward(np.zeros((3, 5)))
    assert str(err.value) == (
        "q has shape (3, 5), expected (n, 6): one column per moving joint (j1, j2, j3, j4, j5, j6)"
    )
    q = np.zeros((4, 6))
    q[2, 4] = np.nan
    with pytest.raises(InvalidInputError) as err:
        chain.forward(q)
    assert str(err.value) == "q is not finite (NaN or Inf) at sample 2, joint 'j5'"
    with pytest.raises(InvalidInputError, match="link 'camera' is not on the chain"):
        chain.forward(q[:2] * 0, "camera")


def test_chain_joints_must_follow_one_another() -> None:
    j = ChainJoint("a", "fixed", "x", "y", np.zeros(3), np.eye(3), np.zeros(3))
    with pytest.raises(InvalidInputError) as err:
        KinematicChain((j,), "base")
    assert str(err.value) == (
        "joint 'a' has parent link 'x', expected 'base': the joints of a chain must follow one "
        "another"
    )


# -- errors of the URDF loader --------------------------------------------------------------


def test_missing_urdf(tmp_path: Path) -> None:
    path = tmp_path / "none.urdf"
    with pytest.raises(MissingFileError) as err:
        load_chain(path, "base", "tool")
    assert str(err.value) == f"{path}: no such robot model (URDF) file"


@pytest.mark.parametrize(
    "text",
    ["<robot name='x'><link name='a'>", "hello", "<robot><joint type='revolute'/></robot>"],
)
def test_urdf_that_does_not_parse(tmp_path: Path, text: str, capfd: pytest.CaptureFixture) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(RobotModelError) as err:
        load_chain(path, "base", "tool")
    assert str(err.value).startswith(f"{path}: not a URDF robot model that parses (")
    assert "\n" not in str(err.value)
    assert capfd.readouterr() == ("", "")  # the parser's own log lines are not let through


def test_unknown_link_and_no_path(tmp_path: Path) -> None:
    path = _write(tmp_path, ARM6)
    with pytest.raises(RobotModelError) as err:
        load_chain(path, "base", "probe")
    assert str(err.value) == (
        f"{path}: no link 'probe' (the probe link) in robot 'arm6'; links: base, camera, l1, l2, "
        "l3, l4, l5, l6, tool"
    )
    with pytest.raises(RobotModelError) as err:
        load_chain(path, "camera", "tool")
    assert str(err.value) == (
        f"{path}: no chain from link 'camera' to link 'tool': 'tool' does not descend from "
        "'camera' (its root is 'base')"
    )


def test_mimic_and_floating_joints_are_refused(tmp_path: Path) -> None:
    limit = '<limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>'
    mimic = ARM6.replace(
        f'<axis xyz="1 0 0"/>\n    {limit}</joint>',
        f'<axis xyz="1 0 0"/>\n    {limit}<mimic joint="j1" multiplier="2"/></joint>',
    )
    assert mimic != ARM6
    path = _write(tmp_path, mimic)
    with pytest.raises(RobotModelError) as err:
        load_chain(path, "base", "tool")
    assert str(err.value) == (
        f"{path}: joint 'j5' mimics joint 'j1': mimic joints are not supported; give the joint "
        "its own coordinate in the model and the log"
    )
    floating = ARM6.replace('name="flange" type="fixed"', 'name="flange" type="floating"')
    path = _write(tmp_path, floating, "floating.urdf")
    with pytest.raises(RobotModelError) as err:
        load_chain(path, "base", "tool")
    assert str(err.value) == (
        f"{path}: joint 'flange' has type 'floating'; the chain from 'base' to 'tool' may hold "
        "revolute, continuous, prismatic, fixed joints"
    )
