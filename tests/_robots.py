"""Robot models written by the tests (URDF text), beside data_schema/robots/free-wrist.urdf."""

from __future__ import annotations

from pathlib import Path

import numpy as np

FREE_WRIST = Path(__file__).resolve().parents[1] / "data_schema" / "robots" / "free-wrist.urdf"

#: A 6-joint arm (5 revolute/continuous joints and a prismatic one, with tilted origins, a
#: non-unit axis and a fixed tool flange): no symmetry that would hide a wrong convention.
ARM6 = """<?xml version="1.0"?>
<robot name="arm6">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/>
  <link name="l5"/><link name="l6"/><link name="tool"/><link name="camera"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.01 -0.02 0.3" rpy="0.1 -0.2 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.05 0 0.1" rpy="1.5707963267948966 0 0"/><axis xyz="0 1 1"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j3" type="prismatic"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.4 0.02 -0.03" rpy="0 0.4 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j4" type="continuous"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.3 0 0" rpy="-0.7 0.2 2.9"/><axis xyz="0.3 -0.4 0.5"/></joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0.12 0" rpy="0 0 -1.2"/><axis xyz="1 0 0"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j6" type="revolute"><parent link="l5"/><child link="l6"/>
    <origin xyz="0 0 0.08" rpy="0.3 0.3 0.3"/><axis xyz="0 0 -1"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="l6"/><child link="tool"/>
    <origin xyz="0.01 0.02 0.15" rpy="0 -0.5 0"/></joint>
  <joint name="cam" type="fixed"><parent link="l3"/><child link="camera"/>
    <origin xyz="0 0.1 0" rpy="0 0 1"/></joint>
</robot>
"""

#: The joints of ARM6's chain from base to tool, and their limits (rad, mm).
ARM6_LIMITS = {
    "j1": (-3.1, 3.1),
    "j2": (-3.1, 3.1),
    "j3": (-500.0, 500.0),
    "j4": (-6.0, 6.0),
    "j5": (-3.1, 3.1),
    "j6": (-3.1, 3.1),
}

#: free-wrist's joint limits (rad, mm), as in the URDF (wrist_roll is continuous).
FREE_WRIST_LIMITS = {
    "column_yaw": (-0.6, 0.6),
    "lift": (0.0, 400.0),
    "reach": (0.0, 400.0),
    "wrist_yaw": (-1.5, 1.5),
    "wrist_pitch": (-1.2, 1.2),
    "wrist_roll": (-3.1, 3.1),
    "probe_slide": (-2.0, 2.0),
}


def random_q(limits: dict[str, tuple[float, float]], n: int, seed: int) -> np.ndarray:
    """(n, m) joint coordinates drawn uniformly within ``limits`` (columns in its order)."""
    lo, hi = np.array(list(limits.values())).T
    return np.random.default_rng(seed).uniform(lo, hi, (n, lo.size))


#: A remote-centre-of-motion arm (as a surgical robot's instrument arm, e.g. the dVRK PSM, is
#: kinematically): yaw and pitch about axes that cross at the remote centre, the origin of
#: ``outer_yaw`` (100, -50, 300) mm in ``base``, then an insertion along the shaft through that
#: centre and a roll about the shaft. ``shaft``'s origin is W, ``tip``'s +z is the probe axis.
RCM_ARM = """<?xml version="1.0"?>
<robot name="rcm-arm">
  <link name="base"/><link name="yaw_link"/><link name="pitch_link"/><link name="shaft"/>
  <link name="roll_link"/><link name="tip"/>
  <joint name="outer_yaw" type="revolute"><parent link="base"/><child link="yaw_link"/>
    <origin xyz="0.1 -0.05 0.3" rpy="0.2 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="outer_pitch" type="revolute"><parent link="yaw_link"/><child link="pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="insertion" type="prismatic"><parent link="pitch_link"/><child link="shaft"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="0.15" effort="1" velocity="1"/></joint>
  <joint name="outer_roll" type="continuous"><parent link="shaft"/><child link="roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="tool_tip" type="fixed"><parent link="roll_link"/><child link="tip"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/></joint>
</robot>
"""
#: Where RCM_ARM's yaw and pitch axes cross (its mechanical remote centre), mm in ``base``.
RCM_CENTRE_MM = (100.0, -50.0, 300.0)
