<!-- Point robot, written for this project from the level-2 spec (sec. 2.1): a planar body that
     slides in x and y and turns about z, pushed forward along its own +x axis by a site-transmission
     motor and turned by a velocity servo; both saturate at |force| 0.05. The timestep and solver
     options are set by envs_mjx.scene, not here. -->
<mujoco model="point">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <default>
    <geom condim="6" density="1"/>
  </default>
  <worldbody>
    <body name="robot" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0" damping="0.01"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.01"/>
      <joint name="z" type="hinge" axis="0 0 1" damping="0.005"/>
      <geom name="robot" type="sphere" size="0.1" friction="1 0.01 0.01"/>
      <geom name="pointarrow" type="box" size="0.05 0.05 0.05" pos="0.1 0 0"/>
      <site name="robot" size="0.032" pos="0 0 0"/>
    </body>
  </worldbody>
  <sensor>
    <accelerometer name="accelerometer" site="robot"/>
    <velocimeter name="velocimeter" site="robot"/>
    <gyro name="gyro" site="robot"/>
    <magnetometer name="magnetometer" site="robot"/>
  </sensor>
  <actuator>
    <motor name="x" site="robot" gear="0.3 0 0 0 0 0" ctrllimited="true" ctrlrange="-1 1"
           forcelimited="true" forcerange="-0.05 0.05"/>
    <velocity name="z" joint="z" gear="0.3" kv="1" ctrllimited="true" ctrlrange="-1 1"
              forcelimited="true" forcerange="-0.05 0.05"/>
  </actuator>
</mujoco>
