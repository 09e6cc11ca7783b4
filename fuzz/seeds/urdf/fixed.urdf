<robot name="two">
  <link name="base"><visual><geometry><box size="1 1 1"/></geometry></visual></link>
  <link name="arm"/>
  <joint name="f" type="fixed"><parent link="base"/><child link="arm"/></joint>
</robot>
