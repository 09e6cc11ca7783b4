<?xml version="1.0"?>
<robot name="tiny">
  <material name="red"><color rgba="0.8 0.1 0.1 1"/></material>
  <link name="base">
    <visual><geometry><mesh filename="m.stl" scale="0.1 0.1 0.1"/></geometry><material name="red"/></visual>
    <visual><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><box size="0.1 0.1 0.1"/></geometry></visual>
  </link>
  <link name="arm">
    <visual><geometry><mesh filename="package://pkg/m.obj"/></geometry></visual>
    <visual><geometry><cylinder radius="0.02" length="0.2"/></geometry></visual>
  </link>
  <link name="hand">
    <visual><geometry><mesh filename="file://m.dae"/></geometry></visual>
  </link>
  <link name="finger"><visual><geometry><sphere radius="0.01"/></geometry></visual></link>
  <link name="finger2"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/>
    <origin xyz="0 0 0.1" rpy="0 0.1 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="continuous">
    <parent link="arm"/><child link="hand"/><origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="hand"/><child link="finger"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.04" effort="1" velocity="1"/>
  </joint>
  <joint name="j4" type="prismatic">
    <parent link="hand"/><child link="finger2"/><axis xyz="-1 0 0"/>
    <limit lower="0" upper="0.04" effort="1" velocity="1"/>
    <mimic joint="j3" multiplier="1" offset="0"/>
  </joint>
</robot>
