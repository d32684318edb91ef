<?xml version="1.0"?>
<!--
  SAR (surgical assistance robot) of mocap, docs/equations.md §b.1-b.2: a cartesian robot (three
  prismatic joints q1, q2, q3) carrying a passive universal joint (q4, q5) that holds the
  manipulator (stick). Standard DH rows (theta, d, a, alpha) of Table 1:
    1: (0, q1, 0, -pi/2)  2: (-pi/2, q2, 0, -pi/2)  3: (0, q3, 0, 0)  4: (q4, 0, 0, pi/2)  5: (q5, d, L, 0)
  Each joint moves along / turns about the z axis of the previous DH frame; joint i sits at the
  constant part K_(i-1) of the previous row (K_0 = robot zero, p_home = 0), as in
  mocap.sar.kinematics.build_pinocchio_model.

  Base link "sar_base" = frame 0: X0 lateral, Y0 UP, Z0 horizontal (manipulator along +Z0 at zero
  joints); gravity (0, -g, 0) (TOML: gravity_frame0_m_s2). dA/dq1 = +Z0, dA/dq2 = +Y0, dA/dq3 = +X0.
  The "manipulator" link frame: origin at the U-joint centre A = O4, x along the stick (x5),
  z = z4 (the q5 axis); the tip D is at (L, 0, d) in it.

  Kinematic structure only is authoritative here; masses, centres of mass, inertias and joint
  limits come from sar_robot.toml (the same defaults are written below). SI units.
-->
<robot name="sar">
  <link name="sar_base"/>

  <joint name="q1" type="prismatic">
    <parent link="sar_base"/>
    <child link="carriage_z"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.5" effort="2000" velocity="0.2"/>
  </joint>
  <link name="carriage_z">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.02" iyy="0.02" izz="0.02" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>

  <joint name="q2" type="prismatic">
    <parent link="carriage_z"/>
    <child link="carriage_y"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.5" effort="2000" velocity="0.2"/>
  </joint>
  <link name="carriage_y">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>

  <joint name="q3" type="prismatic">
    <parent link="carriage_y"/>
    <child link="carriage_x"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.5" effort="2000" velocity="0.2"/>
  </joint>
  <link name="carriage_x">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.005" iyy="0.005" izz="0.005" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>

  <joint name="q4" type="revolute">
    <parent link="carriage_x"/>
    <child link="ujoint_yoke"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1415926535897931" upper="3.1415926535897931" effort="100" velocity="6.0"/>
  </joint>
  <link name="ujoint_yoke">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0001" iyy="0.0001" izz="0.0001" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>

  <joint name="q5" type="revolute">
    <parent link="ujoint_yoke"/>
    <child link="manipulator"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3962634" upper="1.3962634" effort="100" velocity="6.0"/>
  </joint>
  <link name="manipulator">
    <inertial>
      <origin xyz="0.115 0 0" rpy="0 0 0"/>
      <mass value="1.611"/>
      <inertia ixx="0.0001" iyy="0.0215" izz="0.0215" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
</robot>
