<?xml version="1.0"?>
<!--
  ANYpulator-like 6-DOF arm with the custom push tool (thesis §5.1, Figs 5.3-5.4).

  No public ANYpulator URDF exists; every number below is a documented, plausible
  choice for a carbon-tube arm driven by ANYdrive-class series-elastic actuators.
  Units: SI (m, kg, kg·m², rad, rad/s, N·m).

  Joint sequence (§5.1): J1 about z, J2 x, J3 x, J4 x, J5 z, J6 x.
  Zero configuration: the arm lies horizontally along the base's -y axis, the side
  on which the objects are placed (Fig 5.5).  Lifting the arm is a negative J2.

  Masses (each link carries the drive mounted at its distal end):
    shoulder   0.30 kg aluminium bracket + 1.00 kg J2 drive
    upper_arm  0.20 kg carbon tube (Ø50 mm, 0.28 m) + 1.00 kg J3 drive
    forearm    0.15 kg carbon tube (Ø44 mm, 0.24 m) + 0.80 kg J4 drive
    wrist1     0.05 kg bracket + 0.60 kg J5 drive (smaller wrist-class drive)
    wrist2     0.05 kg bracket + 0.60 kg J6 drive
    tool       0.10 kg aluminium rod (Ø16 mm, 0.12 m) + 0.05 kg sphere head (r = 25 mm)
  Drives are solid cylinders (r 40-50 mm, 80-100 mm long), tubes are thin-walled
  cylinders; inertias below are the combined tensors about each link's COM.

  Static gravity torque of J2 with the arm straight out horizontally: 16.5 N·m,
  55 % of the 30 N·m limit (checked by tests/test_robot_model.py).
  Limits (§5.2): |q̇| ≤ 12 rad/s, |τ| ≤ 30 N·m for every joint.
-->
<robot name="anypulator">
  <material name="carbon"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="drive"><color rgba="0.85 0.1 0.1 1"/></material>
  <material name="alu"><color rgba="0.75 0.75 0.78 1"/></material>

  <!-- Base {I}: a 2 kg mount with the J1 drive, fixed on the table (z = 0). -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="2.0"/>
      <inertia ixx="4.6e-3" iyy="4.6e-3" izz="5.0e-3" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.07" length="0.10"/></geometry>
      <material name="drive"/>
    </visual>
  </link>

  <!-- J1 shoulder rotation, 0.10 m above the table. -->
  <joint name="J1" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="30" velocity="12"/>
  </joint>
  <link name="shoulder">
    <inertial>
      <origin xyz="0 0 0.07077"/>
      <mass value="1.3"/>
      <inertia ixx="2.119e-3" iyy="2.327e-3" izz="2.137e-3" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.05" length="0.10"/></geometry>
      <material name="drive"/>
    </visual>
  </link>

  <!-- J2 shoulder flexion, 0.08 m above J1 (0.18 m above the table). -->
  <joint name="J2" type="revolute">
    <parent link="shoulder"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.0" upper="1.0" effort="30" velocity="12"/>
  </joint>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0 -0.25667 0"/>
      <mass value="1.2"/>
      <inertia ixx="5.879e-3" iyy="1.569e-3" izz="6.087e-3" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.14 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.025" length="0.28"/></geometry>
      <material name="carbon"/>
    </visual>
  </link>

  <!-- J3 elbow flexion, 0.28 m along the upper arm. -->
  <joint name="J3" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 -0.28 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.6" upper="2.6" effort="30" velocity="12"/>
  </joint>
  <link name="forearm">
    <inertial>
      <origin xyz="0 -0.22105 0"/>
      <mass value="0.95"/>
      <inertia ixx="3.516e-3" iyy="1.008e-3" izz="3.381e-3" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.12 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.022" length="0.24"/></geometry>
      <material name="carbon"/>
    </visual>
  </link>

  <!-- J4 wrist flexion, 0.24 m along the forearm. -->
  <joint name="J4" type="revolute">
    <parent link="forearm"/>
    <child link="wrist1"/>
    <origin xyz="0 -0.24 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.2" upper="2.2" effort="30" velocity="12"/>
  </joint>
  <link name="wrist1">
    <inertial>
      <origin xyz="0 -0.05769 0"/>
      <mass value="0.65"/>
      <inertia ixx="5.452e-4" iyy="5.772e-4" izz="6.252e-4" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.06 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
      <material name="drive"/>
    </visual>
  </link>

  <!-- J5 wrist deviation (about the wrist's z), 0.06 m further. -->
  <joint name="J5" type="revolute">
    <parent link="wrist1"/>
    <child link="wrist2"/>
    <origin xyz="0 -0.06 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.2" upper="2.2" effort="30" velocity="12"/>
  </joint>
  <link name="wrist2">
    <inertial>
      <origin xyz="0 -0.05769 0"/>
      <mass value="0.65"/>
      <inertia ixx="6.252e-4" iyy="4.972e-4" izz="6.252e-4" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.06 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
      <material name="drive"/>
    </visual>
  </link>

  <!-- J6 wrist pronation, 0.06 m further; locked at 0 for the 5-DOF model (§5.2). -->
  <joint name="J6" type="revolute">
    <parent link="wrist2"/>
    <child link="tool"/>
    <origin xyz="0 -0.06 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="30" velocity="12"/>
  </joint>
  <!-- Custom tool (Fig 5.4): a 0.12 m rod with a r = 25 mm spherical head. -->
  <link name="tool">
    <inertial>
      <origin xyz="0 -0.09333 0"/>
      <mass value="0.15"/>
      <inertia ixx="2.974e-4" iyy="1.570e-5" izz="2.974e-4" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.07 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.008" length="0.12"/></geometry>
      <material name="alu"/>
    </visual>
    <visual>
      <origin xyz="0 -0.14 0"/>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="alu"/>
    </visual>
    <collision>
      <origin xyz="0 -0.14 0"/>
      <geometry><sphere radius="0.025"/></geometry>
    </collision>
  </link>

  <!-- Tool frame {E}: the centre of the spherical head. -->
  <joint name="tool_frame_joint" type="fixed">
    <parent link="tool"/>
    <child link="tool_frame"/>
    <origin xyz="0 -0.14 0" rpy="0 0 0"/>
  </joint>
  <link name="tool_frame"/>
</robot>
