<mujoco model="xy_stage">
  <!-- A stacked XY stage for the tests, written from scratch: a 3 kg y-carriage on a guide along y
       carries a 2 kg x-carriage on a guide along x; a 0.2 kg tool sits on the x-carriage on a compliant
       mount along x (k = 0.2 (2 pi 150 Hz)^2 = 1.7765e5 N/m, c = 7.54 N s/m: zeta 2 %). One linear motor
       per carriage; one encoder per carriage (the joint position of its guide). -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.000125" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <body name="y_carriage" pos="0 0 0">
      <joint name="y" type="slide" axis="0 1 0" damping="30"/>
      <geom type="box" size="0.15 0.04 0.01" mass="3.0"/>
      <body name="x_carriage" pos="0 0 0.02">
        <joint name="x" type="slide" axis="1 0 0" damping="20"/>
        <geom type="box" size="0.04 0.04 0.01" mass="2.0"/>
        <body name="tool" pos="0 0 0.02">
          <joint name="tool" type="slide" axis="1 0 0" stiffness="177652.88" damping="7.5398"/>
          <geom type="cylinder" size="0.01 0.01" mass="0.2"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="Fx" joint="x" gear="1"/>
    <motor name="Fy" joint="y" gear="1"/>
  </actuator>
  <sensor>
    <jointpos name="enc_x" joint="x"/>
    <jointpos name="enc_y" joint="y"/>
  </sensor>
</mujoco>
