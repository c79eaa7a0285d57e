<!-- A landmark: a mocap body carrying a site, so its position is per-episode state
     (MjData.mocap_pos) and it never collides. -->
<mujoco model="landmark">
  <worldbody>
    <body name="landmark" mocap="true">
      <site name="site" type="cylinder" size="0.03 0.002" rgba="0.05 0.05 0.05 1"/>
    </body>
  </worldbody>
</mujoco>
