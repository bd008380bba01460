<mujoco model="dvrk_mtm">
  <!-- Simulated dVRK Master Tool Manipulator (MTM), joints 1-6, for pkd_jax.sim.
       Kinematics: standard DH table pkd_jax.robots.MTM_DH; masses / COMs: MTM_MASSES, MTM_COMS.
       Body i frame = DH frame i-1 * Rz(q_i + offset_i), so every hinge is the body z axis at
       its origin; site "dh{i}" is DH frame i. Inertias are small placeholders (statics only).
       Disturbance (docs/simulation.md): joint springs (stiffness / springref) and two
       spatial tendons with stiffness, "harness" (base to link 5, crosses joints 1-5) and
       "wrist" (link 4 to link 6, joints 5-6), both taut everywhere inside the joint limits
       (springlength "0 L0": a cable pulls when longer than L0 and never pushes).
       Joint damping / armature do not enter static torques. Geoms are visual only. -->
  <compiler angle="radian" eulerseq="xyz" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 0 1" armature="0.001" damping="0.01"/>
    <geom type="capsule" size="0.008" contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>
    <site size="0.005" rgba="0.9 0.2 0.2 1"/>
    <tendon width="0.002" rgba="0.2 0.3 0.9 1"/>
  </default>
  <worldbody>
    <geom name="base" type="cylinder" size="0.04 0.02" pos="0 0 -0.03" rgba="0.3 0.3 0.3 1"/>
    <site name="harness_base" pos="0.05 0.03 0.08"/>
    <body name="link1" pos="0 0 0" euler="0 0 -1.57079632679">
      <joint name="joint1" range="-0.698131700798 0.698131700798" stiffness="0.01" springref="1.0471975512"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
      <site name="dh1" pos="0 0 0" euler="1.57079632679 0 0" size="0.003"/>
      <body name="link2" pos="0 0 0" euler="1.57079632679 0 -1.57079632679">
        <joint name="joint2" range="-0.244346095279 0.785398163397"/>
        <inertial pos="-0.1006 0 0" mass="0.65" diaginertia="1e-4 1e-4 1e-4"/>
        <geom name="link2_geom" fromto="0 0 0 0.2794 0 0"/>
        <geom name="link2_com" type="sphere" size="0.012" pos="-0.1006 0 0" rgba="0.9 0.6 0.1 1"/>
        <site name="dh2" pos="0.2794 0 0" euler="0 0 0" size="0.003"/>
        <site name="h2a" pos="0.0294 0.03 0.04"/>
        <site name="h2b" pos="0.2494 0.03 0.04"/>
        <body name="link3" pos="0.2794 0 0" euler="0 0 1.57079632679">
          <joint name="joint3" range="-0.593411945678 0.593411945678"/>
          <inertial pos="0.1145 0 0" mass="0.04" diaginertia="1e-4 1e-4 1e-4"/>
          <geom name="link3_geom" fromto="0 0 0 0.3645 0 0"/>
          <geom name="link3_com" type="sphere" size="0.012" pos="0.1145 0 0" rgba="0.9 0.6 0.1 1"/>
          <site name="dh3" pos="0.3645 0 0" euler="-1.57079632679 0 0" size="0.003"/>
          <site name="h3a" pos="0.0345 0.03 -0.02"/>
          <site name="h3b" pos="0.3245 0.03 -0.02"/>
          <body name="link4" pos="0.3645 0 0" euler="-1.57079632679 0 0">
            <joint name="joint4" range="-1.3962634016 3.31612557879" stiffness="0.015" springref="-1.57079632679"/>
            <inertial pos="0 0.12 0.0666" mass="0.14" diaginertia="1e-4 1e-4 1e-4"/>
            <geom name="link4_geom" fromto="0 0 0 0 0 0.1506"/>
            <geom name="link4_com" type="sphere" size="0.012" pos="0 0.12 0.0666" rgba="0.9 0.6 0.1 1"/>
            <site name="dh4" pos="0 0 0.1506" euler="1.57079632679 0 0" size="0.003"/>
            <site name="h4a" pos="0.03 -0.04 0.1506"/>
            <body name="link5" pos="0 0 0.1506" euler="1.57079632679 0 0">
              <joint name="joint5" range="-1.4835298642 3.05432619099"/>
              <inertial pos="0 -0.065 -0.036" mass="0.04" diaginertia="1e-4 1e-4 1e-4"/>
              <geom name="link5_com" type="sphere" size="0.012" pos="0 -0.065 -0.036" rgba="0.9 0.6 0.1 1"/>
              <site name="dh5" pos="0 0 0" euler="-1.57079632679 0 0" size="0.003"/>
              <site name="h5a" pos="0 0.015 -0.03"/>
              <body name="link6" pos="0 0 0" euler="-1.57079632679 0 -1.57079632679">
                <joint name="joint6" range="-0.698131700798 0.698131700798" stiffness="0.003" springref="-0.785398163397"/>
                <inertial pos="0 -0.05 -0.025" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>
                <geom name="link6_com" type="sphere" size="0.012" pos="0 -0.05 -0.025" rgba="0.9 0.6 0.1 1"/>
                <site name="dh6" pos="0 0 0" euler="1.57079632679 0 0" size="0.003"/>
                <site name="h6a" pos="0.03 -0.03 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="harness" stiffness="35" springlength="0 0.88">
      <site site="harness_base"/>
      <site site="h2a"/>
      <site site="h2b"/>
      <site site="h3a"/>
      <site site="h3b"/>
      <site site="h4a"/>
      <site site="h5a"/>
    </spatial>
    <spatial name="wrist" stiffness="25" springlength="0 0.113">
      <site site="h4a"/>
      <site site="h5a"/>
      <site site="h6a"/>
    </spatial>
  </tendon>
</mujoco>
