<!--
  Diablo wheel-legged biped, prismatic-leg surrogate (the MPC's internal model).

  Same base as plant.xml; per leg a hip hinge about +y (theta, same zero and sign as
  the plant's leg angle (motor0 + motor1) / 2), a slide along the leg whose qpos is
  the hip-to-axle length r, and the wheel. Masses lumped per docs/robot.md; servo
  gains are the plant's motor gains mapped through the leg Jacobian at the stance.
  Built for speed: only the wheels collide, dense Jacobian, few solver iterations, no
  island discovery (one robot is one island); the MPC's copy drops the visual geoms
  (load_surrogate(visual=False)).
-->
<mujoco model="diablo_surrogate">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" jacobian="dense" cone="pyramidal"
          iterations="4" ls_iterations="6" tolerance="1e-6">
    <flag energy="disable" filterparent="enable" island="disable"/>
  </option>

  <default>
    <joint axis="0 1 0"/>
    <site group="4"/>
    <default class="link">
      <geom type="capsule" contype="0" conaffinity="0" rgba="0.25 0.25 0.3 1"/>
    </default>
    <default class="hip">
      <joint range="-0.8 0.8" armature="0.01" damping="0.04"/>
    </default>
    <default class="leg">
      <joint type="slide" axis="0 0 -1" ref="0.2" range="0.08 0.28" armature="0.26"
             damping="2.1"/>
    </default>
    <default class="wheel">
      <joint armature="0.0005" damping="0.005"/>
      <geom type="sphere" size="0.0935" contype="2" conaffinity="1" condim="3"
            friction="1 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="r_servo">
      <position kp="7812.5" kv="312.5" forcerange="-918.5 918.5" ctrlrange="0.12 0.27"/>
    </default>
    <default class="theta_servo">
      <position kp="300" kv="12" forcerange="-180 180" ctrlrange="-0.44 0.44"/>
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
      <geom name="base" type="box" size="0.15 0.15 0.05" contype="0" conaffinity="0"
            rgba="0.85 0.85 0.9 1"/>
      <site name="base" pos="0 0 0" size="0.01"/>
      <site name="left_hip" pos="0 0.176 0" size="0.01"/>
      <site name="right_hip" pos="0 -0.176 0" size="0.01"/>
      <!-- left leg: hip hinge (theta), slide along the leg (r = qpos), wheel -->
      <body name="left_upper" pos="0 0.176 0">
        <joint name="left_hip" class="hip"/>
        <!-- crank + thigh + coupler lumped (mass, COM, inertia at the stance) -->
        <inertial pos="0.00468 0 -0.04019" mass="3.81"
                  fullinertia="0.003828 0.010758 0.008293 0 -0.001599 0"/>
        <geom class="link" fromto="0 0 0 0 0 -0.08" size="0.03"/>
        <body name="left_lower" pos="0 0 -0.2">
          <joint name="left_leg" class="leg"/>
          <!-- shank, COM and inertia at the stance -->
          <inertial pos="-0.04899 0 0.05" mass="1.297"
                    fullinertia="0.001275 0.00225 0.001235 0 0.000995 0"/>
          <geom class="link" fromto="0 0 0 0 0 0.1" size="0.02"/>
          <site name="left_axle" pos="0 0.07 0" size="0.01"/>
          <body name="left_wheel" pos="0 0.07 0">
            <joint name="left_wheel" class="wheel"/>
            <inertial pos="0 0 0" mass="1.362" diaginertia="0.0036 0.00661 0.0036"/>
            <geom name="left_wheel" class="wheel"/>
          </body>
        </body>
      </body>
      <!-- right leg: hip hinge (theta), slide along the leg (r = qpos), wheel -->
      <body name="right_upper" pos="0 -0.176 0">
        <joint name="right_hip" class="hip"/>
        <!-- crank + thigh + coupler lumped (mass, COM, inertia at the stance) -->
        <inertial pos="0.00468 0 -0.04019" mass="3.81"
                  fullinertia="0.003828 0.010758 0.008293 0 -0.001599 0"/>
        <geom class="link" fromto="0 0 0 0 0 -0.08" size="0.03"/>
        <body name="right_lower" pos="0 0 -0.2">
          <joint name="right_leg" class="leg"/>
          <!-- shank, COM and inertia at the stance -->
          <inertial pos="-0.04899 0 0.05" mass="1.297"
                    fullinertia="0.001275 0.00225 0.001235 0 0.000995 0"/>
          <geom class="link" fromto="0 0 0 0 0 0.1" size="0.02"/>
          <site name="right_axle" pos="0 -0.07 0" size="0.01"/>
          <body name="right_wheel" pos="0 -0.07 0">
            <joint name="right_wheel" class="wheel"/>
            <inertial pos="0 0 0" mass="1.362" diaginertia="0.0036 0.00661 0.0036"/>
            <geom name="right_wheel" class="wheel"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="left_wheel_vel" joint="left_wheel" class="wheel_servo"/>
    <velocity name="right_wheel_vel" joint="right_wheel" class="wheel_servo"/>
    <position name="left_r" joint="left_leg" class="r_servo"/>
    <position name="left_theta" joint="left_hip" class="theta_servo"/>
    <position name="right_r" joint="right_leg" class="r_servo"/>
    <position name="right_theta" joint="right_hip" class="theta_servo"/>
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
    <jointpos name="left_theta" joint="left_hip"/>
    <jointpos name="right_theta" joint="right_hip"/>
    <jointpos name="left_r" joint="left_leg"/>
    <jointpos name="right_r" joint="right_leg"/>
    <jointvel name="left_theta_vel" joint="left_hip"/>
    <jointvel name="right_theta_vel" joint="right_hip"/>
    <jointvel name="left_r_vel" joint="left_leg"/>
    <jointvel name="right_r_vel" joint="right_leg"/>
  </sensor>
  <!-- nominal stance r = 0.2 m, theta = 0, resting on z = 0 (settled contact
       penetration 0.61 mm); ctrl carries the gravity-sag offset that holds it -->
  <keyframe>
    <key name="stand"
         qpos="0 0 0.292895 1 0 0 0  0 0.2 0  0 0.2 0"
         ctrl="0 0 0.209006 0.001495 0.209006 0.001495"/>
  </keyframe>
</mujoco>

