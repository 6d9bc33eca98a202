<?xml version="1.0"?>
<!-- a 6R arm with fixed joints and rpy offsets, written for the tests -->
<robot name="arm6r">
  <link name="world"/>
  <link name="base_link"/>
  <link name="l1"/><link name="l2"/><link name="l3"/><link name="l3b"/><link name="l4"/><link name="l5"/><link name="l6"/>
  <link name="flange"/><link name="tcp"/>
  <joint name="world_to_base" type="fixed">
    <parent link="world"/><child link="base_link"/>
    <origin xyz="0.1 -0.2 0.05" rpy="0 0 0.3"/>
  </joint>
  <joint name="shoulder_pan" type="revolute">
    <parent link="base_link"/><child link="l1"/>
    <origin xyz="0 0 0.1625" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>
  </joint>
  <joint name="shoulder_lift" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.138 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0 -0.131 0.425" rpy="0.2 -0.1 0.05"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>
  </joint>
  <joint name="elbow_cover" type="fixed">
    <parent link="l3"/><child link="l3b"/>
    <origin xyz="0 0 0.2" rpy="0.3 0 0"/>
  </joint>
  <joint name="wrist_1" type="revolute">
    <parent link="l3b"/><child link="l4"/>
    <origin xyz="0 0 0.1922" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>
  </joint>
  <joint name="wrist_2" type="revolute">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>
  </joint>
  <joint name="wrist-3" type="revolute">
    <parent link="l5"/><child link="l6"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/>
  </joint>
  <joint name="flange_fix" type="fixed">
    <parent link="l6"/><child link="flange"/>
    <origin xyz="0 0.0823 0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <joint name="tcp_fix" type="fixed">
    <parent link="flange"/><child link="tcp"/>
    <origin xyz="0 0 0.15" rpy="0 0.25 0"/>
  </joint>
</robot>
