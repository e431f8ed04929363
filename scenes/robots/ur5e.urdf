<?xml version="1.0"?>
<!--
  Universal Robots UR5e for riskmppi, written from the published DH parameters
  (https://www.universal-robots.com/articles/ur/application-installation/dh-parameters-for-calculations-of-forward-and-inverse-kinematics/):
    d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 [m]
    alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)
  Joint i's origin is Tx(a_{i-1}) Rx(alpha_{i-1}) Tz(d_i) (the layout of the ROS ur_description),
  so link frames sit on the joint axes where the ROS description puts them.
  Collision geometry: simple cylinders approximating the housings and tubes (no meshes needed).
  Limits: +-2 pi for every joint but the elbow (+-pi), 180 deg/s for every joint, torques
  150 / 150 / 150 / 28 / 28 / 28 Nm (UR5e data sheet). Masses from the UR5e data sheet.
  A rebar-tying tool (a 0.18 m body with a 0.05 m nozzle) is mounted on the flange; its tip
  frame `nozzle_tcp` is the end effector.
-->
<robot name="ur5e">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.00443" ixy="0" ixz="0" iyy="0.00443" iyz="0" izz="0.0072"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.076" length="0.09"/></geometry>
    </collision>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.761"/>
      <inertia ixx="0.0103" ixy="0" ixz="0" iyy="0.0103" iyz="0" izz="0.00666"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.062" length="0.13"/></geometry>
    </collision>
  </link>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.2125 0 0.138" rpy="0 0 0"/>
      <mass value="8.058"/>
      <inertia ixx="0.0151" ixy="0" ixz="0" iyy="0.1339" iyz="0" izz="0.1339"/>
    </inertial>
    <!-- shoulder-lift housing, around the joint axis -->
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.062" length="0.14"/></geometry>
    </collision>
    <!-- tube, offset 0.138 m along the joint axis -->
    <collision>
      <origin xyz="-0.2125 0 0.138" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.054" length="0.425"/></geometry>
    </collision>
    <!-- elbow housing -->
    <collision>
      <origin xyz="-0.425 0 0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.13"/></geometry>
    </collision>
  </link>
  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.1961 0 0.007" rpy="0 0 0"/>
      <mass value="2.846"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.0389" iyz="0" izz="0.0389"/>
    </inertial>
    <collision>
      <origin xyz="-0.1961 0 0.007" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.3922"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.3922 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
    </collision>
  </link>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.37"/>
      <inertia ixx="0.0022" ixy="0" ixz="0" iyy="0.0022" iyz="0" izz="0.0022"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.03 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.13"/></geometry>
    </collision>
  </link>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.3"/>
      <inertia ixx="0.0021" ixy="0" ixz="0" iyy="0.0021" iyz="0" izz="0.0021"/>
    </inertial>
    <collision>
      <origin xyz="0 0.03 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.13"/></geometry>
    </collision>
  </link>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 -0.0229" rpy="0 0 0"/>
      <mass value="0.365"/>
      <inertia ixx="0.00025" ixy="0" ixz="0" iyy="0.00025" iyz="0" izz="0.0003"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.04"/></geometry>
    </collision>
  </link>
  <link name="flange"/>
  <link name="tool0"/>
  <link name="rebar_tier_link">
    <inertial>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0035" ixy="0" ixz="0" iyy="0.0035" iyz="0" izz="0.0008"/>
    </inertial>
    <!-- tying-gun body -->
    <collision>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.18"/></geometry>
    </collision>
    <!-- nozzle -->
    <collision>
      <origin xyz="0 0 0.205" rpy="0 0 0"/>
      <geometry><box size="0.03 0.03 0.05"/></geometry>
    </collision>
  </link>
  <link name="nozzle_tcp"/>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.1625" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.141592653589793"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.141592653589793"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150.0" velocity="3.141592653589793"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.3922 0 0.1333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.141592653589793"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 -0.0997 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.141592653589793"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0.0996 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.141592653589793"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <joint name="wrist_3_flange" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="flange_tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="tool0_rebar_tier" type="fixed">
    <parent link="tool0"/>
    <child link="rebar_tier_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="rebar_tier_nozzle_tcp" type="fixed">
    <parent link="rebar_tier_link"/>
    <child link="nozzle_tcp"/>
    <origin xyz="0 0 0.23" rpy="0 0 0"/>
  </joint>
</robot>
