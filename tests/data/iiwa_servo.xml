<!-- A KUKA iiwa 14 as the MuJoCo Menagerie lays it out, rebuilt from the facts of issue 17:
     7 position servos (<position>, kp 2000, kv 100) with forcerange +-320/320/176/176/110/40/40 N m,
     a plant step of 2 ms, no velocity limits, no armature or joint damping. Link masses and
     inertias are of the iiwa's order (the issue gives none); the wrist (link 7) is the light one.
     Loaded as it is by gproj_qp.Robot.from_mjcf (tests/test_robots.py). -->
<mujoco model="iiwa_servo">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <position kp="2000" kv="100"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <inertial pos="0 0 0.05" mass="4" diaginertia="0.02 0.02 0.02"/>
      <body name="link1" pos="0 0 0.15"><joint name="joint1" axis="0 0 1" range="-2.96 2.96"/><inertial pos="0 -0.03 0.12" mass="5.76" diaginertia="0.033 0.0333 0.0123"/>
      <body name="link2" pos="0 0 0.19"><joint name="joint2" axis="0 1 0" range="-2.09 2.09"/><inertial pos="0.0003 0.059 0.042" mass="6.35" diaginertia="0.0305 0.0304 0.011"/>
      <body name="link3" pos="0 0 0.21"><joint name="joint3" axis="0 0 1" range="-2.96 2.96"/><inertial pos="0 0.03 0.13" mass="3.5" diaginertia="0.025 0.0238 0.0076"/>
      <body name="link4" pos="0 0 0.19"><joint name="joint4" axis="0 -1 0" range="-2.09 2.09"/><inertial pos="0 0.067 0.034" mass="3.5" diaginertia="0.017 0.0164 0.006"/>
      <body name="link5" pos="0 0 0.21"><joint name="joint5" axis="0 0 1" range="-2.96 2.96"/><inertial pos="0.0001 0.021 0.076" mass="3.5" diaginertia="0.01 0.0087 0.00449"/>
      <body name="link6" pos="0 0 0.19"><joint name="joint6" axis="0 1 0" range="-2.09 2.09"/><inertial pos="0 0.0006 0.0004" mass="1.8" diaginertia="0.0049 0.0047 0.0036"/>
      <body name="link7" pos="0 0 0.081"><joint name="joint7" axis="0 0 1" range="-3.05 3.05"/><inertial pos="0 0 0.02" mass="1.2" diaginertia="0.001 0.001 0.001"/>
        <site name="attachment_site" pos="0 0 0.045"/>
      </body></body></body></body></body></body></body>
    </body>
  </worldbody>
  <actuator>
    <position name="actuator1" joint="joint1" forcerange="-320 320" ctrlrange="-2.96 2.96"/>
    <position name="actuator2" joint="joint2" forcerange="-320 320" ctrlrange="-2.09 2.09"/>
    <position name="actuator3" joint="joint3" forcerange="-176 176" ctrlrange="-2.96 2.96"/>
    <position name="actuator4" joint="joint4" forcerange="-176 176" ctrlrange="-2.09 2.09"/>
    <position name="actuator5" joint="joint5" forcerange="-110 110" ctrlrange="-2.96 2.96"/>
    <position name="actuator6" joint="joint6" forcerange="-40 40" ctrlrange="-2.09 2.09"/>
    <position name="actuator7" joint="joint7" forcerange="-40 40" ctrlrange="-3.05 3.05"/>
  </actuator>
  <keyframe><key name="home" qpos="0 0.785 0 -1.57 0 1.57 0"/></keyframe>
</mujoco>
