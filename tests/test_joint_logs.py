"""Joint-space sessions: JointState logs of the free-wrist robot, read back through its URDF."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fulcrum_analysis.analysis import SessionAnalysis, analyze_session
from fulcrum_analysis.errors import RobotModelError, SessionFormatError
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.io._format import LoadOptions
from fulcrum_analysis.io.robot import JointLog, RobotSpec, free_wrist_urdf, load_robot
from fulcrum_analysis.session import Session
from fulcrum_analysis.sim.cohort import simulate_cohort
from fulcrum_analysis.sim.procedure import ProcedureParams
from fulcrum_analysis.sim.robot import free_wrist, joint_log
from tests._robots import ARM6, FREE_WRIST, FREE_WRIST_LIMITS, random_q

SPEC = RobotSpec(str(FREE_WRIST), "robot_base", "probe_tip")
ROBOT = LoadOptions(robot=SPEC)
#: How far the joint-space analysis may be from the pose-based one, mm.
ROUND_TRIP_MM = 1e-6


def assert_same_analysis(joint: SessionAnalysis, pose: SessionAnalysis) -> None:
    """A and eps at every site (and every sample) agree to ROUND_TRIP_MM."""
    np.testing.assert_allclose(
        joint.fit.fulcrum_mm, pose.fit.fulcrum_mm, rtol=0, atol=ROUND_TRIP_MM
    )
    assert len(joint.sites) == len(pose.sites) > 0
    for a, b in zip(joint.sites, pose.sites, strict=True):
        assert a.site == b.site
        np.testing.assert_allclose(a.error_mm, b.error_mm, rtol=0, atol=ROUND_TRIP_MM)
    assert np.abs(joint.errors.error_mm - pose.errors.error_mm).max() < ROUND_TRIP_MM


def test_packaged_free_wrist_is_the_schema_file() -> None:
    assert free_wrist_urdf().read_bytes() == FREE_WRIST.read_bytes()


def test_inverse_kinematics_inverts_the_forward_kinematics() -> None:
    robot = free_wrist()
    q = random_q(FREE_WRIST_LIMITS, 2000, seed=1)
    q[:, 5] = 0.0  # the roll the solver returns (it moves neither W, u nor T)
    q[:, 0] = np.clip(q[:, 0], -0.5, 0.5)
    q[:, 3] = np.clip(q[:, 3], -1.0, 1.0)  # away from the wrap of atan2 (|yaw + wrist_yaw| < pi)
    wrist, tip = robot.chain.forward_links(q, ["wrist_center", "probe_tip"])
    axis = tip.rotation[:, :, 2]
    solved = robot.solve(wrist.position_mm, axis, tip.position_mm)
    np.testing.assert_allclose(solved, q, rtol=0, atol=1e-9)
    # and the wrist link the loader finds on its own is the one whose origin is W
    assert load_robot(SPEC).wrist_link == "wrist_yoke"
    again = robot.chain.forward(q, "wrist_yoke").position_mm
    np.testing.assert_allclose(again, wrist.position_mm, rtol=0, atol=1e-12)


def test_simulated_cohort_in_joint_space_equals_the_pose_cohort(tmp_path: Path) -> None:
    """simulate_cohort(log="joints") read with the robot model = the pose files (A, eps)."""
    procedure = ProcedureParams(rate_hz=30.0)
    poses = simulate_cohort(tmp_path / "poses", 2, 0, procedure=procedure)
    joints = simulate_cohort(tmp_path / "joints", 2, 0, procedure=procedure, log="joints")
    for p, j in zip(poses, joints, strict=True):
        assert p.name == j.name
        pose = read_session(p)
        joint = read_session(j, options=ROBOT)
        assert joint.metadata["robot_model"] == "free-wrist.urdf (data_schema/robots/)"
        assert_same_analysis(analyze_session(joint), analyze_session(pose))
    with pytest.raises(SessionFormatError, match="no /probe/pose topic"):
        read_session(joints[0])  # a joint log has no pose topic: it needs the robot model


# -- errors ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_session() -> Session:
    from fulcrum_analysis.sim.cohort import simulate_patient

    return simulate_patient(0, 0, procedure=ProcedureParams(rate_hz=10.0))


def _write_log(path: Path, session: Session, names: tuple[str, ...], q: np.ndarray) -> Path:
    write_session(session, path, joints=JointLog(names, q))
    return path


def test_log_joint_the_urdf_lacks(tmp_path: Path, small_session: Session) -> None:
    log = joint_log(small_session)
    names = (*log.names, "gripper")
    q = np.column_stack([log.positions, np.zeros(small_session.n_samples)])
    path = _write_log(tmp_path / "extra.mcap", small_session, names, q)
    with pytest.raises(RobotModelError) as err:
        read_session(path, options=ROBOT)
    assert str(err.value) == (
        f"{path}: topic /joint_states: joint 'gripper' is not in the robot model free-wrist.urdf "
        "(its joints: column_mount, column_yaw, lift, probe_shaft, probe_slide, reach, "
        "wrist_mount, wrist_pitch, wrist_roll, wrist_yaw)"
    )


def test_chain_joint_missing_from_the_log(tmp_path: Path, small_session: Session) -> None:
    log = joint_log(small_session)
    keep = [i for i, n in enumerate(log.names) if n != "wrist_pitch"]
    names = tuple(log.names[i] for i in keep)
    path = _write_log(tmp_path / "missing.mcap", small_session, names, log.positions[:, keep])
    with pytest.raises(RobotModelError) as err:
        read_session(path, options=ROBOT)
    assert str(err.value) == (
        f"{path}: topic /joint_states: no position for joint 'wrist_pitch' of the chain from "
        "'robot_base' to 'probe_tip' (free-wrist.urdf); joints logged: column_yaw, lift, reach, "
        "wrist_yaw, wrist_roll, probe_slide"
    )


def test_nan_angle(tmp_path: Path, small_session: Session) -> None:
    log = joint_log(small_session)
    q = log.positions.copy()
    q[7, 3] = np.nan
    q[9, 3] = np.inf
    path = _write_log(tmp_path / "nan.mcap", small_session, log.names, q)
    with pytest.raises(RobotModelError) as err:
        read_session(path, options=ROBOT)
    assert str(err.value) == (
        f"{path}: topic /joint_states: joint 'wrist_yaw' is not finite (NaN or Inf) at message 7 "
        f"(2 of {small_session.n_samples} messages)"
    )


def test_no_joint_topic_and_bad_wrist_link(tmp_path: Path, small_session: Session) -> None:
    path = tmp_path / "poses.mcap"
    write_session(replace(small_session, truth={}), path)
    with pytest.raises(SessionFormatError) as err:
        read_session(path, options=ROBOT)
    assert str(err.value) == (
        f"{path}: no /joint_states topic (sensor_msgs/msg/JointState, the joint log that --robot "
        "reads); topics found: /biopsy/events, /probe/pose, /probe/tip; name it with "
        "--joints-topic"
    )
    bad = LoadOptions(robot=replace(SPEC, wrist_link="camera"))
    with pytest.raises(RobotModelError) as err:
        read_session(path, options=bad)
    assert str(err.value) == (
        f"{FREE_WRIST}: wrist link 'camera' is not on the chain from 'robot_base' to 'probe_tip' "
        "(links: robot_base, column_base, column, carriage, arm, wrist_center, wrist_yoke, "
        "wrist_gimbal, probe_holder, probe_seat, probe_tip)"
    )


def test_chain_without_spherical_wrist_needs_wrist_link(tmp_path: Path) -> None:
    urdf = tmp_path / "arm6.urdf"
    urdf.write_text(ARM6)
    with pytest.raises(RobotModelError) as err:
        load_robot(RobotSpec(str(urdf), "base", "tool"))
    assert str(err.value) == (
        f"{urdf}: the chain from 'base' to 'tool' has no spherical wrist (three rotary joints "
        "whose axes meet) to take W from: name the wrist link with --wrist-link"
    )
    assert load_robot(RobotSpec(str(urdf), "base", "tool", wrist_link="l4")).wrist_link == "l4"


def test_tip_offset_and_probe_axis_apply_to_the_probe_link(
    tmp_path: Path, small_session: Session
) -> None:
    """--tip-offset-mm is in the probe link's frame, --probe-axis picks its axis."""
    path = _write_log(tmp_path / "j.mcap", small_session, *_log(small_session))
    base = read_session(path, options=ROBOT)
    shifted = read_session(path, options=LoadOptions(robot=SPEC, tip_offset_mm=(0.0, 0.0, 2.0)))
    np.testing.assert_allclose(shifted.tip_mm, base.tip_mm + 2.0 * base.axis, atol=1e-9)
    flipped = read_session(path, options=LoadOptions(robot=SPEC, probe_axis="-z"))
    np.testing.assert_allclose(flipped.axis, -base.axis, atol=1e-12)


def _log(session: Session) -> tuple[tuple[str, ...], np.ndarray]:
    log = joint_log(session)
    return log.names, log.positions


def test_rotation_to_quaternion_matches_scipy() -> None:
    from scipy.spatial.transform import Rotation

    from fulcrum_analysis.io.robot import rotation_to_quaternion

    rot = Rotation.random(5000, random_state=3)
    # and half-turns about each axis (w = 0: the branches that divide by x, y or z)
    half = Rotation.from_rotvec(np.pi * np.eye(3))
    for r in (rot, half):
        got = rotation_to_quaternion(r.as_matrix())
        ref = r.as_quat()
        err = np.minimum(np.abs(got - ref).max(axis=1), np.abs(got + ref).max(axis=1))
        assert err.max() < 1e-12


def test_messages_naming_other_joints_are_refused(tmp_path: Path, small_session: Session) -> None:
    """A log whose messages do not all name the same joints (two publishers on one topic)."""
    from fulcrum_analysis.io import _cdr, _schemas
    from fulcrum_analysis.io._mcap import ChannelData, write_mcap

    log = joint_log(small_session)
    stamp = small_session.stamp_ns
    full = _cdr.encode_joint_state(stamp, log.positions, "", log.names)
    part = _cdr.encode_joint_state(stamp, log.positions[:, :3], "", log.names[:3])
    payload = [bytes(full[i]) if i % 2 == 0 else bytes(part[i]) for i in range(stamp.size)]
    text = _schemas.full_text(_schemas.JOINT_STATE)
    path = tmp_path / "mixed.mcap"
    write_mcap(path, [ChannelData("/joint_states", _schemas.JOINT_STATE, text, stamp, payload)])
    with pytest.raises(SessionFormatError) as err:
        read_session(path, options=ROBOT)
    message = str(err.value)
    assert message.startswith(f"{path}: topic /joint_states: messages name different joints (")
    assert message.endswith(
        "every message of the joint log must carry the same joints in the same order"
    )


def test_joint_log_with_empty_header_stamps(tmp_path: Path, small_session: Session) -> None:
    """A recorder that left the header stamps at 0: the advice is --time log, which works."""
    from fulcrum_analysis.io import _cdr, _schemas
    from fulcrum_analysis.io._mcap import ChannelData, write_mcap

    log = joint_log(small_session)
    stamp = small_session.stamp_ns
    payload = _cdr.encode_joint_state(np.zeros_like(stamp), log.positions, "", log.names)
    text = _schemas.full_text(_schemas.JOINT_STATE)
    path = tmp_path / "zero.mcap"
    write_mcap(path, [ChannelData("/joint_states", _schemas.JOINT_STATE, text, stamp, payload)])
    with pytest.raises(SessionFormatError) as err:
        read_session(path, options=ROBOT)
    assert str(err.value) == (
        f"{path}: topic /joint_states (free-wrist.urdf: robot_base -> probe_tip): every header "
        "stamp is 0 (the recorder left them empty): use the log time as sample time with --time log"
    )
    session = read_session(path, options=LoadOptions(robot=SPEC, time="log"))
    np.testing.assert_allclose(session.wrist_mm, small_session.wrist_mm, atol=1e-9)
