<!-- The soccer ball: a lighter, less damped planar sphere on two slide joints. -->
<mujoco model="ball">
  <worldbody>
    <body name="ball">
      <joint name="x" type="slide" axis="1 0 0" damping="0.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.5"/>
      <geom name="body" type="sphere" size="0.08" mass="0.5" rgba="0.1 0.1 0.1 1"
            contype="0" conaffinity="0" condim="1"/>
    </body>
  </worldbody>
</mujoco>
