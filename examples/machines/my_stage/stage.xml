<mujoco model="my_stage">
  <!-- A one-axis stage (an example machine folder): a 1 kg carriage on a slide guide with a 40 N/m,
       4 N s/m suspension, driven by one linear motor; two encoders read its x position. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.000244140625" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <site name="enc_ref" pos="0 0.03 0"/>
    <site name="tip_ref" pos="0.05 0 0"/>
    <body name="carriage" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0" stiffness="40" damping="4"/>
      <geom type="box" size="0.05 0.03 0.01" mass="1.0"/>
      <site name="motor" pos="0 0 0"/>
      <site name="enc" pos="0 0.03 0"/>
      <site name="tip" pos="0.05 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="F" joint="x" gear="1"/>
  </actuator>
  <sensor>
    <framepos name="enc" objtype="site" objname="enc" reftype="site" refname="enc_ref"/>
    <framepos name="tip" objtype="site" objname="tip" reftype="site" refname="tip_ref"/>
  </sensor>
</mujoco>
