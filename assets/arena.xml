<!-- The open arena of coverage and formation: a floor, light and a top-down camera.
     Physics options are set by swarm_mjx.scenes.compose from the scene config. -->
<mujoco model="arena">
  <option gravity="0 0 0"/>
  <visual>
    <global offwidth="1280" offheight="1280"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.93 0.93 0.93" rgb2="0.86 0.86 0.86"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="10 10"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="floor" contype="0" conaffinity="0"/>
    <camera name="top" pos="0 0 4.2" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>
</mujoco>
