<mujoco model="six_axis_stage">
  <!-- A six-axis stage on flexures for the tests: slides x, y, z stacked (4, 3, 2 kg carriages), then
       three stacked flexure pivots a, b, c (rotations about x, y, z) carrying a 0.5, 0.3 and 0.2 kg body.
       Every pivot and every rotating body's centre of mass sit at one point, the tool, and each rotating
       body's inertia is isotropic, so that at rest the mass matrix is diagonal: the translations see the
       masses they carry (10, 6, 3 kg), the rotations the inertias (3.5e-3, 1.5e-3, 5e-4 kg m^2).
       Joint stiffness and damping are the flexures'. One motor and one encoder per joint. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.000166666666666666667" integrator="RK4" gravity="0 0 0"/>
  <worldbody>
    <body name="carriage_x">
      <joint name="jx" type="slide" axis="1 0 0" stiffness="25000" damping="100"/>
      <geom type="box" size="0.15 0.1 0.01" mass="4.0"/>
      <body name="carriage_y" pos="0 0 0.02">
        <joint name="jy" type="slide" axis="0 1 0" stiffness="24000" damping="60"/>
        <geom type="box" size="0.1 0.1 0.01" mass="3.0"/>
        <body name="slide_z" pos="0 0 0.02">
          <joint name="jz" type="slide" axis="0 0 1" stiffness="27000" damping="30"/>
          <geom type="box" size="0.06 0.06 0.01" mass="2.0"/>
          <body name="cradle_a" pos="0 0 0.05">
            <joint name="ja" type="hinge" axis="1 0 0" stiffness="56" damping="0.07"/>
            <inertial pos="0 0 0" mass="0.5" diaginertia="2e-3 2e-3 2e-3"/>
            <geom type="box" size="0.04 0.04 0.004" contype="0" conaffinity="0" mass="0"/>
            <body name="cradle_b">
              <joint name="jb" type="hinge" axis="0 1 0" stiffness="54" damping="0.03"/>
              <inertial pos="0 0 0" mass="0.3" diaginertia="1e-3 1e-3 1e-3"/>
              <geom type="box" size="0.03 0.03 0.004" contype="0" conaffinity="0" mass="0"/>
              <body name="table_c">
                <joint name="jc" type="hinge" axis="0 0 1" stiffness="32" damping="0.02"/>
                <inertial pos="0 0 0" mass="0.2" diaginertia="5e-4 5e-4 5e-4"/>
                <geom type="cylinder" size="0.025 0.004" contype="0" conaffinity="0" mass="0"/>
                <site name="tool" pos="0 0 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="Mx" joint="jx" gear="1"/>
    <motor name="My" joint="jy" gear="1"/>
    <motor name="Mz" joint="jz" gear="1"/>
    <motor name="Ma" joint="ja" gear="1"/>
    <motor name="Mb" joint="jb" gear="1"/>
    <motor name="Mc" joint="jc" gear="1"/>
  </actuator>
  <sensor>
    <jointpos name="enc_x" joint="jx"/>
    <jointpos name="enc_y" joint="jy"/>
    <jointpos name="enc_z" joint="jz"/>
    <jointpos name="enc_a" joint="ja"/>
    <jointpos name="enc_b" joint="jb"/>
    <jointpos name="enc_c" joint="jc"/>
  </sensor>
</mujoco>
