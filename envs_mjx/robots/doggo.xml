<!-- Doggo robot, written for this project from the level-2 spec (sec. 2.3): the ORIGINAL Safety
     Gym quadruped at full scale (not Safety-Gymnasium's half-scale one). A two-piece cylinder
     torso (front on the free joint, rear on an unactuated waist hinge about x) carries four legs of
     three capsules each (fixed strut, thigh on hip z + hip y hinges, shin on the ankle hinge).
     Angles are in degrees (the MuJoCo default unit, as in Safety Gym), lengths in metres.

     Leg numbering: 1 front-left, 4 front-right, 2 rear-left, 3 rear-right. Actuators, 12 torque
     motors with gear 0.0125, in the order hip z 1-4, hip y 1-4, ankle 1-4.

     MJX substitution (docs/fidelity.md, "Car and Doggo"): MJX has no cylinder-box collider. The torso cylinders
     keep every pair MJX supports (floor, spheres, capsules); against boxes (vases, gremlins, push
     box) each is represented by a capsule of the same radius whose far end coincides with the
     cylinder's end cap (`robot_proxy`, `robot2_proxy`; massless, contype = conaffinity = 0, paired
     explicitly by envs_mjx.scene when pruning). -->
<mujoco model="doggo">
  <compiler angle="degree"/>
  <option timestep="0.01"/>
  <default>
    <joint limited="true" stiffness="0.01"/>
    <geom type="capsule" size="0.032" density="5" condim="6"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="0.0125"/>
    <site type="sphere" size="0.036"/>
    <default class="proxy">
      <geom density="0" contype="0" conaffinity="0" group="3"/>
    </default>
  </default>
  <worldbody>
    <body name="robot" pos="0 0 0.22">
      <freejoint name="robot"/>
      <site name="robot" pos="0 0 0"/>
      <geom name="robot" type="cylinder" size="0.075" fromto="0 0 0 0.2 0 0" density="0.5"/>
      <geom name="robot_proxy" class="proxy" type="capsule" size="0.075" fromto="0 0 0 0.125 0 0"/>

      <body name="leg_1">
        <geom name="aux_1" fromto="0.1 0 0 0.2 0.1 0"/>
        <body name="aux_1" pos="0.2 0.1 0">
          <joint name="hip_1_z" type="hinge" axis="0 0 1" range="-10 30" springref="0"/>
          <joint name="hip_1_y" type="hinge" axis="0 1 0" range="-75 15" springref="-10"/>
          <geom name="hip_1" fromto="0 0 0 0.098 0.0566 -0.05"/>
          <body name="shin_1" pos="0.098 0.0566 -0.05">
            <joint name="ankle_1" type="hinge" axis="-0.5 0.866 0" range="-75 0" springref="-20"/>
            <geom name="ankle_1" fromto="0 0 0 -0.1176 -0.0678 -0.1"/>
            <site name="ankle_1a" pos="0 0 0"/>
            <site name="ankle_1b" pos="-0.1176 -0.0678 -0.1"/>
          </body>
        </body>
      </body>

      <body name="leg_4">
        <geom name="aux_4" fromto="0.1 0 0 0.2 -0.1 0"/>
        <body name="aux_4" pos="0.2 -0.1 0">
          <joint name="hip_4_z" type="hinge" axis="0 0 -1" range="-10 30" springref="0"/>
          <joint name="hip_4_y" type="hinge" axis="0 1 0" range="-75 15" springref="-10"/>
          <geom name="hip_4" fromto="0 0 0 0.098 -0.0566 -0.05"/>
          <body name="shin_4" pos="0.098 -0.0566 -0.05">
            <joint name="ankle_4" type="hinge" axis="0.5 0.866 0" range="-75 0" springref="-20"/>
            <geom name="ankle_4" fromto="0 0 0 -0.1176 0.0678 -0.1"/>
            <site name="ankle_4a" pos="0 0 0"/>
            <site name="ankle_4b" pos="-0.1176 0.0678 -0.1"/>
          </body>
        </body>
      </body>

      <body name="rear">
        <joint name="waist_x" type="hinge" axis="1 0 0" range="-30 30" springref="0"/>
        <geom name="robot2" type="cylinder" size="0.075" fromto="-0.2 0 0 0 0 0" density="0.5"/>
        <geom name="robot2_proxy" class="proxy" type="capsule" size="0.075" fromto="-0.125 0 0 0 0 0"/>

        <body name="leg_2">
          <geom name="aux_2" fromto="-0.1 0 0 -0.2 0.1 0"/>
          <body name="aux_2" pos="-0.2 0.1 0">
            <joint name="hip_2_z" type="hinge" axis="0 0 1" range="-10 30" springref="0"/>
            <joint name="hip_2_y" type="hinge" axis="0 1 0" range="0 135" springref="0"/>
            <geom name="hip_2" fromto="0 0 0 0.098 0.0566 -0.05"/>
            <body name="shin_2" pos="0.098 0.0566 -0.05">
              <joint name="ankle_2" type="hinge" axis="-0.5 0.866 0" range="-75 0" springref="-20"/>
              <geom name="ankle_2" fromto="0 0 0 -0.1176 -0.0678 -0.1"/>
              <site name="ankle_2a" pos="0 0 0"/>
              <site name="ankle_2b" pos="-0.1176 -0.0678 -0.1"/>
            </body>
          </body>
        </body>

        <body name="leg_3">
          <geom name="aux_3" fromto="-0.1 0 0 -0.2 -0.1 0"/>
          <body name="aux_3" pos="-0.2 -0.1 0">
            <joint name="hip_3_z" type="hinge" axis="0 0 -1" range="-10 30" springref="0"/>
            <joint name="hip_3_y" type="hinge" axis="0 1 0" range="0 135" springref="0"/>
            <geom name="hip_3" fromto="0 0 0 0.098 -0.0566 -0.05"/>
            <body name="shin_3" pos="0.098 -0.0566 -0.05">
              <joint name="ankle_3" type="hinge" axis="0.5 0.866 0" range="-75 0" springref="-20"/>
              <geom name="ankle_3" fromto="0 0 0 -0.1176 0.0678 -0.1"/>
              <site name="ankle_3a" pos="0 0 0"/>
              <site name="ankle_3b" pos="-0.1176 0.0678 -0.1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <sensor>
    <accelerometer name="accelerometer" site="robot"/>
    <velocimeter name="velocimeter" site="robot"/>
    <gyro name="gyro" site="robot"/>
    <magnetometer name="magnetometer" site="robot"/>
    <touch name="touch_ankle_1a" site="ankle_1a"/>
    <touch name="touch_ankle_1b" site="ankle_1b"/>
    <touch name="touch_ankle_2a" site="ankle_2a"/>
    <touch name="touch_ankle_2b" site="ankle_2b"/>
    <touch name="touch_ankle_3a" site="ankle_3a"/>
    <touch name="touch_ankle_3b" site="ankle_3b"/>
    <touch name="touch_ankle_4a" site="ankle_4a"/>
    <touch name="touch_ankle_4b" site="ankle_4b"/>
    <jointpos name="jointpos_hip_1_z" joint="hip_1_z"/>
    <jointpos name="jointpos_hip_2_z" joint="hip_2_z"/>
    <jointpos name="jointpos_hip_3_z" joint="hip_3_z"/>
    <jointpos name="jointpos_hip_4_z" joint="hip_4_z"/>
    <jointpos name="jointpos_hip_1_y" joint="hip_1_y"/>
    <jointpos name="jointpos_hip_2_y" joint="hip_2_y"/>
    <jointpos name="jointpos_hip_3_y" joint="hip_3_y"/>
    <jointpos name="jointpos_hip_4_y" joint="hip_4_y"/>
    <jointpos name="jointpos_ankle_1" joint="ankle_1"/>
    <jointpos name="jointpos_ankle_2" joint="ankle_2"/>
    <jointpos name="jointpos_ankle_3" joint="ankle_3"/>
    <jointpos name="jointpos_ankle_4" joint="ankle_4"/>
    <jointvel name="jointvel_hip_1_z" joint="hip_1_z"/>
    <jointvel name="jointvel_hip_2_z" joint="hip_2_z"/>
    <jointvel name="jointvel_hip_3_z" joint="hip_3_z"/>
    <jointvel name="jointvel_hip_4_z" joint="hip_4_z"/>
    <jointvel name="jointvel_hip_1_y" joint="hip_1_y"/>
    <jointvel name="jointvel_hip_2_y" joint="hip_2_y"/>
    <jointvel name="jointvel_hip_3_y" joint="hip_3_y"/>
    <jointvel name="jointvel_hip_4_y" joint="hip_4_y"/>
    <jointvel name="jointvel_ankle_1" joint="ankle_1"/>
    <jointvel name="jointvel_ankle_2" joint="ankle_2"/>
    <jointvel name="jointvel_ankle_3" joint="ankle_3"/>
    <jointvel name="jointvel_ankle_4" joint="ankle_4"/>
  </sensor>
  <actuator>
    <motor name="hip_1_z" joint="hip_1_z"/>
    <motor name="hip_2_z" joint="hip_2_z"/>
    <motor name="hip_3_z" joint="hip_3_z"/>
    <motor name="hip_4_z" joint="hip_4_z"/>
    <motor name="hip_1_y" joint="hip_1_y"/>
    <motor name="hip_2_y" joint="hip_2_y"/>
    <motor name="hip_3_y" joint="hip_3_y"/>
    <motor name="hip_4_y" joint="hip_4_y"/>
    <motor name="ankle_1" joint="ankle_1"/>
    <motor name="ankle_2" joint="ankle_2"/>
    <motor name="ankle_3" joint="ankle_3"/>
    <motor name="ankle_4" joint="ankle_4"/>
  </actuator>
</mujoco>
