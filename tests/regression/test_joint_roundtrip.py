"""The default cohort (seed 0) in joint space: the free-wrist robot's JointState logs of the very
sessions of the fixture, read back through the URDF, give the pose-based A and eps to 1e-6 mm."""

from __future__ import annotations

from pathlib import Path

import pytest

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.sim.cohort import patient_file_name
from fulcrum_analysis.sim.robot import joint_log
from tests.test_joint_logs import ROBOT, assert_same_analysis

#: the default cohort, simulated once per run (tests/regression/cohort_fixture.py): some 20 s
pytestmark = pytest.mark.slow


@pytest.mark.parametrize("index", range(9))
def test_default_cohort_round_trip_in_joint_space(
    default_cohort_dir: Path, tmp_path: Path, index: int
) -> None:
    pose = read_session(default_cohort_dir / patient_file_name(index))
    path = tmp_path / f"joints-{patient_file_name(index)}"
    write_session(pose, path, joints=joint_log(pose))
    joint = read_session(path, options=ROBOT)
    assert joint.n_samples == pose.n_samples
    assert_same_analysis(analyze_session(joint), analyze_session(pose))
