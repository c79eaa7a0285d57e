<!-- One swarm agent: a planar point mass on two slide joints, driven by two force motors.
     Force 5 N against joint damping 2.5 N.s/m gives MAPE's terminal speed of 2 m/s.
     The collision bits are off: agents collide through swarm_mjx.contact (applied identically
     on MJX and CPU MuJoCo); the bench's "mjx" contact mode turns them on. -->
<mujoco model="agent">
  <worldbody>
    <body name="agent">
      <joint name="x" type="slide" axis="1 0 0" damping="2.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="2.5"/>
      <geom name="body" type="sphere" size="0.05" mass="1" rgba="0.55 0.45 0.85 1"
            contype="0" conaffinity="0" condim="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="5" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="y" gear="5" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
