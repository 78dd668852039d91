<!-- A test robot with a tree: a torso joint carrying two 3-joint arms (7 hinges, two tool
     sites). Not a product model: it checks that the compiled core serves branched models. -->
<mujoco model="branched_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <joint damping="1.0" armature="0.01" actuatorfrcrange="-60 60"/>
    <motor ctrlrange="-60 60"/>
    <geom type="capsule" size="0.04" rgba="0.7 0.7 0.7 1" contype="0" conaffinity="0"/>
  </default>
  <custom>
    <numeric name="v_max" data="3 3 3 3 3 3 3"/>
  </custom>
  <worldbody>
    <body name="base" pos="0 0 0">
      <inertial pos="0 0 0.05" mass="3" diaginertia="0.02 0.02 0.02"/>
      <body name="torso" pos="0 0 0.2">
        <joint name="t1" axis="0 0 1" range="-2.5 2.5"/>
        <inertial pos="0 0 0.1" mass="4" diaginertia="0.05 0.04 0.03"/>
        <geom fromto="0 0 0 0 0 0.3"/>
        <body name="l1" pos="0 0.15 0.3">
          <joint name="l1" axis="1 0 0" range="-2 2"/>
          <inertial pos="0 0.1 0" mass="1.5" diaginertia="0.01 0.004 0.01"/>
          <geom fromto="0 0 0 0 0.25 0"/>
          <body name="l2" pos="0 0.25 0">
            <joint name="l2" axis="0 0 1" range="-2 2"/>
            <inertial pos="0 0.1 0.01" mass="1.0" diaginertia="0.006 0.002 0.006"/>
            <geom fromto="0 0 0 0 0.22 0"/>
            <body name="l3" pos="0 0.22 0">
              <joint name="l3" axis="0 1 0" range="-2 2"/>
              <inertial pos="0 0.05 0" mass="0.5" diaginertia="0.001 0.001 0.001"/>
              <site name="left_tool" pos="0 0.1 0"/>
            </body>
          </body>
        </body>
        <body name="r1" pos="0 -0.15 0.3">
          <joint name="r1" axis="1 0 0" range="-2 2"/>
          <inertial pos="0 -0.1 0" mass="1.5" diaginertia="0.01 0.004 0.01"/>
          <geom fromto="0 0 0 0 -0.25 0"/>
          <body name="r2" pos="0 -0.25 0">
            <joint name="r2" axis="0 0 1" range="-2 2"/>
            <inertial pos="0 -0.1 0.01" mass="1.0" diaginertia="0.006 0.002 0.006"/>
            <geom fromto="0 0 0 0 -0.22 0"/>
            <body name="r3" pos="0 -0.22 0">
              <joint name="r3" axis="0 1 0" range="-2 2"/>
              <inertial pos="0 -0.05 0" mass="0.5" diaginertia="0.001 0.001 0.001"/>
              <site name="right_tool" pos="0 -0.1 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="t1" joint="t1"/>
    <motor name="l1" joint="l1"/>
    <motor name="l2" joint="l2"/>
    <motor name="l3" joint="l3"/>
    <motor name="r1" joint="r1"/>
    <motor name="r2" joint="r2"/>
    <motor name="r3" joint="r3"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0.1 0.4 0.5 0.3 -0.4 -0.5 0.2"/>
  </keyframe>
</mujoco>
