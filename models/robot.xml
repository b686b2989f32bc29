<!--
  The maze robot: a small differential-drive base.

  Two driven wheels share one axle across the middle of a round chassis; two frictionless
  caster balls, one in front and one behind, keep it level so it can drive forwards and
  backwards alike. Each wheel has a velocity actuator with a torque limit, so a command is a
  wheel speed in rad/s and the motor cannot spin a wheel faster than the floor allows.

  Frame: the robot body's origin is the middle of the axle; +x is forward, +y is the left wheel,
  +z is up. Positive wheel speed drives the robot forward.

  This file is a complete model (it loads and simulates on its own); maze_mujoco.scene loads it
  with mujoco.MjSpec and adds the floor, walls, traps and treasure of a layout around it.
-->
<mujoco model="maze_robot">
  <compiler angle="radian" autolimits="true"/>

  <!--
    Stable wheeled contact: implicitfast integrates the actuators' velocity feedback
    implicitly, elliptic friction cones with a high impratio stop wheels from creeping
    sideways, and a 2 ms step resolves the wheel-floor contact without jitter.
  -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="2048"/>
  </visual>

  <default>
    <default class="robot">
      <!-- The robot collides with the floor (conaffinity 1) and walls, never with itself. -->
      <geom contype="2" conaffinity="1" condim="3"/>
      <default class="wheel">
        <!-- Rubber on the floor: high sliding friction, tiny torsional and rolling friction. -->
        <geom type="cylinder" size="0.04 0.012" zaxis="0 1 0" mass="0.1"
              friction="1.2 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
        <joint type="hinge" axis="0 1 0" damping="0.001" armature="0.0002"/>
      </default>
      <default class="caster">
        <!-- condim 1: a frictionless point contact, the ball rolls freely in any direction. -->
        <geom type="sphere" size="0.015" condim="1" mass="0.02" rgba="0.6 0.6 0.6 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- The robot starts with its axle 0.04 m above the floor: wheels resting on it. -->
    <body name="robot" pos="0 0 0.04" childclass="robot">
      <freejoint name="robot"/>
      <!-- Chassis: a 1 kg disc with a low centre of mass. -->
      <geom name="chassis" type="cylinder" size="0.1 0.02" pos="0 0 0.015" mass="1.0"
            rgba="0.15 0.35 0.85 1"/>
      <!-- A nose on the forward side, so pictures show the heading. -->
      <geom name="nose" type="box" size="0.02 0.03 0.006" pos="0.085 0 0.04" mass="0.01"
            contype="0" conaffinity="0" rgba="1 1 1 1"/>
      <site name="centre" pos="0 0 0"/>

      <body name="left_wheel" pos="0 0.115 0">
        <joint name="left_wheel" class="wheel"/>
        <geom name="left_wheel" class="wheel"/>
      </body>
      <body name="right_wheel" pos="0 -0.115 0">
        <joint name="right_wheel" class="wheel"/>
        <geom name="right_wheel" class="wheel"/>
      </body>

      <!--
        Caster balls hang 3 mm above the floor when the robot is level: the wheels always carry
        the weight (and so the traction), the casters only catch the chassis when it pitches.
      -->
      <geom name="front_caster" class="caster" pos="0.075 0 -0.022"/>
      <geom name="rear_caster" class="caster" pos="-0.075 0 -0.022"/>

      <!-- Follows the robot's position (not its heading), from behind-south and above. -->
      <camera name="follow" mode="trackcom" pos="0 -0.9 1.0" xyaxes="1 0 0 0 0.74 0.67"
              fovy="60"/>
    </body>
  </worldbody>

  <actuator>
    <!--
      Velocity servos: torque = kv * (command - wheel speed), clipped to +-0.15 N m, which is
      about what the tyres can pass to the floor without spinning. Commands up to 20 rad/s,
      0.8 m/s at the rim.
    -->
    <velocity name="left_wheel" joint="left_wheel" kv="0.1" ctrlrange="-20 20"
              forcerange="-0.15 0.15"/>
    <velocity name="right_wheel" joint="right_wheel" kv="0.1" ctrlrange="-20 20"
              forcerange="-0.15 0.15"/>
  </actuator>

  <sensor>
    <jointvel name="left_wheel_speed" joint="left_wheel"/>
    <jointvel name="right_wheel_speed" joint="right_wheel"/>
  </sensor>
</mujoco>
