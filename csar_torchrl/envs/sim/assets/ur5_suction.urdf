<?xml version="1.0"?>
<robot name="ur5_suction">
  <link name="base_link">
    <inertial><mass value="4.0"/><origin xyz="0 0 0.03"/><inertia ixx="0.006825" ixy="0" ixz="0" iyy="0.006825" iyz="0" izz="0.01125"/></inertial>
    <visual><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.075" length="0.06"/></geometry><material name="mbase"><color rgba="0.7 0.7 0.7 1"/></material></visual>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="150.0" velocity="3.15"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="link1">
    <inertial><mass value="3.7"/><origin xyz="0 0 0.0445795"/><inertia ixx="0.00578104" ixy="0" ixz="0" iyy="0.00578104" iyz="0" izz="0.00666"/></inertial>
    <visual><origin xyz="0 0 0.0445795" rpy="0 0 0"/><geometry><cylinder radius="0.048" length="0.089159"/></geometry><material name="m0.7 0.7 0.7 1"><color rgba="0.7 0.7 0.7 1"/></material></visual>
    <collision><origin xyz="0 0 0.0445795" rpy="0 0 0"/><geometry><cylinder radius="0.048" length="0.089159"/></geometry></collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.089159" rpy="1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="150.0" velocity="3.15"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="link2">
    <inertial><mass value="8.393"/><origin xyz="-0.2125 0 0"/><inertia ixx="0.132451" ixy="0" ixz="0" iyy="0.132451" iyz="0" izz="0.012237"/></inertial>
    <visual><origin xyz="-0.2125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.0432" length="0.425"/></geometry><material name="m0.3 0.45 0.7 1"><color rgba="0.3 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="-0.2125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.0432" length="0.425"/></geometry></collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="150.0" velocity="3.15"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="link3">
    <inertial><mass value="2.275"/><origin xyz="-0.196125 0 0"/><inertia ixx="0.030321" ixy="0" ixz="0" iyy="0.030321" iyz="0" izz="0.00230344"/></inertial>
    <visual><origin xyz="-0.196125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.036" length="0.39225"/></geometry><material name="m0.7 0.7 0.7 1"><color rgba="0.7 0.7 0.7 1"/></material></visual>
    <collision><origin xyz="-0.196125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.036" length="0.39225"/></geometry></collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="28.0" velocity="3.15"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="link4">
    <inertial><mass value="1.219"/><origin xyz="0 0 0.054575"/><inertia ixx="0.00169784" ixy="0" ixz="0" iyy="0.00169784" iyz="0" izz="0.0009752"/></inertial>
    <visual><origin xyz="0 0 0.054575" rpy="0 0 0"/><geometry><cylinder radius="0.032" length="0.10915"/></geometry><material name="m0.3 0.45 0.7 1"><color rgba="0.3 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="0 0 0.054575" rpy="0 0 0"/><geometry><cylinder radius="0.032" length="0.10915"/></geometry></collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0.10915" rpy="1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="28.0" velocity="3.15"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="link5">
    <inertial><mass value="1.219"/><origin xyz="0 0 0.047325"/><inertia ixx="0.00139765" ixy="0" ixz="0" iyy="0.00139765" iyz="0" izz="0.0009752"/></inertial>
    <visual><origin xyz="0 0 0.047325" rpy="0 0 0"/><geometry><cylinder radius="0.032" length="0.09465"/></geometry><material name="m0.7 0.7 0.7 1"><color rgba="0.7 0.7 0.7 1"/></material></visual>
    <collision><origin xyz="0 0 0.047325" rpy="0 0 0"/><geometry><cylinder radius="0.032" length="0.09465"/></geometry></collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.09465" rpy="-1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="28.0" velocity="3.15"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="link6">
    <inertial><mass value="0.1879"/><origin xyz="0 0 0.04115"/><inertia ixx="0.000163603" ixy="0" ixz="0" iyy="0.000163603" iyz="0" izz="0.000115089"/></inertial>
    <visual><origin xyz="0 0 0.04115" rpy="0 0 0"/><geometry><cylinder radius="0.028000000000000004" length="0.0823"/></geometry><material name="m0.3 0.45 0.7 1"><color rgba="0.3 0.45 0.7 1"/></material></visual>
    <collision><origin xyz="0 0 0.04115" rpy="0 0 0"/><geometry><cylinder radius="0.028000000000000004" length="0.0823"/></geometry></collision>
  </link>
  <joint name="flange_joint" type="fixed">
    <parent link="link6"/><child link="suction_cup"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>
  </joint>
  <link name="suction_cup">
    <inertial><mass value="0.1"/><origin xyz="0 0 0.035"/><inertia ixx="4.33333e-05" ixy="0" ixz="0" iyy="4.33333e-05" iyz="0" izz="5e-06"/></inertial>
    <visual><origin xyz="0 0 0.025"/><geometry><cylinder radius="0.008" length="0.05"/></geometry><material name="mstem"><color rgba="0.7 0.7 0.7 1"/></material></visual>
    <visual><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.012" length="0.02"/></geometry><material name="mcup"><color rgba="0.1 0.1 0.1 1"/></material></visual>
    <collision><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.012" length="0.02"/></geometry></collision>
  </link>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="suction_cup"/><child link="tool_tip"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
  </joint>
  <link name="tool_tip">
    <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
</robot>
