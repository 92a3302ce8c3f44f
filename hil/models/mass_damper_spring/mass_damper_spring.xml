<mujoco model="mass_damper_spring">
  <!-- G2 of Mae et al. (2025), eq. (26): G2(s) = 1 / (m s^2 + b s + k), m = 4e-4 kg,
       b = 8e-2 N s/m, k = 4 N/m (section 4.2.1). One mass on a slide joint along x; the
       spring and the damper are the joint's stiffness and damping (relative to the world).
       See README.md for every number and the integrator choice. -->
  <compiler angle="radian" autolimits="true"/>
  <!-- RK4: 4th-order explicit; exact for the piecewise-constant (ZOH) force on a rigid mass.
       timestep 1/2000 s: 1 physics step per 1/2000 s I/O tick (scripts/accuracy_study.py, README). -->
  <option timestep="0.0005" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <site size="0.0005" rgba="0.2 1 0.2 1"/>
  </default>
  <worldbody>
    <site name="frame" pos="0 0 0" rgba="0.2 0.2 1 1"/>
    <geom name="wall" type="box" size="0.001 0.004 0.004" pos="-0.012 0 0" rgba="0.5 0.5 0.55 1"/>
    <body name="mass" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0" stiffness="4" damping="0.08"/>
      <!-- 4e-4 kg; the rotary inertia is irrelevant (one slide joint) but must be positive -->
      <inertial pos="0 0 0" mass="0.0004" diaginertia="1e-9 1e-9 1e-9"/>
      <geom name="mass" type="box" size="0.002 0.002 0.002" rgba="0.8 0.45 0.2 1"/>
      <site name="x_site" pos="0 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="F" joint="x" gear="1"/>
  </actuator>
  <sensor>
    <framepos name="x_pos" objtype="site" objname="x_site" reftype="site" refname="frame"/>
  </sensor>
</mujoco>
