<!--
  cpgjax planar biped: the sagittal-plane model of Pina Filho & Dutra (femur and tibia 0.37 m,
  foot 0.11 m) with a trunk (head, arms and trunk, "HAT").

  Segment masses, centres of mass and radii of gyration are Winter's anthropometric table
  (D. A. Winter, Biomechanics and Motor Control of Human Movement, 4th ed., Wiley 2009, Table 4.1)
  for a body of 50 kg whose height, 1.51 m, gives the paper's 0.37 m thigh at Winter's
  0.245 H (HAT length 0.288 H = 0.435 m):

    segment  mass/M  com/length (from proximal)  gyration/length  mass kg  inertia kg m^2
    HAT      0.678   0.626                       0.496            33.90    1.580
    thigh    0.100   0.433                       0.323             5.00    0.0714
    leg      0.0465  0.433                       0.302             2.325   0.0290
    foot     0.0145  0.50                        0.475             0.725   0.00198

  The feet are rigid, perpendicular to the shank, from the ankle forward (the paper's Fig. 10);
  each carries a heel and a toe sphere, the only geoms that collide (with the floor). Joint angles
  (radians): the root pitch is the trunk's lean, forward positive; a hip is the thigh's flexion
  relative to the trunk, forward positive; a knee is flexion (the shank swinging back); an ankle is
  dorsiflexion (toes up). cpgjax.biped.model documents the solver settings and what each bought.
-->
<mujoco model="cpgjax planar biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" iterations="3" ls_iterations="6" solver="Newton" cone="pyramidal" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>
  <size nconmax="8"/>
  <default>
    <joint type="hinge" armature="0.02" damping="0.1" limited="true"/>
    <geom contype="0" conaffinity="0" density="0" rgba="0.55 0.6 0.7 1"/>
    <motor ctrllimited="true"/>
    <default class="sole">
      <geom type="sphere" size="0.025" contype="1" conaffinity="0" friction="1.0 0.005 0.0001" rgba="0.3 0.3 0.3 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" rgba="0.85 0.85 0.8 1"/>
    <body name="trunk" pos="0 0 0.81">
      <joint name="root_x" type="slide" axis="1 0 0" limited="false" armature="0" damping="0"/>
      <joint name="root_z" type="slide" axis="0 0 1" limited="false" armature="0" damping="0"/>
      <joint name="root_pitch" axis="0 1 0" limited="false" armature="0" damping="0"/>
      <inertial pos="0 0 0.272" mass="33.9" diaginertia="1.58 1.58 0.1"/>
      <geom name="trunk" type="capsule" fromto="0 0 0.05 0 0 0.435" size="0.07"/>
      <body name="thigh_a">
        <joint name="hip_a" axis="0 -1 0" range="-0.8 1.6"/>
        <inertial pos="0 0 -0.160" mass="5.0" diaginertia="0.0714 0.0714 0.01"/>
        <geom name="thigh_a" type="capsule" fromto="0 0 0 0 0 -0.37" size="0.045"/>
        <body name="shank_a" pos="0 0 -0.37">
          <joint name="knee_a" axis="0 1 0" range="-0.05 2.4"/>
          <inertial pos="0 0 -0.160" mass="2.325" diaginertia="0.029 0.029 0.004"/>
          <geom name="shank_a" type="capsule" fromto="0 0 0 0 0 -0.37" size="0.035"/>
          <body name="foot_a" pos="0 0 -0.37">
            <joint name="ankle_a" axis="0 -1 0" range="-0.8 0.6"/>
            <inertial pos="0.055 0 -0.045" mass="0.725" diaginertia="0.00198 0.00198 0.0005"/>
            <geom name="heel_a" class="sole" pos="0 0 -0.045"/>
            <geom name="toe_a" class="sole" pos="0.11 0 -0.045"/>
            <site name="sole_a" type="box" pos="0.055 0 -0.045" size="0.09 0.05 0.04"/>
          </body>
        </body>
      </body>
      <body name="thigh_b">
        <joint name="hip_b" axis="0 -1 0" range="-0.8 1.6"/>
        <inertial pos="0 0 -0.160" mass="5.0" diaginertia="0.0714 0.0714 0.01"/>
        <geom name="thigh_b" type="capsule" fromto="0 0 0 0 0 -0.37" size="0.045"/>
        <body name="shank_b" pos="0 0 -0.37">
          <joint name="knee_b" axis="0 1 0" range="-0.05 2.4"/>
          <inertial pos="0 0 -0.160" mass="2.325" diaginertia="0.029 0.029 0.004"/>
          <geom name="shank_b" type="capsule" fromto="0 0 0 0 0 -0.37" size="0.035"/>
          <body name="foot_b" pos="0 0 -0.37">
            <joint name="ankle_b" axis="0 -1 0" range="-0.8 0.6"/>
            <inertial pos="0.055 0 -0.045" mass="0.725" diaginertia="0.00198 0.00198 0.0005"/>
            <geom name="heel_b" class="sole" pos="0 0 -0.045"/>
            <geom name="toe_b" class="sole" pos="0.11 0 -0.045"/>
            <site name="sole_b" type="box" pos="0.055 0 -0.045" size="0.09 0.05 0.04"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <sensor>
    <touch name="touch_a" site="sole_a"/>
    <touch name="touch_b" site="sole_b"/>
  </sensor>
  <actuator>
    <motor name="hip_a" joint="hip_a" ctrlrange="-200 200"/>
    <motor name="knee_a" joint="knee_a" ctrlrange="-200 200"/>
    <motor name="ankle_a" joint="ankle_a" ctrlrange="-120 120"/>
    <motor name="hip_b" joint="hip_b" ctrlrange="-200 200"/>
    <motor name="knee_b" joint="knee_b" ctrlrange="-200 200"/>
    <motor name="ankle_b" joint="ankle_b" ctrlrange="-120 120"/>
  </actuator>
</mujoco>
