<?xml version="1.0"?>
<!--
  RCM (remote centre of motion) mechanism of mocap, docs/equations.md §f.1.

  Kinematic structure only is authoritative here; masses, centres of mass, inertias and joint
  limits are read from rcm_robot.toml, whose values replace the <inertial> and <limit> below when
  mocap builds the Pinocchio model (the values written here are the same defaults, so the file is
  also usable on its own).

  Base link "rcm_base" = the RCM frame {C}: origin at the fulcrum C (trocar), z_C vertical and
  pointing DOWN into the patient, x_C = axis of joint 1 (horizontal), y_C = z_C x x_C.
  Gravity is therefore +g along z_C (set in the TOML: gravity_rcm_m_s2 = [0, 0, 9.81]).

    phi1  revolute  about x_C
    phi2  revolute  about y1 = Rx(phi1) e_y
    s3    prismatic along the tool axis u = Rx(phi1) Ry(phi2) e_z (proximal -> distal)

  The "shaft" link frame has its origin at the tool tip P = C + s3 u, z along u.
  SI units (m, kg, kg m^2, rad).
-->
<robot name="rcm">
  <link name="rcm_base"/>

  <joint name="phi1" type="revolute">
    <parent link="rcm_base"/>
    <child link="yoke"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.3962634" upper="1.3962634" effort="100" velocity="3.0"/>
  </joint>

  <link name="yoke">
    <inertial>
      <origin xyz="0 0 -0.10" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.02" iyy="0.015" izz="0.008" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>

  <joint name="phi2" type="revolute">
    <parent link="yoke"/>
    <child link="carriage"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2217305" upper="1.2217305" effort="100" velocity="3.0"/>
  </joint>

  <link name="carriage">
    <inertial>
      <origin xyz="0 0 -0.20" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.006" iyy="0.006" izz="0.002" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>

  <joint name="s3" type="prismatic">
    <parent link="carriage"/>
    <child link="shaft"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.30" effort="500" velocity="0.2"/>
  </joint>

  <link name="shaft">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0031" iyy="0.0031" izz="0.00001" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
</robot>
