<!--
  Half-cheetah of XSRL ("HalfCheetahBulletEnv" of bullet_envs), written for xsrl-jax.

  Facts (shared spec, sections 2.1-2.6 and 13):
  - bodies, geoms and joint axes of bullet_envs' half_cheetah.xml; its geom orientations are written there as
    axis-angle values in radians (.87, -3.8, -2.03, -.27, .52, -.6, -.6), which PyBullet reads as radians; this file
    says angle="radian" so that MuJoCo reads the very same numbers the same way;
  - joint ranges are bullet_envs' (degrees there): bthigh [-30, 60], bshin [-50, 50], bfoot [-23, 45],
    fthigh [-57, 40], fshin [-70, 50], ffoot [-28, 28], here in radians;
  - actuation: torque_j = 0.9 * power_coef_j * clip(a_j, -1, 1), power_coef = 120, 90, 60, 140, 60, 30
    (the MJCF gears of the original are ignored by its robot class), i.e. gears 108, 81, 54, 126, 54, 27;
  - masses and inertias are the ones PyBullet 3.2.7 computes when it loads the original file: density 1000, no
    settotalmass, the two <inertial mass="10"/> of the feet honoured, inertial frames at the body origins;
    PyBullet ignores the MJCF joint stiffness, damping and armature, so they are 0 here;
  - friction: body geoms 0.4, the original's floor (plane_stadium.sdf) 0.8; Bullet multiplies the two (0.32),
    MuJoCo would take the max, so the floor has priority and carries the product;
  - one physics step = 0.0165 s in 4 sub-steps (timestep 0.004125); gravity 9.8; the torso starts at z = 0.7.
  Self-collisions: the original enables them between non-parent links; here, as in the MuJoCo cheetah, only the
  floor collides with the body (the back and front legs practically never touch).
-->
<mujoco model="xsrl_cheetah">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.004125" gravity="0 0 -9.8" integrator="Euler" iterations="4" ls_iterations="8"/>
  <default>
    <joint armature="0" damping="0" stiffness="0" limited="true"/>
    <geom contype="1" conaffinity="0" condim="3" friction="0.4 0.1 0.1" rgba="0.85 0.85 0.85 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <asset>
    <texture name="checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.678 0.780 0.937" width="64" height="64"/>
    <material name="floor" texture="checker" texrepeat="0.5 0.5" texuniform="true"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" pos="0 0 0" material="floor" rgba="1 1 1 1"
          contype="1" conaffinity="1" friction="0.32 0.1 0.1" priority="1"/>
    <!-- camera of the original: eye = (x_torso, y_torso - 2, 1.0), looking along +y, fov 60; the env moves it with the torso -->
    <camera name="track" pos="0 -2 1.0" xyaxes="1 0 0 0 0 1" fovy="60"/>
    <body name="torso" pos="0 0 0.7">
      <joint name="rootx" type="slide" axis="1 0 0" pos="0 0 0" limited="false"/>
      <joint name="rootz" type="slide" axis="0 0 1" pos="0 0 0" limited="false"/>
      <joint name="rooty" type="hinge" axis="0 1 0" pos="0 0 0" limited="false"/>
      <inertial pos="0 0 0" mass="9.45733336" diaginertia="0.11850955 1.56463492 1.49275633"/>
      <geom name="torso" type="capsule" fromto="-.5 0 0 .5 0 0" size="0.046"/>
      <geom name="head" type="capsule" pos=".6 0 .1" axisangle="0 1 0 .87" size="0.046 .15"/>
      <body name="bthigh" pos="-.5 0 0">
        <joint name="bthigh" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.523598776 1.047197551"/>
        <inertial pos="0 0 0" mass="2.33552695" diaginertia="0.02665297 0.04328921 0.01993089"/>
        <geom name="bthigh" type="capsule" pos=".1 0 -.13" axisangle="0 1 0 -3.8" size="0.046 .145"/>
        <body name="bshin" pos=".16 0 -.25">
          <joint name="bshin" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.872664626 0.872664626"/>
          <inertial pos="0 0 0" mass="2.40200319" diaginertia="0.01483462 0.04392533 0.03247913"/>
          <geom name="bshin" type="capsule" pos="-.14 0 -.07" axisangle="0 1 0 -2.03" size="0.046 .15"/>
          <body name="bfoot" pos="-.28 0 -.14">
            <joint name="bfoot" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.401425728 0.785398163"/>
            <inertial pos="0 0 0" mass="10" diaginertia="0.07927708 0.09446024 0.02928982"/>
            <geom name="bfoot" type="capsule" pos=".03 0 -.097" axisangle="0 1 0 -.27" size="0.046 .094"/>
          </body>
        </body>
      </body>
      <body name="fthigh" pos=".5 0 0">
        <joint name="fthigh" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.994837674 0.698131701"/>
        <inertial pos="0 0 0" mass="2.17598438" diaginertia="0.02456676 0.03507620 0.01357902"/>
        <geom name="fthigh" type="capsule" pos="-.07 0 -.12" axisangle="0 1 0 .52" size="0.046 .133"/>
        <body name="fshin" pos="-.14 0 -.24">
          <joint name="fshin" type="hinge" axis="0 1 0" pos="0 0 0" range="-1.221730476 0.872664626"/>
          <inertial pos="0 0 0" mass="1.81701341" diaginertia="0.01516928 0.02316912 0.01056305"/>
          <geom name="fshin" type="capsule" pos=".065 0 -.09" axisangle="0 1 0 -.6" size="0.046 .106"/>
          <body name="ffoot" pos=".13 0 -.18">
            <joint name="ffoot" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.488692191 0.488692191"/>
            <inertial pos="0 0 0" mass="10" diaginertia="0.05643310 0.08506240 0.04273598"/>
            <geom name="ffoot" type="capsule" pos=".045 0 -.07" axisangle="0 1 0 -.6" size="0.046 .07"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="bthigh" joint="bthigh" gear="108"/>
    <motor name="bshin" joint="bshin" gear="81"/>
    <motor name="bfoot" joint="bfoot" gear="54"/>
    <motor name="fthigh" joint="fthigh" gear="126"/>
    <motor name="fshin" joint="fshin" gear="54"/>
    <motor name="ffoot" joint="ffoot" gear="27"/>
  </actuator>
</mujoco>
