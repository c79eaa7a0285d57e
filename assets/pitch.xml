<!-- The soccer pitch: x in [-1.2, 1.2], y in [-0.8, 0.8], a goal mouth of width 0.5 centred on each
     end wall. Red defends x = -1.2, blue defends x = +1.2. Walls are geoms (drawn, and collidable in
     the bench's "mjx" contact mode); by default swarm_mjx.contact applies them as stiff springs. -->
<mujoco model="pitch">
  <option gravity="0 0 0"/>
  <visual>
    <global offwidth="1280" offheight="1280"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4"/>
  </visual>
  <default>
    <default class="wall">
      <geom type="box" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0" condim="1"/>
    </default>
  </default>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="1.6 1.1 0.1" rgba="0.35 0.6 0.35 1" contype="0" conaffinity="0"/>
    <geom name="centre_line" type="box" size="0.005 0.8 0.001" pos="0 0 0.001" rgba="1 1 1 1" contype="0" conaffinity="0"/>
    <!-- side walls (outer faces; the inner faces are at y = +-0.8) -->
    <geom name="wall_top" class="wall" size="1.25 0.05 0.06" pos="0 0.85 0.06"/>
    <geom name="wall_bottom" class="wall" size="1.25 0.05 0.06" pos="0 -0.85 0.06"/>
    <!-- end walls, split around the goal mouth |y| < 0.25; inner faces at x = +-1.2 -->
    <geom name="wall_red_top" class="wall" size="0.05 0.275 0.06" pos="-1.25 0.525 0.06"/>
    <geom name="wall_red_bottom" class="wall" size="0.05 0.275 0.06" pos="-1.25 -0.525 0.06"/>
    <geom name="wall_blue_top" class="wall" size="0.05 0.275 0.06" pos="1.25 0.525 0.06"/>
    <geom name="wall_blue_bottom" class="wall" size="0.05 0.275 0.06" pos="1.25 -0.525 0.06"/>
    <!-- the goals, drawn behind each mouth in the defending team's colour -->
    <geom name="goal_red" type="box" size="0.08 0.25 0.002" pos="-1.28 0 0.002" rgba="0.9 0.2 0.2 0.8" contype="0" conaffinity="0"/>
    <geom name="goal_blue" type="box" size="0.08 0.25 0.002" pos="1.28 0 0.002" rgba="0.2 0.35 0.9 0.8" contype="0" conaffinity="0"/>
    <site name="goal_red" pos="-1.2 0 0" size="0.01"/>
    <site name="goal_blue" pos="1.2 0 0" size="0.01"/>
    <camera name="top" pos="0 0 3.4" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>
</mujoco>
