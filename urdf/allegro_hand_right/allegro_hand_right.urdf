<?xml version="1.0"?>
<!--
  Allegro Hand V4, right hand: kinematic description for anfis-torch.
  Written by make_urdf.py (same folder) from the joint table of the SimLab
  allegro_hand_ros_v4 description (commit b19b18e); see README.md for the
  provenance of every number, the frames and what differs from the source.
  Joint origins, axes, limits and dynamics: SimLab values, Copyright (c) 2016,
  SimLab, BSD-3-Clause. Link masses: SimLab values. Collision shapes, centres
  of mass and inertia tensors: ours (uniform solids of the collision shapes).
  No visuals.
-->
<robot name="allegro_hand_right">
  <link name="palm_link">
    <inertial>
      <origin xyz="-0.0095 0.0 -0.0475" rpy="0 0 0"/>
      <mass value="0.4154"/>
      <inertia ixx="7.312771e-04" ixy="0" ixz="0" iyy="3.678021e-04" iyz="0" izz="4.742483e-04"/>
    </inertial>
    <collision>
      <origin xyz="-0.0095 0.0 -0.0475" rpy="0 0 0"/>
      <geometry><box size="0.04 0.11 0.095"/></geometry>
    </collision>
  </link>
  <link name="link_0.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0082" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="1.044185e-06" ixy="0" ixz="0" iyy="6.633853e-07" iyz="0" izz="1.174133e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.00820" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0164"/></geometry>
    </collision>
  </link>
  <joint name="joint_0.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_0.0"/>
    <origin xyz="0.0 0.0435 -0.001542" rpy="-0.08726646255 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47" upper="0.47" effort="15" velocity="7"/>
    <dynamics damping="3" friction="10"/>
  </joint>
  <link name="link_1.0">
    <inertial>
      <origin xyz="0.0 0.0 0.027" rpy="0 0 0"/>
      <mass value="0.065"/>
      <inertia ixx="2.004167e-05" ixy="0" ixz="0" iyy="1.796167e-05" iyz="0" izz="6.413333e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.02700" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.054"/></geometry>
    </collision>
  </link>
  <joint name="joint_1.0" type="revolute">
    <parent link="link_0.0"/>
    <child link="link_1.0"/>
    <origin xyz="0.0 0.0 0.0164" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.196" upper="1.61" effort="15" velocity="7"/>
    <dynamics damping="3" friction="5"/>
  </joint>
  <link name="link_2.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0192" rpy="0 0 0"/>
      <mass value="0.0355"/>
      <inertia ixx="6.681573e-06" ixy="0" ixz="0" iyy="5.545573e-06" iyz="0" izz="3.502667e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01920" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0384"/></geometry>
    </collision>
  </link>
  <joint name="joint_2.0" type="revolute">
    <parent link="link_1.0"/>
    <child link="link_2.0"/>
    <origin xyz="0.0 0.0 0.054" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.174" upper="1.709" effort="15" velocity="7"/>
    <dynamics damping="8" friction="10"/>
  </joint>
  <link name="link_3.0">
    <inertial>
      <origin xyz="0.0 0.0 0.01335" rpy="0 0 0"/>
      <mass value="0.0096"/>
      <inertia ixx="1.197512e-06" ixy="0" ixz="0" iyy="8.903120e-07" iyz="0" izz="9.472000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0267"/></geometry>
    </collision>
  </link>
  <joint name="joint_3.0" type="revolute">
    <parent link="link_2.0"/>
    <child link="link_3.0"/>
    <origin xyz="0.0 0.0 0.0384" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.227" upper="1.618" effort="15" velocity="7"/>
    <dynamics damping="10" friction="12"/>
  </joint>
  <link name="link_4.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0082" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="1.044185e-06" ixy="0" ixz="0" iyy="6.633853e-07" iyz="0" izz="1.174133e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.00820" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0164"/></geometry>
    </collision>
  </link>
  <joint name="joint_4.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_4.0"/>
    <origin xyz="0.0 0.0 0.0007" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47" upper="0.47" effort="15" velocity="7"/>
    <dynamics damping="3" friction="10"/>
  </joint>
  <link name="link_5.0">
    <inertial>
      <origin xyz="0.0 0.0 0.027" rpy="0 0 0"/>
      <mass value="0.065"/>
      <inertia ixx="2.004167e-05" ixy="0" ixz="0" iyy="1.796167e-05" iyz="0" izz="6.413333e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.02700" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.054"/></geometry>
    </collision>
  </link>
  <joint name="joint_5.0" type="revolute">
    <parent link="link_4.0"/>
    <child link="link_5.0"/>
    <origin xyz="0.0 0.0 0.0164" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.196" upper="1.61" effort="15" velocity="7"/>
    <dynamics damping="3" friction="5"/>
  </joint>
  <link name="link_6.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0192" rpy="0 0 0"/>
      <mass value="0.0355"/>
      <inertia ixx="6.681573e-06" ixy="0" ixz="0" iyy="5.545573e-06" iyz="0" izz="3.502667e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01920" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0384"/></geometry>
    </collision>
  </link>
  <joint name="joint_6.0" type="revolute">
    <parent link="link_5.0"/>
    <child link="link_6.0"/>
    <origin xyz="0.0 0.0 0.054" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.174" upper="1.709" effort="15" velocity="7"/>
    <dynamics damping="8" friction="10"/>
  </joint>
  <link name="link_7.0">
    <inertial>
      <origin xyz="0.0 0.0 0.01335" rpy="0 0 0"/>
      <mass value="0.0096"/>
      <inertia ixx="1.197512e-06" ixy="0" ixz="0" iyy="8.903120e-07" iyz="0" izz="9.472000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0267"/></geometry>
    </collision>
  </link>
  <joint name="joint_7.0" type="revolute">
    <parent link="link_6.0"/>
    <child link="link_7.0"/>
    <origin xyz="0.0 0.0 0.0384" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.227" upper="1.618" effort="15" velocity="7"/>
    <dynamics damping="10" friction="12"/>
  </joint>
  <link name="link_8.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0082" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="1.044185e-06" ixy="0" ixz="0" iyy="6.633853e-07" iyz="0" izz="1.174133e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.00820" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0164"/></geometry>
    </collision>
  </link>
  <joint name="joint_8.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_8.0"/>
    <origin xyz="0.0 -0.0435 -0.001542" rpy="0.08726646255 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47" upper="0.47" effort="15" velocity="7"/>
    <dynamics damping="3" friction="10"/>
  </joint>
  <link name="link_9.0">
    <inertial>
      <origin xyz="0.0 0.0 0.027" rpy="0 0 0"/>
      <mass value="0.065"/>
      <inertia ixx="2.004167e-05" ixy="0" ixz="0" iyy="1.796167e-05" iyz="0" izz="6.413333e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.02700" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.054"/></geometry>
    </collision>
  </link>
  <joint name="joint_9.0" type="revolute">
    <parent link="link_8.0"/>
    <child link="link_9.0"/>
    <origin xyz="0.0 0.0 0.0164" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.196" upper="1.61" effort="15" velocity="7"/>
    <dynamics damping="3" friction="5"/>
  </joint>
  <link name="link_10.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0192" rpy="0 0 0"/>
      <mass value="0.0355"/>
      <inertia ixx="6.681573e-06" ixy="0" ixz="0" iyy="5.545573e-06" iyz="0" izz="3.502667e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01920" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0384"/></geometry>
    </collision>
  </link>
  <joint name="joint_10.0" type="revolute">
    <parent link="link_9.0"/>
    <child link="link_10.0"/>
    <origin xyz="0.0 0.0 0.054" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.174" upper="1.709" effort="15" velocity="7"/>
    <dynamics damping="8" friction="10"/>
  </joint>
  <link name="link_11.0">
    <inertial>
      <origin xyz="0.0 0.0 0.01335" rpy="0 0 0"/>
      <mass value="0.0096"/>
      <inertia ixx="1.197512e-06" ixy="0" ixz="0" iyy="8.903120e-07" iyz="0" izz="9.472000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0267"/></geometry>
    </collision>
  </link>
  <joint name="joint_11.0" type="revolute">
    <parent link="link_10.0"/>
    <child link="link_11.0"/>
    <origin xyz="0.0 0.0 0.0384" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.227" upper="1.618" effort="15" velocity="7"/>
    <dynamics damping="10" friction="12"/>
  </joint>
  <link name="link_12.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
      <mass value="0.0176"/>
      <inertia ixx="1.173333e-06" ixy="0" ixz="0" iyy="1.173333e-06" iyz="0" izz="1.173333e-06"/>
    </inertial>
  </link>
  <joint name="joint_12.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_12.0"/>
    <origin xyz="-0.0182 0.019333 -0.045987" rpy="0.0 -1.65806278845 -1.5707963259"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.263" upper="1.396" effort="15" velocity="7"/>
    <dynamics damping="3" friction="10"/>
  </joint>
  <link name="link_13.0">
    <inertial>
      <origin xyz="0.0 0.0 0.00885" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="1.088146e-06" ixy="0" ixz="0" iyy="7.073459e-07" iyz="0" izz="1.174133e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.00885" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0177"/></geometry>
    </collision>
  </link>
  <joint name="joint_13.0" type="revolute">
    <parent link="link_12.0"/>
    <child link="link_13.0"/>
    <origin xyz="-0.027 0.005 0.0399" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.105" upper="1.163" effort="15" velocity="7"/>
    <dynamics damping="3" friction="5"/>
  </joint>
  <link name="link_14.0">
    <inertial>
      <origin xyz="0.0 0.0 0.0257" rpy="0 0 0"/>
      <mass value="0.038"/>
      <inertia ixx="1.084887e-05" ixy="0" ixz="0" iyy="9.632873e-06" iyz="0" izz="3.749333e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.02570" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0514"/></geometry>
    </collision>
  </link>
  <joint name="joint_14.0" type="revolute">
    <parent link="link_13.0"/>
    <child link="link_14.0"/>
    <origin xyz="0.0 0.0 0.0177" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.189" upper="1.644" effort="15" velocity="7"/>
    <dynamics damping="3" friction="10"/>
  </joint>
  <link name="link_15.0">
    <inertial>
      <origin xyz="0.0 0.0 0.02115" rpy="0 0 0"/>
      <mass value="0.0388"/>
      <inertia ixx="8.320304e-06" ixy="0" ixz="0" iyy="7.078704e-06" iyz="0" izz="3.828267e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.02115" rpy="0 0 0"/>
      <geometry><box size="0.02 0.028 0.0423"/></geometry>
    </collision>
  </link>
  <joint name="joint_15.0" type="revolute">
    <parent link="link_14.0"/>
    <child link="link_15.0"/>
    <origin xyz="0.0 0.0 0.0514" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.162" upper="1.719" effort="15" velocity="7"/>
    <dynamics damping="3" friction="12"/>
  </joint>
  <link name="link_3.0_tip">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="9.676800e-07" ixy="0" ixz="0" iyy="9.676800e-07" iyz="0" izz="9.676800e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_3.0_tip" type="fixed">
    <parent link="link_3.0"/>
    <child link="link_3.0_tip"/>
    <origin xyz="0 0 0.0267" rpy="0 0 0"/>
  </joint>
  <link name="link_7.0_tip">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="9.676800e-07" ixy="0" ixz="0" iyy="9.676800e-07" iyz="0" izz="9.676800e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_7.0_tip" type="fixed">
    <parent link="link_7.0"/>
    <child link="link_7.0_tip"/>
    <origin xyz="0 0 0.0267" rpy="0 0 0"/>
  </joint>
  <link name="link_11.0_tip">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="9.676800e-07" ixy="0" ixz="0" iyy="9.676800e-07" iyz="0" izz="9.676800e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_11.0_tip" type="fixed">
    <parent link="link_11.0"/>
    <child link="link_11.0_tip"/>
    <origin xyz="0 0 0.0267" rpy="0 0 0"/>
  </joint>
  <link name="link_15.0_tip">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="9.676800e-07" ixy="0" ixz="0" iyy="9.676800e-07" iyz="0" izz="9.676800e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_15.0_tip" type="fixed">
    <parent link="link_15.0"/>
    <child link="link_15.0_tip"/>
    <origin xyz="0 0 0.0423" rpy="0 0 0"/>
  </joint>
</robot>
