<mujoco model="arm7">
  <!-- Simulated 7-DOF serial arm (KUKA-iiwa-like, not a real product), for pkd_jax.sim.
       Kinematics: standard DH table pkd_jax.robots.arm7.ARM7_DH; masses / COMs: ARM7_MASSES,
       ARM7_COMS. Written from the tables like mtm.xml: body i frame = DH frame i-1 *
       Rz(q_i + offset_i) (pos = (a, 0, d) and euler = (alpha, 0, offset) of the previous DH row),
       so every hinge is the body z axis at its origin; site "dh{i}" is DH frame i; the inertial
       pos is (a_i, 0, d_i) + Rx(alpha_i) com_i. Inertias are placeholders (statics only).
       Disturbance (docs/other-arm.md): joint springs on joints 1, 3, 5, 7 and two stiff
       spatial tendons, "harness" (base over links 1-4, crosses joints 1-4) and "wrist"
       (link 4 over links 5-7, crosses joints 5-7), both taut everywhere inside the joint limits
       (springlength "0 L0": a cable pulls when longer than L0 and never pushes).
       Geoms are visual only. -->
  <compiler angle="radian" eulerseq="xyz" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 0 1" armature="0.01" damping="0.1"/>
    <geom type="capsule" size="0.03" contype="0" conaffinity="0" rgba="0.9 0.5 0.1 1"/>
    <site size="0.008" rgba="0.9 0.2 0.2 1"/>
    <tendon width="0.004" rgba="0.2 0.3 0.9 1"/>
  </default>
  <worldbody>
    <geom name="base" type="cylinder" size="0.1 0.05" pos="0 0 0.05" rgba="0.3 0.3 0.3 1"/>
    <site name="harness_base" pos="0.07 0 0.1"/>
    <body name="a7_link1" pos="0 0 0" euler="0 0 0">
      <joint name="a7_joint1" range="-1.57079632679 1.57079632679" stiffness="1.5" springref="0.5"/>
      <inertial pos="0 -0.03 0.28" mass="3.4" diaginertia="0.01 0.01 0.01"/>
      <geom name="a7_link1_geom" fromto="0 0 0 0 0 0.34"/>
      <geom name="a7_link1_com" type="sphere" size="0.02" pos="0 -0.03 0.28" rgba="0.2 0.7 0.2 1"/>
      <site name="dh1" pos="0 0 0.34" euler="-1.57079632679 0 0" size="0.005"/>
      <site name="h1" pos="0.06 0.04 0.25"/>
      <body name="a7_link2" pos="0 0 0.34" euler="-1.57079632679 0 0">
        <joint name="a7_joint2" range="-0.523598775598 1.74532925199"/>
        <inertial pos="0 -0.12 0.03" mass="3.6" diaginertia="0.01 0.01 0.01"/>
        <geom name="a7_link2_com" type="sphere" size="0.02" pos="0 -0.12 0.03" rgba="0.2 0.7 0.2 1"/>
        <site name="dh2" pos="0 0 0" euler="1.57079632679 0 0" size="0.005"/>
        <site name="h2" pos="0.05 -0.08 0.04"/>
        <body name="a7_link3" pos="0 0 0" euler="1.57079632679 0 0">
          <joint name="a7_joint3" range="-1.57079632679 1.57079632679" stiffness="0.8" springref="-0.6"/>
          <inertial pos="0.01 -0.03 0.33" mass="3.2" diaginertia="0.01 0.01 0.01"/>
          <geom name="a7_link3_geom" fromto="0 0 0 0 0 0.4"/>
          <geom name="a7_link3_com" type="sphere" size="0.02" pos="0.01 -0.03 0.33" rgba="0.2 0.7 0.2 1"/>
          <site name="dh3" pos="0 0 0.4" euler="1.57079632679 0 0" size="0.005"/>
          <site name="h3" pos="0.05 0.02 0.3"/>
          <body name="a7_link4" pos="0 0 0.4" euler="1.57079632679 0 0">
            <joint name="a7_joint4" range="-0.349065850399 2.09439510239"/>
            <inertial pos="0 0.12 -0.03" mass="2.8" diaginertia="0.01 0.01 0.01"/>
            <geom name="a7_link4_com" type="sphere" size="0.02" pos="0 0.12 -0.03" rgba="0.2 0.7 0.2 1"/>
            <site name="dh4" pos="0 0 0" euler="-1.57079632679 0 0" size="0.005"/>
            <site name="h4" pos="0.05 0.1 0.03"/>
            <site name="w4" pos="0.04 0.3 0"/>
            <body name="a7_link5" pos="0 0 0" euler="-1.57079632679 0 0">
              <joint name="a7_joint5" range="-1.57079632679 1.57079632679" stiffness="0.12" springref="0.8"/>
              <inertial pos="0.01 0.03 0.31" mass="2" diaginertia="0.01 0.01 0.01"/>
              <geom name="a7_link5_geom" fromto="0 0 0 0 0 0.4"/>
              <geom name="a7_link5_com" type="sphere" size="0.02" pos="0.01 0.03 0.31" rgba="0.2 0.7 0.2 1"/>
              <site name="dh5" pos="0 0 0.4" euler="-1.57079632679 0 0" size="0.005"/>
              <site name="w5" pos="0.04 0 0.36"/>
              <body name="a7_link6" pos="0 0 0.4" euler="-1.57079632679 0 0">
                <joint name="a7_joint6" range="-1.57079632679 1.57079632679"/>
                <inertial pos="0 -0.03 0.01" mass="1.8" diaginertia="0.01 0.01 0.01"/>
                <geom name="a7_link6_com" type="sphere" size="0.02" pos="0 -0.03 0.01" rgba="0.2 0.7 0.2 1"/>
                <site name="dh6" pos="0 0 0" euler="1.57079632679 0 0" size="0.005"/>
                <site name="w6" pos="0.04 -0.06 0.02"/>
                <body name="a7_link7" pos="0 0 0" euler="1.57079632679 0 0">
                  <joint name="a7_joint7" range="-2.09439510239 2.09439510239" stiffness="0.008" springref="1"/>
                  <inertial pos="0.03 0 0.176" mass="1" diaginertia="0.01 0.01 0.01"/>
                  <geom name="a7_link7_geom" fromto="0 0 0 0 0 0.126"/>
                  <geom name="a7_link7_com" type="sphere" size="0.02" pos="0.03 0 0.176" rgba="0.2 0.7 0.2 1"/>
                  <site name="dh7" pos="0 0 0.126" euler="0 0 0" size="0.005"/>
                  <site name="w7" pos="0.008 0 0.08"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="harness" stiffness="300" springlength="0 0.55">
      <site site="harness_base"/>
      <site site="h1"/>
      <site site="h2"/>
      <site site="h3"/>
      <site site="h4"/>
    </spatial>
    <spatial name="wrist" stiffness="100" springlength="0 0.115">
      <site site="w4"/>
      <site site="w5"/>
      <site site="w6"/>
      <site site="w7"/>
    </spatial>
  </tendon>
</mujoco>
