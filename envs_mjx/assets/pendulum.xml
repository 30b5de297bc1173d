<!--
  Cart-pole swing-up of XSRL ("InvertedPendulumSwingupBulletEnv" of bullet_envs), written for xsrl-jax.

  Facts (shared spec, sections 2.1-2.6 and 13):
  - rail and cart at z = 1.1 (bullet_envs variant; pip pybullet_data has z = 0);
  - slider limited to [-1, 1], hinge unlimited (hinge = 0 is upright; the pole hangs at hinge = pi);
  - actuation: slider force = 100 * clip(a, -1, 1) (PyBullet torque control; the hinge motor is off);
  - gravity 9.8, one physics step = 0.0165 s, no contacts (contype 0);
  - masses and inertias are the ones PyBullet 3.2.7 computes when it loads the original file (density 1000,
    inertial frame at the link origin for the cart, at the pole centre for the pole); PyBullet ignores the
    MJCF joint damping, so damping is 0 here too.
  One file, read by MuJoCo/MJX here and by PyBullet in envs_bullet: radians, explicit inertials, fromto/quat only.
-->
<mujoco model="xsrl_pendulum">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.0165" gravity="0 0 -9.8" integrator="Euler"/>
  <default>
    <joint armature="0" damping="0" limited="true"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1" rgba="0.85 0.85 0.85 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <asset>
    <!-- the floor of the original: plane_stadium.sdf, checker of 1 m cells, light blue (173,199,239) / white -->
    <texture name="checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.678 0.780 0.937" width="64" height="64"/>
    <material name="floor" texture="checker" texrepeat="0.5 0.5" texuniform="true"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" pos="0 0 0" material="floor" rgba="1 1 1 1"/>
    <!-- camera of the original: eye = (x_cart, -1.5, 1.0), looking along +y, fov 60; the env moves it with the cart -->
    <camera name="track" pos="0 -1.5 1.0" xyaxes="1 0 0 0 0 1" fovy="60"/>
    <geom name="rail" type="capsule" pos="0 0 1.1" quat="0.707 0 0.707 0" size="0.02 1"/>
    <body name="cart" pos="0 0 1.1">
      <joint name="slider" type="slide" axis="1 0 0" pos="0 0 0" range="-1 1"/>
      <inertial pos="0 0 0" mass="10.471976" diaginertia="0.06981318 0.17453294 0.17453294"/>
      <geom name="cart" type="capsule" pos="0 0 0" quat="0.707 0 0.707 0" size="0.1 0.1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" pos="0 0 0" limited="false"/>
        <inertial pos="0.0005 0 0.3" mass="5.018592" diaginertia="0.26639020 0.26653950 0.02665081"/>
        <geom name="cpole" type="capsule" fromto="0 0 0 0.001 0 0.6" size="0.049"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="100"/>
  </actuator>
</mujoco>
