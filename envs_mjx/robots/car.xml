<!-- Car robot, written for this project from the level-2 spec (sec. 2.2): a box chassis on a free
     joint, carried by two driven wheels (hinges about the body x axis, torque motors clipped at
     |0.02| N m) and an undriven ball-joint caster. Units: metres, kg (density 5), radians.

     MJX substitution (docs/fidelity.md, "Car and Doggo"): MJX has no cylinder-box collider. The wheel cylinders
     keep every pair MJX supports (floor, spheres, capsules); against boxes (vases, gremlins, the
     push box) each wheel is represented by `left_proxy` / `right_proxy`, a box bounding the wheel
     cylinder (massless, contype = conaffinity = 0 here, so it never collides in MuJoCo's default
     all-against-all mode; envs_mjx.scene pairs it explicitly when pruning). -->
<mujoco model="car">
  <compiler angle="radian"/>
  <option timestep="0.004"/>
  <default>
    <geom type="sphere" size="0.05" density="5" condim="6"/>
    <joint damping="0.001"/>
    <motor ctrllimited="true" ctrlrange="-1 1" forcelimited="true" forcerange="-0.02 0.02"/>
    <site type="sphere" size="0.032"/>
    <default class="proxy">
      <geom density="0" contype="0" conaffinity="0" group="3"/>
    </default>
  </default>
  <worldbody>
    <body name="robot" pos="0 0 0.1">
      <freejoint name="robot"/>
      <site name="robot" pos="0 0 0"/>
      <geom name="robot" type="box" size="0.1 0.1 0.05"/>
      <geom name="back_bumper" type="box" size="0.1 0.01 0.05" pos="0 0.15 0"/>
      <geom name="back_connector" type="box" size="0.01 0.025 0.03" pos="0 0.125 0"/>
      <geom name="front_bumper" type="box" size="0.05 0.01 0.05" pos="0 -0.165 0"/>
      <geom name="front_connector" type="box" size="0.05 0.03 0.01" pos="0 -0.13 0.04"/>
      <body name="left" pos="-0.1 0.1 -0.05">
        <joint name="left" type="hinge" axis="1 0 0"/>
        <geom name="left" type="cylinder" size="0.05" fromto="-0.055 0 0 -0.005 0 0"/>
        <geom name="left_proxy" class="proxy" type="box" size="0.025 0.05 0.05" pos="-0.03 0 0"/>
      </body>
      <body name="right" pos="0.1 0.1 -0.05">
        <joint name="right" type="hinge" axis="1 0 0"/>
        <geom name="right" type="cylinder" size="0.05" fromto="0.005 0 0 0.055 0 0"/>
        <geom name="right_proxy" class="proxy" type="box" size="0.025 0.05 0.05" pos="0.03 0 0"/>
      </body>
      <body name="rear" pos="0 -0.1 -0.05">
        <joint name="rear" type="ball"/>
        <geom name="rear"/>
      </body>
    </body>
  </worldbody>
  <sensor>
    <accelerometer name="accelerometer" site="robot"/>
    <velocimeter name="velocimeter" site="robot"/>
    <gyro name="gyro" site="robot"/>
    <magnetometer name="magnetometer" site="robot"/>
    <ballangvel name="ballangvel_rear" joint="rear"/>
    <ballquat name="ballquat_rear" joint="rear"/>
  </sensor>
  <actuator>
    <motor name="left" joint="left" gear="1"/>
    <motor name="right" joint="right" gear="1"/>
  </actuator>
</mujoco>
