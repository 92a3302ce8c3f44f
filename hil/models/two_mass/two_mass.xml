<mujoco model="two_mass">
  <!-- G4 of Mae et al. (2025), eq. (29): G4(s) = 1 / ((m1 m2 / k) s^4 + (m1 + m2) s^2),
       m1 = m2 = 2e-4 kg, k = 20 N/m (section 4.2.2). The force acts on m1, the sensor reads
       the position of m2 (non-collocated). m2 rides on m1 with a slide joint q2 = x2 - x1 whose
       stiffness is the spring k; no damping (as in the paper). See README.md. -->
  <compiler angle="radian" autolimits="true"/>
  <!-- RK4, timestep 1/4000 s: 2 physics steps per 1/2000 s I/O tick (scripts/accuracy_study.py, README) -->
  <option timestep="0.00025" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <site size="0.0005" rgba="0.2 1 0.2 1"/>
  </default>
  <worldbody>
    <site name="x2_rest" pos="0.01 0 0" rgba="0.2 0.2 1 1"/>
    <body name="m1" pos="0 0 0">
      <joint name="x1" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="0.0002" diaginertia="1e-9 1e-9 1e-9"/>
      <geom name="m1" type="box" size="0.002 0.002 0.002" rgba="0.8 0.45 0.2 1"/>
      <site name="x1_site" pos="0 0 0"/>
      <body name="m2" pos="0.01 0 0">
        <!-- q2 = x2 - x1 (zero at the spring's rest length, 10 mm) -->
        <joint name="q2" type="slide" axis="1 0 0" stiffness="20"/>
        <inertial pos="0 0 0" mass="0.0002" diaginertia="1e-9 1e-9 1e-9"/>
        <geom name="m2" type="box" size="0.002 0.002 0.002" rgba="0.7 0.72 0.75 1"/>
        <geom name="spring" type="capsule" fromto="-0.008 0 0 -0.002 0 0" size="0.0003" rgba="0.6 0.6 0.65 1"/>
        <site name="x2_site" pos="0 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="F" joint="x1" gear="1"/>
  </actuator>
  <sensor>
    <!-- displacement of m2 from its rest position: the site's x in a world frame at x = 0.01 -->
    <framepos name="x2_pos" objtype="site" objname="x2_site" reftype="site" refname="x2_rest"/>
  </sensor>
</mujoco>
