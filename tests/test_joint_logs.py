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


@pytest.mark.slow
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
    from fulcrum_analysis.io.mcap import ChannelData, write_mcap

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
        "every message of the joint log must carry the same joints (in any order)"
    )


def test_joint_log_with_empty_header_stamps(tmp_path: Path, small_session: Session) -> None:
    """A recorder that left the header stamps at 0: the advice is --time log, which works."""
    from fulcrum_analysis.io import _cdr, _schemas
    from fulcrum_analysis.io.mcap import ChannelData, write_mcap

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


# -- joint logs in ROS 1 bags and rosbag2 folders, written by rosbags -----------------------------

RCM_JOINTS = ("outer_yaw", "outer_pitch", "insertion", "outer_roll")


def _rcm_log(n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Stamps and joint coordinates (rad, m) of the RCM arm sweeping its instrument about the
    remote centre while inserting and rolling it."""
    t = np.arange(n) / 100.0
    stamp = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 10_000_000
    q = np.column_stack(
        [0.4 * np.sin(1.3 * t), 0.3 * np.cos(0.9 * t), 0.05 + 0.04 * np.sin(0.5 * t), 2.0 * t]
    )
    return stamp, q


def _rcm_bag(path: Path, kind: str, names: list[tuple[str, ...]], q: np.ndarray,
             stamp: np.ndarray) -> Path:  # fmt: skip
    """A joint log (one name tuple per message, positions in that order) and two biopsy events,
    as sensor_msgs/msg/JointState messages serialised and written by rosbags."""
    from ._bags import EVENT, TS, _header, _ser, _time, write_bag

    js = TS.types["sensor_msgs/msg/JointState"]
    empty = np.zeros(0)

    def message(ns: int, joints: tuple[str, ...], row: np.ndarray) -> bytes:
        header = _header(ns, "base")
        msg = js(header=header, name=list(joints), position=row, velocity=empty, effort=empty)
        return _ser(msg, "cdr")

    msgs = [
        (int(ns), message(int(ns), nm, np.asarray(row, dtype=np.float64)))
        for ns, nm, row in zip(stamp.tolist(), names, q, strict=True)
    ]
    events = [
        (int(ns), _ser(TS.types[EVENT](stamp=_time(int(ns)), site=site), "cdr"))
        for ns, site in ((stamp[stamp.size // 6], "RBL"), (stamp[2 * stamp.size // 3], "LAM"))
    ]
    if kind == "ros1":
        path = path.with_suffix(".bag")
    return write_bag(
        path, kind, [("/joint_states", "sensor_msgs/msg/JointState", msgs),
                     ("/biopsy/events", EVENT, events)]
    )  # fmt: skip


@pytest.fixture(scope="module")
def rcm_urdf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests._robots import RCM_ARM

    path = tmp_path_factory.mktemp("rcm") / "rcm-arm.urdf"
    path.write_text(RCM_ARM)
    return path


def _rcm_options(urdf: Path) -> list[str]:
    return ["--robot", str(urdf), "--base-link", "base", "--probe-link", "tip",
            "--wrist-link", "shaft"]  # fmt: skip


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_rcm_arm_joint_log_fulcrum_is_its_remote_centre(
    tmp_path: Path, rcm_urdf: Path, kind: str
) -> None:
    """A ROS 1 bag / rosbag2 folder of JointState messages (names reordered between messages)
    analysed with the arm's URDF: A is the remote centre of motion of the model to 0.01 mm."""
    import json

    from typer.testing import CliRunner

    from fulcrum_analysis.cli import app
    from tests._robots import RCM_CENTRE_MM

    stamp, q = _rcm_log()
    order = [RCM_JOINTS, (*RCM_JOINTS[2:], *RCM_JOINTS[:2]), RCM_JOINTS[::-1]]
    names = [order[i % 3] for i in range(stamp.size)]
    shuffled = np.array(
        [[row[RCM_JOINTS.index(j)] for j in nm] for nm, row in zip(names, q, strict=True)]
    )
    path = _rcm_bag(tmp_path / f"rcm-{kind}", kind, names, shuffled, stamp)
    res = CliRunner().invoke(app, ["analyze", str(path), "--json", "-", *_rcm_options(rcm_urdf)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    np.testing.assert_allclose(doc["fulcrum_mm"], RCM_CENTRE_MM, rtol=0, atol=0.01)
    # the same log with one order throughout: the same session, bit for bit
    same = _rcm_bag(tmp_path / f"rcm1-{kind}", kind, [RCM_JOINTS] * stamp.size, q, stamp)
    spec = RobotSpec(str(rcm_urdf), "base", "tip", "shaft")
    a = read_session(path, options=LoadOptions(robot=spec))
    b = read_session(same, options=LoadOptions(robot=spec))
    np.testing.assert_array_equal(a.wrist_mm, b.wrist_mm)
    np.testing.assert_array_equal(a.tip_mm, b.tip_mm)
    # W is 150 to 70 mm behind the remote centre, T 300 mm beyond W
    np.testing.assert_allclose(np.linalg.norm(a.tip_mm - a.wrist_mm, axis=1), 300.0, atol=1e-9)


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_rcm_arm_joint_log_errors(tmp_path: Path, rcm_urdf: Path, kind: str) -> None:
    stamp, q = _rcm_log(120)
    spec = RobotSpec(str(rcm_urdf), "base", "tip", "shaft")
    names = (*RCM_JOINTS, "gripper")
    extra = np.column_stack([q, np.zeros(stamp.size)])
    path = _rcm_bag(tmp_path / f"grip-{kind}", kind, [names] * stamp.size, extra, stamp)
    with pytest.raises(RobotModelError) as err:
        read_session(path, options=LoadOptions(robot=spec))
    assert str(err.value) == (
        f"{path}: topic /joint_states: joint 'gripper' is not in the robot model rcm-arm.urdf "
        "(its joints: insertion, outer_pitch, outer_roll, outer_yaw, tool_tip)"
    )
    # every other message without the roll: not the same joints
    part = [RCM_JOINTS if i % 2 else RCM_JOINTS[:3] for i in range(stamp.size)]
    rows = [row if i % 2 else row[:3] for i, row in enumerate(q)]
    path = _rcm_bag(tmp_path / f"part-{kind}", kind, part, rows, stamp)  # type: ignore[arg-type]
    with pytest.raises(SessionFormatError) as err2:
        read_session(path, options=LoadOptions(robot=spec))
    assert str(err2.value) == (
        f"{path}: topic /joint_states: messages name different joints (outer_yaw, outer_pitch, "
        "insertion and outer_yaw, outer_pitch, insertion, outer_roll); every message of the "
        "joint log must carry the same joints (in any order)"
    )
