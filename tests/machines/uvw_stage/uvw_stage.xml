<mujoco model="uvw_stage">
  <!-- A three-axis Cartesian stage for the tests: a 4 kg y-carriage carries a 2 kg x-carriage which
       carries a 0.5 kg z-slide; one motor and one encoder per guide; viscous guides. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0002" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <body name="carriage_y">
      <joint name="gy" type="slide" axis="0 1 0" damping="40"/>
      <geom type="box" size="0.2 0.05 0.01" mass="4.0"/>
      <body name="carriage_x" pos="0 0 0.02">
        <joint name="gx" type="slide" axis="1 0 0" damping="20"/>
        <geom type="box" size="0.05 0.05 0.01" mass="2.0"/>
        <body name="slide_z" pos="0 0 0.05">
          <joint name="gz" type="slide" axis="0 0 1" damping="5"/>
          <geom type="box" size="0.01 0.01 0.04" mass="0.5"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="mx" joint="gx"/>
    <motor name="my" joint="gy"/>
    <motor name="mz" joint="gz"/>
  </actuator>
  <sensor>
    <jointpos name="ex" joint="gx"/>
    <jointpos name="ey" joint="gy"/>
    <jointpos name="ez" joint="gz"/>
  </sensor>
</mujoco>
