<!--
  urbansim quadrotor: a 1 m class X-configuration multirotor.

  This file is the single source of truth for the vehicle. `urbansim.vehicle.VehicleParams`
  is read from it (mass and inertia from the compiled body, rotor layout from the rotor
  sites, rotor constants from the <custom> numerics), so the two cannot disagree.

  Frames: body x forward, y left, z up (FLU), rotor sites in the body frame.
  Thrust does not go through MuJoCo actuators: urbansim applies each rotor's thrust,
  yaw reaction and the air's drag as a body wrench (mjData.xfrc_applied). Site-transmission actuators make
  mj_transmission cost grow with actuators x dofs, which does not scale to swarms; an
  applied wrench costs the same per drone at any swarm size.
-->
<mujoco model="urbansim_quadrotor">
  <custom>
    <!-- first-order motor lag: thrust follows its command with this time constant (s) -->
    <numeric name="motor_time_constant" data="0.03"/>
    <!-- total maximum thrust over weight (-); each rotor gives a quarter of it -->
    <numeric name="thrust_to_weight" data="2.0"/>
    <!-- yaw reaction moment per newton of rotor thrust (m) -->
    <numeric name="yaw_moment_per_thrust" data="0.016"/>
    <!-- spin direction of rotors 0..3 seen from above: +1 counter-clockwise, -1 clockwise.
         A CCW rotor's reaction torque on the body is clockwise, i.e. about -z. -->
    <numeric name="rotor_spin" data="1 -1 1 -1"/>
    <!-- air drag, applied with the thrust: F = -0.5 rho Cd A |v| v on each hull face
         (areas from the hull box below) and a linear damping of the body rates -->
    <numeric name="drag_coefficient" data="1.0"/>
    <numeric name="rotational_damping" data="0.01"/>
  </custom>

  <worldbody>
    <body name="quadrotor">
      <freejoint name="root"/>
      <!-- 2 kg, mass concentrated in the hub and the four motors (0.4 m arms) -->
      <inertial pos="0 0 0" mass="2.0" diaginertia="0.075 0.075 0.14"/>
      <!-- collision box: the 1 x 1 x 0.3 m envelope of frame, props and guards -->
      <geom name="hull" type="box" size="0.5 0.5 0.15" group="2" mass="0"
            rgba="0.15 0.35 0.8 0.25" contype="1" conaffinity="1"/>
      <!-- visual parts only: no mass, no contacts -->
      <geom name="hub" type="box" size="0.12 0.12 0.05" contype="0" conaffinity="0"
            mass="0" group="1" rgba="0.1 0.1 0.12 1"/>
      <geom name="arm_a" type="capsule" fromto="-0.283 -0.283 0 0.283 0.283 0" size="0.02"
            contype="0" conaffinity="0" mass="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <geom name="arm_b" type="capsule" fromto="-0.283 0.283 0 0.283 -0.283 0" size="0.02"
            contype="0" conaffinity="0" mass="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <!-- rotors, numbered front-left, front-right... as X: 0 front-left (CCW),
           1 front-right (CW), 2 rear-right (CCW), 3 rear-left (CW) -->
      <site name="rotor0" pos="0.283 0.283 0.06" type="cylinder" size="0.2 0.005"
            rgba="0.9 0.2 0.2 0.6"/>
      <site name="rotor1" pos="0.283 -0.283 0.06" type="cylinder" size="0.2 0.005"
            rgba="0.9 0.2 0.2 0.6"/>
      <site name="rotor2" pos="-0.283 -0.283 0.06" type="cylinder" size="0.2 0.005"
            rgba="0.3 0.3 0.3 0.6"/>
      <site name="rotor3" pos="-0.283 0.283 0.06" type="cylinder" size="0.2 0.005"
            rgba="0.3 0.3 0.3 0.6"/>
      <!-- downward camera: MuJoCo cameras look along their -z, so a camera frame with
           z pointing up looks down; xyaxes puts image x along body x -->
      <site name="camera" pos="0 0 -0.16" size="0.03" rgba="1 1 0 1"/>
      <camera name="downward" pos="0 0 -0.16" xyaxes="0 -1 0 -1 0 0" fovy="90"/>
      <!-- chase camera: behind and above, following the drone -->
      <camera name="chase" pos="-4 0 2" xyaxes="0 -1 0 0.45 0 0.9" mode="track"/>
    </body>
  </worldbody>
</mujoco>
