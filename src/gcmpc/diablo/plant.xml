<!--
  Diablo wheel-legged biped, closed-chain plant model.

  Frame: x forward, y left, z up. Every leg joint turns about +y; a leg link at
  angle 0 points straight down. motor0 turns the crank, motor1 the thigh (coaxial,
  at the hip); the coupler (passive) joins the crank tip to the shank 0.09 m below
  the knee, which closes a parallelogram (equality/connect below). Working branch:
  knee bent, motor1 - motor0 in (0, pi); the stance r = 0.2 m, theta = 0 is
  motor0 = -0.7754, motor1 = 0.7754. No ground here: the loader adds the terrain.
  Unpublished values (box size, gains, contact, armature) are explained in
  docs/robot.md.
-->
<mujoco model="diablo_plant">
  <compiler angle="radian" autolimits="true"/>
  <!-- one robot is one island: island discovery would only cost time -->
  <option timestep="0.001" integrator="implicitfast">
    <flag island="disable"/>
  </option>

  <default>
    <joint axis="0 1 0"/>
    <site group="4"/>
    <default class="link">
      <geom type="capsule" contype="0" conaffinity="0" rgba="0.25 0.25 0.3 1"/>
    </default>
    <default class="motor0">
      <joint range="-3.53 1.96" armature="0.005" damping="0.02"/>
    </default>
    <default class="motor1">
      <joint range="-1.39 1.57" armature="0.005" damping="0.02"/>
    </default>
    <default class="coupler">
      <joint range="0 3.0" damping="0.005"/>
    </default>
    <default class="knee">
      <joint range="-3.0 0" damping="0.005"/>
    </default>
    <default class="wheel">
      <joint armature="0.0005" damping="0.005"/>
      <geom type="cylinder" size="0.0935 0.026" zaxis="0 1 0" contype="2" conaffinity="1"
            friction="1 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="leg_servo">
      <position kp="150" kv="6" forcerange="-90 90"/>
    </default>
    <default class="wheel_servo">
      <velocity kv="3" forcerange="-20 20" ctrlrange="-104.7 104.7"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <body name="base" pos="0 0 0.2935">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="6.724" diaginertia="0.0560 0.0560 0.1009"/>
      <geom name="base" type="box" size="0.15 0.15 0.05" contype="2" conaffinity="1"
            rgba="0.85 0.85 0.9 1"/>
      <site name="base" pos="0 0 0" size="0.01"/>
      <site name="left_hip" pos="0 0.176 0" size="0.01"/>
      <site name="right_hip" pos="0 -0.176 0" size="0.01"/>

      <!-- left leg: crank chain (motor0, coupler) and thigh chain (motor1, knee, wheel) -->
      <body name="left_crank" pos="0 0.176 0">
        <joint name="left_motor0" class="motor0"/>
        <inertial pos="0 0 -0.045" mass="2.461" diaginertia="0.00222 0.00222 0.00111"/>
        <geom class="link" fromto="0 0 0 0 0 -0.09" size="0.03"/>
        <body name="left_coupler" pos="0 0 -0.09">
          <joint name="left_coupler" class="coupler"/>
          <inertial pos="0 0 -0.07" mass="0.102" diaginertia="0.000168 0.000168 0.0000033"/>
          <geom class="link" fromto="0 0 0 0 0 -0.14" size="0.008"/>
          <site name="left_coupler_tip" pos="0 0 -0.14" size="0.006"/>
        </body>
      </body>
      <body name="left_thigh" pos="0 0.176 0">
        <joint name="left_motor1" class="motor1"/>
        <inertial pos="0 0 -0.07" mass="1.247" diaginertia="0.00216 0.00216 0.00025"/>
        <geom class="link" fromto="0 0 0 0 0 -0.14" size="0.02"/>
        <body name="left_shank" pos="0 0 -0.14">
          <joint name="left_knee" class="knee"/>
          <inertial pos="0 0 -0.07" mass="1.297" diaginertia="0.00225 0.00225 0.00026"/>
          <geom class="link" fromto="0 0 0 0 0 -0.14" size="0.02"/>
          <site name="left_shank_coupler" pos="0 0 -0.09" size="0.006"/>
          <site name="left_axle" pos="0 0.07 -0.14" size="0.01"/>
          <body name="left_wheel" pos="0 0.07 -0.14">
            <joint name="left_wheel" class="wheel"/>
            <inertial pos="0 0 0" mass="1.362" diaginertia="0.0036 0.00661 0.0036"/>
            <geom name="left_wheel" class="wheel"/>
          </body>
        </body>
      </body>
      <!-- right leg: crank chain (motor0, coupler) and thigh chain (motor1, knee, wheel) -->
      <body name="right_crank" pos="0 -0.176 0">
        <joint name="right_motor0" class="motor0"/>
        <inertial pos="0 0 -0.045" mass="2.461" diaginertia="0.00222 0.00222 0.00111"/>
        <geom class="link" fromto="0 0 0 0 0 -0.09" size="0.03"/>
        <body name="right_coupler" pos="0 0 -0.09">
          <joint name="right_coupler" class="coupler"/>
          <inertial pos="0 0 -0.07" mass="0.102" diaginertia="0.000168 0.000168 0.0000033"/>
          <geom class="link" fromto="0 0 0 0 0 -0.14" size="0.008"/>
          <site name="right_coupler_tip" pos="0 0 -0.14" size="0.006"/>
        </body>
      </body>
      <body name="right_thigh" pos="0 -0.176 0">
        <joint name="right_motor1" class="motor1"/>
        <inertial pos="0 0 -0.07" mass="1.247" diaginertia="0.00216 0.00216 0.00025"/>
        <geom class="link" fromto="0 0 0 0 0 -0.14" size="0.02"/>
        <body name="right_shank" pos="0 0 -0.14">
          <joint name="right_knee" class="knee"/>
          <inertial pos="0 0 -0.07" mass="1.297" diaginertia="0.00225 0.00225 0.00026"/>
          <geom class="link" fromto="0 0 0 0 0 -0.14" size="0.02"/>
          <site name="right_shank_coupler" pos="0 0 -0.09" size="0.006"/>
          <site name="right_axle" pos="0 -0.07 -0.14" size="0.01"/>
          <body name="right_wheel" pos="0 -0.07 -0.14">
            <joint name="right_wheel" class="wheel"/>
            <inertial pos="0 0 0" mass="1.362" diaginertia="0.0036 0.00661 0.0036"/>
            <geom name="right_wheel" class="wheel"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <connect name="left_loop" site1="left_coupler_tip" site2="left_shank_coupler"
             solref="0.002 1" solimp="0.99 0.999 0.001"/>
    <connect name="right_loop" site1="right_coupler_tip" site2="right_shank_coupler"
             solref="0.002 1" solimp="0.99 0.999 0.001"/>
  </equality>

  <actuator>
    <velocity name="left_wheel_vel" joint="left_wheel" class="wheel_servo"/>
    <velocity name="right_wheel_vel" joint="right_wheel" class="wheel_servo"/>
    <position name="left_motor0" joint="left_motor0" class="leg_servo" ctrlrange="-3.53 1.96"/>
    <position name="left_motor1" joint="left_motor1" class="leg_servo" ctrlrange="-1.39 1.57"/>
    <position name="right_motor0" joint="right_motor0" class="leg_servo" ctrlrange="-3.53 1.96"/>
    <position name="right_motor1" joint="right_motor1" class="leg_servo" ctrlrange="-1.39 1.57"/>
  </actuator>

  <sensor>
    <framepos name="base_pos" objtype="site" objname="base"/>
    <framequat name="base_quat" objtype="site" objname="base"/>
    <framelinvel name="base_linvel" objtype="site" objname="base"/>
    <gyro name="base_gyro" site="base"/>
    <framepos name="left_axle_pos" objtype="site" objname="left_axle"/>
    <framepos name="right_axle_pos" objtype="site" objname="right_axle"/>
    <framelinvel name="left_axle_linvel" objtype="site" objname="left_axle"/>
    <framelinvel name="right_axle_linvel" objtype="site" objname="right_axle"/>
    <jointvel name="left_wheel_vel" joint="left_wheel"/>
    <jointvel name="right_wheel_vel" joint="right_wheel"/>
  </sensor>
  <!-- nominal stance r = 0.2 m, theta = 0, resting on z = 0 (settled contact
       penetration 0.38 mm); ctrl carries the gravity-sag offset that holds it -->
  <keyframe>
    <key name="stand"
         qpos="0 0 0.293124 1 0 0 0
               -0.7751933733 1.5503867466 0.7751933733 -1.5503867466 0
               -0.7751933733 1.5503867466 0.7751933733 -1.5503867466 0"
         ctrl="0 0 -0.730565 0.733558 -0.730565 0.733558"/>
  </keyframe>
</mujoco>
