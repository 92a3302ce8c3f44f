<mujoco model="xyz_stage">
  <!-- Three stacked slides: x carries y carries z; masses 1 kg each, so the x motor moves 3 kg,
       y 2 kg, z 1 kg; 40 N/m and 4 N s/m on every joint. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.000125" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <site name="ref" pos="0 0 0.04"/>
    <body name="x_carriage">
      <joint name="x" type="slide" axis="1 0 0" stiffness="40" damping="4"/>
      <geom type="box" size="0.1 0.05 0.01" mass="1.0"/>
      <body name="y_carriage" pos="0 0 0.02">
        <joint name="y" type="slide" axis="0 1 0" stiffness="40" damping="4"/>
        <geom type="box" size="0.05 0.05 0.01" mass="1.0"/>
        <body name="z_carriage" pos="0 0 0.02">
          <joint name="z" type="slide" axis="0 0 1" stiffness="40" damping="4"/>
          <geom type="box" size="0.02 0.02 0.01" mass="1.0"/>
          <site name="tool" pos="0 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="Fx" joint="x" gear="1"/>
    <motor name="Fy" joint="y" gear="1"/>
    <motor name="Fz" joint="z" gear="1"/>
  </actuator>
  <sensor>
    <framepos name="ex" objtype="site" objname="tool" reftype="site" refname="ref"/>
    <framepos name="ey" objtype="site" objname="tool" reftype="site" refname="ref"/>
    <framepos name="ez" objtype="site" objname="tool" reftype="site" refname="ref"/>
  </sensor>
</mujoco>
