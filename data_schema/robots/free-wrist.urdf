<?xml version="1.0"?>
<!--
  free-wrist: a generic free-wrist probe holder for fulcrum-analysis (data_schema/robots/README.md).

  Lengths in metres, angles in radians (URDF). robot_base is the frame of the session format
  (data_schema/README.md): +y points from the wrist into the patient, +z up.

  Actuated positioning (motors and encoders): a column turning about the vertical (column_yaw),
  a lift along it (lift) and an arm reaching out from it (reach), which place the wrist centre W.
  Passive spherical wrist (encoders, no motors): three revolute joints whose axes meet at W
  (wrist_yaw about z, wrist_pitch about x, wrist_roll about the probe axis).
  The probe is rigid, 250 mm from W to its tip along the +z axis of probe_tip; it sits in its holder
  on a short linear encoder (probe_slide, nominal 0, a few tenths of a mm of play) so that the
  logged tip is the measured one.
-->
<robot name="free-wrist">
  <link name="robot_base"/>
  <link name="column_base"/>
  <link name="column"/>
  <link name="carriage"/>
  <link name="arm"/>
  <link name="wrist_center"/>
  <link name="wrist_yoke"/>
  <link name="wrist_gimbal"/>
  <link name="probe_holder"/>
  <link name="probe_seat"/>
  <link name="probe_tip"/>

  <!-- the column stands 450 mm behind the wrist (-y) and 600 mm below robot_base -->
  <joint name="column_mount" type="fixed">
    <parent link="robot_base"/>
    <child link="column_base"/>
    <origin xyz="0 -0.45 -0.6" rpy="0 0 0"/>
  </joint>

  <joint name="column_yaw" type="revolute">
    <parent link="column_base"/>
    <child link="column"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.6" upper="0.6" effort="50" velocity="0.5"/>
  </joint>

  <joint name="lift" type="prismatic">
    <parent link="column"/>
    <child link="carriage"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.4" effort="200" velocity="0.05"/>
  </joint>

  <joint name="reach" type="prismatic">
    <parent link="carriage"/>
    <child link="arm"/>
    <origin xyz="0 0.2 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.4" effort="200" velocity="0.05"/>
  </joint>

  <!-- the end of the arm holds the wrist; W is the origin of wrist_center -->
  <joint name="wrist_mount" type="fixed">
    <parent link="arm"/>
    <child link="wrist_center"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/>
  </joint>

  <joint name="wrist_yaw" type="revolute">
    <parent link="wrist_center"/>
    <child link="wrist_yoke"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="0" velocity="3"/>
  </joint>

  <joint name="wrist_pitch" type="revolute">
    <parent link="wrist_yoke"/>
    <child link="wrist_gimbal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.2" upper="1.2" effort="0" velocity="3"/>
  </joint>

  <!-- turns +z of the holder onto +y of the gimbal: at zero angles the probe points along +y -->
  <joint name="wrist_roll" type="continuous">
    <parent link="wrist_gimbal"/>
    <child link="probe_holder"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <joint name="probe_slide" type="prismatic">
    <parent link="probe_holder"/>
    <child link="probe_seat"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.002" upper="0.002" effort="0" velocity="0.01"/>
  </joint>

  <joint name="probe_shaft" type="fixed">
    <parent link="probe_seat"/>
    <child link="probe_tip"/>
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
  </joint>
</robot>
