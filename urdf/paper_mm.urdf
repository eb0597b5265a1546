<?xml version="1.0"?>
<!-- mobman: the paper's mobile manipulator (section 7, Fig. 5).
     A differential-drive (non-holonomic) platform with a laser rangefinder and a 3-DoF arm
     (base yaw, shoulder, elbow). The base is fixed in this file: mobman adds the platform joints
     (x, y, yaw) when it loads the robot. Link lengths are chosen so that at the paper's desired
     joint angles (0, -+0.6065, +-1.2346) rad the end-effector is at 0.35 m, inside the paper's
     0.3-0.4 m heights. Masses and inertias are those of solid boxes/cylinders of the given size.
     The platform is a low slab (0.03-0.09 m above the floor) and the arm stands on a 0.22 m
     column over a 0.04 m bearing housing, its shoulder at 0.35 m: the elbow-down arms of
     experiment 1 (desired joints (0, +0.6065, -1.2346) rad) keep their upper arm and forearm
     clear of the platform (tests/test_paper_urdf_geometry.py). Until this mend the platform box
     reached 0.25 m and the elbow-down upper arm sank 9 cm into it. -->
<robot name="paper_mm">
  <!-- Platform body: slab 0.44 x 0.38 x 0.06 m, 17 kg, centre at z = 0.06 m (0.18 m tall,
       centre at 0.16 m, until the mend). -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="17.0"/>
      <!-- box: I = m/12 (b^2 + c^2) -->
      <inertia ixx="0.20967" ixy="0" ixz="0" iyy="0.27937" iyz="0" izz="0.47883"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.44 0.38 0.06"/></geometry>
      <material name="platform_red"><color rgba="0.75 0.12 0.10 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.44 0.38 0.06"/></geometry>
    </collision>
  </link>

  <!-- Drive wheels (radius 0.0975 m, width 0.05 m, 0.5 kg each) on continuous joints: the
       platform's motion is described by mobman's platform joints, so the bundled spec locks them. -->
  <link name="left_wheel">
    <inertial>
      <mass value="0.5"/>
      <!-- cylinder about its axis (local z): izz = m r^2 / 2, ixx = iyy = m (3 r^2 + h^2) / 12 -->
      <inertia ixx="0.00129238" ixy="0" ixz="0" iyy="0.00129238" iyz="0" izz="0.00237656"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.0975" length="0.05"/></geometry>
      <material name="wheel_black"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <geometry><cylinder radius="0.0975" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.215 0.0975" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="12"/>
  </joint>
  <link name="right_wheel">
    <inertial>
      <mass value="0.5"/>
      <inertia ixx="0.00129238" ixy="0" ixz="0" iyy="0.00129238" iyz="0" izz="0.00237656"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.0975" length="0.05"/></geometry>
      <material name="wheel_black"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <geometry><cylinder radius="0.0975" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.215 0.0975" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="12"/>
  </joint>

  <!-- Laser rangefinder (SICK-like), in the platform's front face, scanning at 0.10 m (below the
       experiments' obstacles). It sat on the platform top (x = 0.17 m, z = 0.25 m) before the
       mend. -->
  <link name="laser">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00083" ixy="0" ixz="0" iyy="0.00083" iyz="0" izz="0.00081"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.08"/></geometry>
      <material name="laser_blue"><color rgba="0.15 0.25 0.7 1"/></material>
    </visual>
  </link>
  <joint name="laser_joint" type="fixed">
    <parent link="base_link"/>
    <child link="laser"/>
    <origin xyz="0.21 0 0.06" rpy="0 0 0"/>
  </joint>

  <!-- Arm mount: the bearing housing of the arm's turntable, fixed on the platform top; its mass
       is part of the platform's. The arm's column turns on it, 0.04 m above the platform box. -->
  <link name="arm_mount">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.04"/></geometry>
      <material name="arm_grey"><color rgba="0.6 0.6 0.65 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="arm_mount_joint" type="fixed">
    <parent link="base_link"/>
    <child link="arm_mount"/>
    <origin xyz="-0.05 0 0.09" rpy="0 0 0"/>
  </joint>

  <!-- Arm base: a column 0.22 m tall (0.10 m before the mend), revolute about the vertical axis
       (theta_1). Same mass and radius, hence the same izz = m r^2 / 2 about its axis;
       ixx = iyy = m (3 r^2 + h^2) / 12. -->
  <link name="arm_base">
    <inertial>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00559" ixy="0" ixz="0" iyy="0.00559" iyz="0" izz="0.0015"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.22"/></geometry>
      <material name="arm_grey"><color rgba="0.6 0.6 0.65 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.22"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_1" type="revolute">
    <parent link="arm_mount"/>
    <child link="arm_base"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="30" velocity="1.5"/>
  </joint>

  <!-- Upper arm: 0.30 m along +x at zero angle, shoulder about y (theta_2). -->
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <!-- box 0.30 x 0.05 x 0.05 -->
      <inertia ixx="0.00041667" ixy="0" ixz="0" iyy="0.00770833" iyz="0" izz="0.00770833"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.05 0.05"/></geometry>
      <material name="arm_orange"><color rgba="0.95 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.05 0.05"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_2" type="revolute">
    <parent link="arm_base"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.22" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.6" upper="1.6" effort="30" velocity="1.5"/>
  </joint>

  <!-- Forearm: 0.30 m, elbow about y (theta_3). -->
  <link name="forearm">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <!-- box 0.30 x 0.04 x 0.04 -->
      <inertia ixx="0.00021333" ixy="0" ixz="0" iyy="0.00610667" iyz="0" izz="0.00610667"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.04 0.04"/></geometry>
      <material name="arm_orange"><color rgba="0.95 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.30 0.04 0.04"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_3" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="20" velocity="1.5"/>
  </joint>

  <!-- End-effector: the point that carries the common object. -->
  <link name="end_effector">
    <inertial>
      <mass value="0.1"/>
      <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.00002"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.03"/></geometry>
      <material name="ee_green"><color rgba="0.1 0.7 0.2 1"/></material>
    </visual>
  </link>
  <joint name="end_effector_joint" type="fixed">
    <parent link="forearm"/>
    <child link="end_effector"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
  </joint>
</robot>
