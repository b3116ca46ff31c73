"""
A joint-space log with the robot model
======================================

In the paper the tip is computed from the robot's joint sensors through its kinematic model. A
session logged as ``sensor_msgs/msg/JointState`` (``simulate cohort --log joints``) is read through
a URDF: W, u and T come from forward kinematics of the chain from the base link to the probe
link (``--robot URDF --base-link B --probe-link P`` on the command line). The example robot is
``data_schema/robots/free-wrist.urdf``, bundled with the package.
"""

import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import LoadOptions, describe_file, read_session
from fulcrum_analysis.io.robot import RobotSpec, free_wrist_urdf
from fulcrum_analysis.sim.cohort import simulate_cohort
from fulcrum_analysis.sim.procedure import ProcedureParams

workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
procedure = ProcedureParams(rate_hz=20.0, pace=0.3)
with ThreadPoolExecutor(1) as pool:  # any concurrent.futures.Executor
    (joints,) = simulate_cohort(
        workdir / "joints", 1, seed=2, procedure=procedure, executor=pool, log="joints"
    )
    (poses,) = simulate_cohort(workdir / "poses", 1, seed=2, procedure=procedure, executor=pool)
print([c.topic for c in describe_file(joints).channels])

# %%
# Forward kinematics through the URDF gives the same fulcrum and tip errors as the pose log
robot = RobotSpec(urdf=str(free_wrist_urdf()), base_link="robot_base", probe_link="probe_tip")
from_joints = analyze_session(read_session(joints, options=LoadOptions(robot=robot)))
from_poses = analyze_session(read_session(poses))
print("A from joints:", np.round(from_joints.fit.fulcrum_mm, 4), "mm")
print("A from poses: ", np.round(from_poses.fit.fulcrum_mm, 4), "mm")
gap = np.abs(
    from_joints.sites_frame()["error_norm_mm"] - from_poses.sites_frame()["error_norm_mm"]
).max()
print(f"largest difference of |eps| at the sites: {gap:.1e} mm")

# %%
# How far the passive wrist tilts the probe over the session (from the joint log)
session = read_session(joints, options=LoadOptions(robot=robot))
fig, ax = plt.subplots(figsize=(7, 3))
t = (session.stamp_ns - session.start_ns) * 1e-9
tilt = np.degrees(np.arccos(np.clip(session.axis @ np.array([0.0, 1.0, 0.0]), -1.0, 1.0)))
ax.plot(t, tilt, lw=0.8)
ax.vlines(session.event_t_s, 0, tilt.max(), colors="0.7", lw=0.5, label="biopsy cores")
ax.set_xlabel("time (s)")
ax.set_ylabel("probe tilt from y (deg)")
ax.legend(loc="upper right")
fig.tight_layout()
