<!--
  KUKA LWR 4+ for gproj_qp: one file read by Pinocchio (the controllers' model) and by
  MuJoCo (the simulated plant).

  Written by the gproj_qp developers from public numbers (see the project's README):
  * kinematics: ISIR's LWR description (kuka-isir/rtt_lwr, lwr_description). Every link
    frame has the world's orientation at q = 0, the arm points straight up and each
    joint's offset is along its parent's z axis. Frames are at the joint axes.
  * inertials: ISIR's CAD values (lwr.urdf.xacro at commit da09857, May 2015): COM in the
    link frame, inertia about the COM in link axes (fullinertia = Ixx Iyy Izz Ixy Ixz Iyz).
  * limits: public ROS descriptions of the LWR 4+ (CentroEPiaggio kuka-lwr, kjyv
    FloBaRoID); no KUKA datasheet was at hand to check them.

  Units: SI (m, kg, s), angles in radians (compiler angle="radian").

  Choices that are ours, not KUKA's (no identified values are public):
  * Joint damping D [N m s/rad] stands for the damping of the LWR's joint-impedance layer
    (paper eq. 6) together with viscous joint friction. It is a property of the plant,
    integrated implicitly by MuJoCo (integrator="implicitfast"), as the real arm applies
    it in KUKA's inner loop, faster than the 1 kHz user loop. Values: about
    2 sqrt(kp I) for the paper's posture gain kp = 5 N m/rad and the joint-space inertia
    at the home posture (critically damped posture motion on the proximal joints), with
    a floor of 1.0 N m s/rad on the wrist so that a 1 rad posture error moves a wrist
    joint at no more than ~5 N m / 1 N m s/rad = 5 rad/s before the task damping adds up.
    The controllers know D (it is in this file) and never apply it explicitly: an
    explicit damping torque above ~0.1 N m s/rad is unstable at 1 ms on joint 7, whose
    inertia about its axis is only 7e-5 kg m^2.
  * Armature (reflected rotor inertia) is 0: it is not public, and any value would be a
    guess that changes the dynamics; the controllers are built to be stable with the
    light CAD wrist.
  * No collisions: every geom is visual only (contype = conaffinity = 0).

  MJCF cannot carry joint velocity limits: they are in the custom numeric "v_max"
  [rad/s], read by gproj_qp.Robot.  The keyframe "home" is the default posture q0.
-->
<mujoco model="kuka_lwr4plus">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <custom>
    <!-- joint velocity limits [rad/s] = 110 110 128 128 204 184 184 deg/s -->
    <numeric name="v_max" data="1.9198622 1.9198622 2.2340214 2.2340214 3.5604717 3.2114060 3.2114060"/>
  </custom>

  <visual>
    <global offwidth="1280" offheight="960" azimuth="135" elevation="-20"/>
    <quality shadowsize="4096"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.92 0.94 0.97" rgb2="0.62 0.67 0.73" width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.80 0.81 0.83" rgb2="0.70 0.71 0.74" width="512" height="512" mark="edge" markrgb="0.7 0.7 0.72"/>
    <material name="floor" texture="grid" texrepeat="10 10" reflectance="0.08"/>
    <material name="orange" rgba="0.95 0.45 0.06 1" specular="0.4" shininess="0.5"/>
    <material name="grey" rgba="0.62 0.64 0.67 1" specular="0.5" shininess="0.6"/>
    <material name="dark" rgba="0.18 0.19 0.21 1" specular="0.3" shininess="0.3"/>
    <material name="metal" rgba="0.78 0.79 0.82 1" specular="0.9" shininess="0.9"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" group="1"/>
    <site group="2" type="sphere" size="0.012"/>
    <default class="lwr_joint">
      <joint type="hinge" limited="true" armature="0"/>
    </default>
    <motor gear="1" ctrllimited="true"/>
  </default>

  <worldbody>
    <light name="key" pos="1.5 -1.5 3.0" dir="-0.4 0.4 -1" directional="true" diffuse="0.55 0.55 0.55" castshadow="true"/>
    <light name="fill" pos="-1.5 1.0 2.5" dir="0.5 -0.3 -1" directional="true" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor" group="0"/>
    <camera name="overview" mode="targetbody" target="link3" pos="1.25 -1.05 0.95"/>
    <camera name="side" mode="targetbody" target="link3" pos="0.3 -1.6 0.55"/>

    <!-- The root body stays at the identity pose: Pinocchio ignores the pose of a
         jointless root body. Mount the robot by moving the world, not this body. -->
    <body name="link0" pos="0 0 0">
      <inertial pos="-0.000638 0.000005 0.048229" mass="1.2103" fullinertia="0.0026256 0.0028072 0.0030700 -5.3e-7 3.78e-5 -2.6e-7"/>
      <geom name="base_plate" type="cylinder" fromto="0 0 0 0 0 0.012" size="0.095" material="dark"/>
      <geom name="base" type="cylinder" fromto="0 0 0.012 0 0 0.09" size="0.07" material="grey"/>
      <geom name="base_ring" type="cylinder" fromto="0 0 0.09 0 0 0.102" size="0.064" material="dark"/>

      <body name="link1" pos="0 0 0.1020">
        <joint name="j1" class="lwr_joint" axis="0 0 1" range="-2.9670597 2.9670597" actuatorfrcrange="-176 176" damping="4.0"/>
        <inertial pos="0 0.023327 0.118146" mass="2.3034" fullinertia="0.0156081 0.0153468 0.0044074 6.0e-8 -1.6e-7 0.0031917"/>
        <geom name="link1" type="capsule" fromto="0 0 0.035 0 0 0.15" size="0.062" material="orange"/>

        <body name="link2" pos="0 0 0.2085">
          <joint name="j2" class="lwr_joint" axis="0 -1 0" range="-2.0943951 2.0943951" actuatorfrcrange="-176 176" damping="4.0"/>
          <inertial pos="0.000001 -0.032746 0.073656" mass="2.3034" fullinertia="0.0142349 0.0141320 0.0042479 -3.7e-8 1.7e-7 0.0022809"/>
          <geom name="j2_housing" type="cylinder" fromto="0 -0.068 0 0 0.068 0" size="0.066" material="grey"/>
          <geom name="link2" type="capsule" fromto="0 0 0.02 0 0 0.155" size="0.060" material="orange"/>

          <body name="link3" pos="0 0 0.1915">
            <joint name="j3" class="lwr_joint" axis="0 0 1" range="-2.9670597 2.9670597" actuatorfrcrange="-100 100" damping="2.0"/>
            <inertial pos="-0.000001 -0.023330 0.118150" mass="2.3034" fullinertia="0.0156098 0.0153477 0.0044071 4.8e-8 1.2e-7 -0.0031922"/>
            <geom name="j3_ring" type="cylinder" fromto="0 0 -0.012 0 0 0.012" size="0.0625" material="dark"/>
            <geom name="link3" type="capsule" fromto="0 0 0.035 0 0 0.15" size="0.060" material="orange"/>

            <body name="link4" pos="0 0 0.2085">
              <joint name="j4" class="lwr_joint" axis="0 1 0" range="-2.0943951 2.0943951" actuatorfrcrange="-100 100" damping="2.0"/>
              <inertial pos="0 0.032744 0.073659" mass="2.3034" fullinertia="0.0142337 0.0141316 0.0042482 -5.9e-8 -1.6e-7 -0.0022806"/>
              <geom name="j4_housing" type="cylinder" fromto="0 -0.066 0 0 0.066 0" size="0.063" material="grey"/>
              <geom name="link4" type="capsule" fromto="0 0 0.02 0 0 0.155" size="0.058" material="orange"/>
              <site name="elbow" pos="0 0 0" rgba="0.15 0.45 0.95 1"/>

              <body name="link5" pos="0 0 0.1915">
                <joint name="j5" class="lwr_joint" axis="0 0 1" range="-2.9670597 2.9670597" actuatorfrcrange="-100 100" damping="1.0"/>
                <inertial pos="-0.000001 0.020775 0.086205" mass="1.6006" fullinertia="0.0088081 0.0081352 0.0035971 1.2e-7 -5.7e-8 0.0026144"/>
                <geom name="j5_ring" type="cylinder" fromto="0 0 -0.012 0 0 0.012" size="0.0585" material="dark"/>
                <geom name="link5" type="capsule" fromto="0 0 0.03 0 0 0.15" size="0.055" material="orange"/>

                <body name="link6" pos="0 0 0.1985">
                  <joint name="j6" class="lwr_joint" axis="0 -1 0" range="-2.0943951 2.0943951" actuatorfrcrange="-38 38" damping="1.0"/>
                  <inertial pos="0 -0.004518 -0.002953" mass="1.4930" fullinertia="0.0029854 0.0029983 0.0032363 -4.0e-9 -1.7e-9 -2.54e-5"/>
                  <geom name="j6_housing" type="cylinder" fromto="0 -0.058 0 0 0.058 0" size="0.056" material="grey"/>
                  <geom name="link6" type="cylinder" fromto="0 0 0.02 0 0 0.05" size="0.045" material="orange"/>

                  <body name="link7" pos="0 0 0.0780">
                    <joint name="j7" class="lwr_joint" axis="0 0 1" range="-2.9670597 2.9670597" actuatorfrcrange="-38 38" damping="1.0"/>
                    <inertial pos="0 0 -0.015815" mass="0.1087" fullinertia="4.17909e-5 4.17909e-5 7.00757e-5 0 0 0"/>
                    <geom name="flange" type="cylinder" fromto="0 0 -0.028 0 0 0" size="0.0375" material="metal"/>
                    <geom name="flange_mark" type="box" pos="0.03 0 -0.004" size="0.006 0.004 0.004" material="dark"/>
                    <site name="ee" pos="0 0 0" rgba="0.9 0.1 0.1 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- torque motors; ctrlrange = the joint torque limit [N m] (also actuatorfrcrange) -->
    <motor name="m1" joint="j1" ctrlrange="-176 176"/>
    <motor name="m2" joint="j2" ctrlrange="-176 176"/>
    <motor name="m3" joint="j3" ctrlrange="-100 100"/>
    <motor name="m4" joint="j4" ctrlrange="-100 100"/>
    <motor name="m5" joint="j5" ctrlrange="-100 100"/>
    <motor name="m6" joint="j6" ctrlrange="-38 38"/>
    <motor name="m7" joint="j7" ctrlrange="-38 38"/>
  </actuator>

  <keyframe>
    <!-- q0 = [0, -40, 0, 80, 0, -60, 0] deg: elbow at (0.257, 0, 0.617) m, flange at
         (0.595, 0, 0.344) m pointing straight down, clear of the shoulder, elbow and
         wrist singularities -->
    <key name="home" qpos="0 -0.6981317 0 1.3962634 0 -1.0471976 0"/>
  </keyframe>
</mujoco>
