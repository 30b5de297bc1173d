<!-- The TurtleBot maze of XSRL (spec 1.2): a U of 1.5 m wide corridors, walls as boxes (visual size L x 0.1 x 1.0,
     centred at z = 0), the checkered floor at z = 0. The robot is kinematic and never seen by its own camera
     (spec 1.1), so it is only a marker (alpha 0, not drawn). Nothing here is simulated: no contacts, no dynamics. -->
<mujoco model="turtlebot_maze">
  <compiler angle="radian"/>
  <option timestep="0.0165"/>
  <asset>
    <material name="floor" rgba="1 1 1 1"/>
  </asset>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" material="floor" rgba="1 1 1 1"/>
    <!-- name, centre, yaw and colour as the original's list self.walls (spec 1.2); the last is the distractor -->
    <geom name="wall_left" type="box" size="3.0 0.05 0.5" pos="3.0 0.0 0" euler="0 0 0" rgba="0.98824 0.81176 0.01176 1"/>
    <geom name="wall_bottom" type="box" size="0.75 0.05 0.5" pos="1.5 2.25 0" euler="0 0 1.5707963267948966" rgba="0.01176 0.53333 0.98824 1"/>
    <geom name="wall_right" type="box" size="3.0 0.05 0.5" pos="3.0 4.5 0" euler="0 0 0" rgba="0.01176 0.98824 0.13333 1"/>
    <geom name="wall_top" type="box" size="2.25 0.05 0.5" pos="0.0 2.25 0" euler="0 0 1.5707963267948966" rgba="0.61569 0.01176 0.98824 1"/>
    <geom name="wall_inLeft" type="box" size="2.25 0.05 0.5" pos="3.75 1.5 0" euler="0 0 0" rgba="0.01176 0.53333 0.98824 1"/>
    <geom name="wall_inRight" type="box" size="2.25 0.05 0.5" pos="3.75 3.0 0" euler="0 0 0" rgba="0.01176 0.53333 0.98824 1"/>
    <geom name="wall_bottomLeft" type="box" size="0.75 0.05 0.5" pos="6.0 0.75 0" euler="0 0 1.5707963267948966" rgba="0.01176 0.98824 0.13333 1"/>
    <geom name="wall_bottomRight" type="box" size="0.75 0.05 0.5" pos="6.0 3.75 0" euler="0 0 1.5707963267948966" rgba="0.98824 0.81176 0.01176 1"/>
    <body name="robot" mocap="true" pos="5.25 3.75 0">
      <geom name="robot" type="cylinder" size="0.2 0.1" pos="0 0 0.1" rgba="1 1 1 0"/>
    </body>
  </worldbody>
</mujoco>
