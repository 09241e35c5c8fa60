<!--
  ibvs-gym's eye-in-hand scene: a 6-DOF arm with the UR5e's kinematics and joint limits, built from
  primitive geoms (MuJoCo Menagerie's UR5e meshes are not available from a package here), on a
  0.8 m pedestal beside a table, a camera on the flange, and a planar target plate on the table.

  Kinematics: Universal Robots' published standard DH parameters of the UR5e
  (d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 m;
  alpha = pi/2, 0, 0, pi/2, -pi/2, 0), one body per DH frame: body k is frame {k-1}, its joint turns
  about its z axis, and its child sits at Tz(d_k) Tx(a_k) Rx(alpha_k). tests/test_arm.py checks the
  flange against an independent DH forward kinematics.
  Limits: +-2 pi on every joint, +-pi on the elbow (as Menagerie's model, for self-collision), and
  180 deg/s on every joint (UR5e data sheet); the env enforces the speeds.
  Masses: UR's published link masses (kg); inertias of the capsules (MuJoCo's default from geoms).

  Hand-eye transform T_f_c (flange to the OpenCV camera frame, x right, y down, z forward): a pure
  translation of 0.05 m along the flange's z (the camera looks along the flange's axis). The site
  "camera" is that frame; the MuJoCo camera "eye" is the same frame with MuJoCo's convention
  (looks along -z, y up: R_mj = R_cv diag(1, -1, -1)). Its intrinsics are set from the env's
  PinholeCamera when the scene is built (ibvs_gym.arm.scene).

  Actuators: one integrated-velocity servo per joint (intvelocity: the control is a joint speed, the
  activation its integral, the set point of a position servo of gain kp, critically damped); the env
  sets the joint speeds of each substep and runs mj_step with nstep. ibvs_gym.arm.scene sets actearly on
  them (an attribute of <general> only in MJCF), so that a step's force uses the set point at its end.

  Markers: added by ibvs_gym.arm.scene on the plate (body "target"), one disc and one site each.
  Contacts: the arm's links have contype = conaffinity = 1, the floor, table and pedestal 3; the
  eye-to-hand plate carried on the flange has 2, so it touches the surroundings but not the arm
  (a marker board on a post, whose contacts with the arm's own links are not modelled).
-->
<mujoco model="ibvs_gym_ur5e_servo">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <default>
    <joint axis="0 0 1" range="-6.28319 6.28319" armature="0.1" damping="1"/>
    <geom contype="1" conaffinity="1" friction="0.8 0.02 0.01"/>
    <intvelocity kp="2000" dampratio="1" actrange="-6.28319 6.28319"/>
    <default class="link">
      <geom type="capsule" rgba="0.49 0.678 0.8 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" contype="3" conaffinity="3" type="plane" size="2 2 0.05" pos="0 0 -0.75" rgba="0.3 0.3 0.3 1"/>
    <geom name="table" contype="3" conaffinity="3" type="box" size="0.4 0.5 0.375" pos="0.55 0 -0.375" rgba="0.55 0.45 0.35 1"/>
    <geom name="pedestal" contype="3" conaffinity="3" type="cylinder" size="0.08 0.4" pos="0 0 0.4" rgba="0.2 0.2 0.2 1"/>
    <body name="target" pos="0.55 0 0.004">
      <geom name="plate" type="box" size="0.2 0.2 0.002" pos="0 0 0.002" rgba="0.95 0.95 0.95 1"/>
    </body>
    <body name="base" pos="0 0 0.8">
      <body name="shoulder_link" gravcomp="1">
        <joint name="shoulder_pan"/>
        <geom class="link" name="shoulder" fromto="0 0 0.02 0 0 0.1625" size="0.06" mass="3.761"/>
        <body name="upper_arm_link" pos="0 0 0.1625" quat="0.70710678 0.70710678 0 0" gravcomp="1">
          <joint name="shoulder_lift"/>
          <geom class="link" name="upper_arm" fromto="0 0 0 -0.425 0 0" size="0.05" mass="8.058"/>
          <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
            <joint name="elbow" range="-3.14159 3.14159"/>
            <geom class="link" name="forearm" fromto="0 0 0 -0.3922 0 0" size="0.04" mass="2.846"/>
            <body name="wrist_1_link" pos="-0.3922 0 0" gravcomp="1">
              <joint name="wrist_1"/>
              <geom class="link" name="wrist_1" fromto="0 0 0 0 0 0.1333" size="0.04" mass="1.37"/>
              <body name="wrist_2_link" pos="0 0 0.1333" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                <joint name="wrist_2"/>
                <geom class="link" name="wrist_2" fromto="0 0 0 0 0 0.0997" size="0.04" mass="1.3"/>
                <body name="wrist_3_link" pos="0 0 0.0997" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                  <joint name="wrist_3"/>
                  <geom class="link" name="wrist_3" fromto="0 0 0.03 0 0 0.0996" size="0.035" mass="0.365"
                        rgba="0.2 0.2 0.2 1"/>
                  <geom name="camera_body" type="box" size="0.025 0.025 0.02" pos="0 0 0.125" mass="0.1"
                        rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0" group="1"/>
                  <site name="flange" pos="0 0 0.0996" group="4"/>
                  <site name="camera" pos="0 0 0.1496" group="4"/>
                  <camera name="eye" pos="0 0 0.1496" xyaxes="1 0 0 0 -1 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <camera name="external" pos="2.0 -1.6 1.7" xyaxes="0.685 0.728 0 -0.274 0.258 0.926"/>
  </worldbody>
  <contact>
    <exclude body1="world" body2="shoulder_link"/>
  </contact>
  <actuator>
    <intvelocity name="shoulder_pan" joint="shoulder_pan" kp="5000"/>
    <intvelocity name="shoulder_lift" joint="shoulder_lift" kp="5000"/>
    <intvelocity name="elbow" joint="elbow" kp="5000" actrange="-3.14159 3.14159"/>
    <intvelocity name="wrist_1" joint="wrist_1"/>
    <intvelocity name="wrist_2" joint="wrist_2"/>
    <intvelocity name="wrist_3" joint="wrist_3"/>
  </actuator>
</mujoco>
