<?xml version="1.0"?>
<!-- A four-joint arm on a linear rail: a prismatic carriage along the base x axis, then a
     turret (yaw about z), shoulder, elbow and wrist (pitch about y); the tool sits on the
     wrist link (tests/data/rail_arm.toml, tests/test_prismatic.py). -->
<robot name="rail_arm">
  <link name="rail_base">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="10.0"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.5"/></inertial>
  </link>
  <link name="carriage">
    <inertial><origin rpy="0 0 0" xyz="0.01 0 0.03"/><mass value="3.0"/>
      <inertia ixx="0.012" ixy="0" ixz="0" iyy="0.015" iyz="0" izz="0.02"/></inertial>
  </link>
  <link name="turret">
    <inertial><origin rpy="0 0 0" xyz="0 0.005 0.05"/><mass value="1.5"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.003"/></inertial>
  </link>
  <link name="upper_arm">
    <inertial><origin rpy="0 0 0" xyz="0.01 0 0.15"/><mass value="1.2"/>
      <inertia ixx="0.011" ixy="0" ixz="0.0002" iyy="0.011" iyz="0" izz="0.0015"/></inertial>
  </link>
  <link name="forearm">
    <inertial><origin rpy="0 0 0" xyz="0 -0.01 0.12"/><mass value="0.8"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0.0001" izz="0.0008"/></inertial>
  </link>
  <link name="wrist">
    <inertial><origin rpy="0 0 0" xyz="0 0 0.03"/><mass value="0.3"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0002"/></inertial>
  </link>
  <link name="flange"/>

  <joint name="rail" type="prismatic">
    <parent link="rail_base"/><child link="carriage"/>
    <origin rpy="0 0 0" xyz="0 0 0.1"/><axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" effort="200" velocity="0.5"/>
  </joint>
  <joint name="turret_yaw" type="revolute">
    <parent link="carriage"/><child link="turret"/>
    <origin rpy="0 0 0" xyz="0 0 0.08"/><axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="60" velocity="2.0"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="turret"/><child link="upper_arm"/>
    <origin rpy="0 0 0" xyz="0 0 0.12"/><axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="60" velocity="2.0"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin rpy="0 0 0" xyz="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="30" velocity="2.5"/>
  </joint>
  <joint name="wrist_pitch" type="revolute">
    <parent link="forearm"/><child link="wrist"/>
    <origin rpy="0 0 0" xyz="0 0 0.25"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="3.0"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="wrist"/><child link="flange"/>
    <origin rpy="0 0 0" xyz="0 0 0.06"/>
  </joint>
</robot>
