<?xml version="1.0" ?>
<!-- Kinematics-only copy of a public URDF, a test oracle for kinsens (tests/test_urdf_oracle.py).
     Source: github.com/ros-industrial/abb, file abb_irb2400_support/urdf/irb2400.urdf, commit 77db19bdb098f50d9569d1cab03ee657627e934e.
     Licence: Apache-2.0 (declared in abb_irb2400_support/package.xml; the repository ships no licence text, so the standard text is given); text in LICENSE.ros-industrial-abb.txt beside this file.
     Modified: the <visual>, <collision>, <inertial> elements and the comments were removed.
     Every <link> and <joint> element is otherwise as published; no number was changed. -->
<robot name="abb_irb2400" xmlns:xacro="http://ros.org/wiki/xacro">
  <link name="base_link">
  </link>
  <link name="link_1">
  </link>
  <link name="link_2">
  </link>
  <link name="link_3">
  </link>
  <link name="link_4">
  </link>
  <link name="link_5">
  </link>
  <link name="link_6">
  </link>
  <link name="tool0"/>
  <joint name="joint_1" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <parent link="base_link"/>
    <child link="link_1"/>
    <axis xyz="0 0 1"/>
    <limit effort="0" lower="-3.1416" upper="3.1416" velocity="2.618"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin rpy="0 0 0" xyz="0.1 0 0.615"/>
    <parent link="link_1"/>
    <child link="link_2"/>
    <axis xyz="0 1 0"/>
    <limit effort="0" lower="-1.7453" upper="1.9199" velocity="2.618"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 0.705"/>
    <parent link="link_2"/>
    <child link="link_3"/>
    <axis xyz="0 1 0"/>
    <limit effort="0" lower="-1.0472" upper="1.1345" velocity="2.618"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <origin rpy="0 0 0" xyz="0.258 0 0.135"/>
    <parent link="link_3"/>
    <child link="link_4"/>
    <axis xyz="1 0 0"/>
    <limit effort="0" lower="-3.49" upper="3.49" velocity="6.2832"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <origin rpy="0 0 0" xyz="0.497 0 0"/>
    <parent link="link_4"/>
    <child link="link_5"/>
    <axis xyz="0 1 0"/>
    <limit effort="0" lower="-2.0944" upper="2.0944" velocity="6.2832"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <origin rpy="0 0 0" xyz="0.085 0 0"/>
    <parent link="link_5"/>
    <child link="link_6"/>
    <axis xyz="1 0 0"/>
    <limit effort="0" lower="-6.9813" upper="6.9813" velocity="7.854"/>
  </joint>
  <joint name="joint_6-tool0" type="fixed">
    <parent link="link_6"/>
    <child link="tool0"/>
    <origin rpy="0 1.57079632679 0" xyz="0 0 0"/>
  </joint>
  <link name="base"/>
  <joint name="base_link-base" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <parent link="base_link"/>
    <child link="base"/>
  </joint>
</robot>
