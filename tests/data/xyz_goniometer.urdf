<?xml version="1.0"?>
<!-- an XYZ stage with a goniometer and a rotary table, written for the tests -->
<robot name="xyz_gonio">
  <link name="base"/>
  <link name="x_carriage"/>
  <link name="y_carriage"/>
  <link name="z_carriage"/>
  <link name="gonio_mount"/>
  <link name="gonio_cradle"/>
  <link name="rotary"/>
  <link name="sample"/>
  <joint name="x" type="prismatic">
    <parent link="base"/><child link="x_carriage"/>
    <origin xyz="0 0 0.02"/>
    <limit lower="0" upper="0.4" effort="10" velocity="0.1"/>
  </joint>
  <joint name="y" type="prismatic">
    <parent link="x_carriage"/><child link="y_carriage"/>
    <origin xyz="0 0 0.03"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.2" effort="10" velocity="0.1"/>
  </joint>
  <joint name="z" type="prismatic">
    <parent link="y_carriage"/><child link="z_carriage"/>
    <origin xyz="0 0 0.04"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.05" effort="10" velocity="0.1"/>
  </joint>
  <joint name="mount" type="fixed">
    <parent link="z_carriage"/><child link="gonio_mount"/>
    <origin xyz="0 0 0.035" rpy="0 0 1.5707963267948966"/>
  </joint>
  <joint name="tilt" type="revolute">
    <parent link="gonio_mount"/><child link="gonio_cradle"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.349" upper="0.349" effort="1" velocity="0.1"/>
  </joint>
  <joint name="rot" type="continuous">
    <parent link="gonio_cradle"/><child link="rotary"/>
    <origin xyz="0 0 0.025"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="sample_holder" type="fixed">
    <parent link="rotary"/><child link="sample"/>
    <origin xyz="0.001 0 0.05" rpy="0.1 0 0"/>
  </joint>
</robot>
