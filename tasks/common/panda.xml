<!--
  Franka Panda with the PandaGripper, rebuilt from robosuite v1.4.1 for MJX.

  Kinematics, joint ranges and dynamics, inertials, base placement, the gripper and its pads follow
  reference/tasks.md 1.3-1.4. Every geom is a primitive (box / capsule / sphere), used both for
  drawing and, where a <pair> in the scene names it, for collision: the default class turns all
  automatic collisions off, so a scene lists exactly the contacts it pays for.
  Body and geom names match robosuite's (without the "robot0_" / "gripper0_" prefixes).
-->
<mujoco model="panda">
  <default>
    <default class="panda">
      <joint axis="0 0 1" frictionloss="0.1"/>
      <geom contype="0" conaffinity="0" group="1" material="panda_white"/>
      <motor ctrllimited="true"/>
      <default class="panda_dark">
        <geom material="panda_dark"/>
      </default>
      <default class="finger">
        <joint type="slide" axis="0 1 0" damping="100" armature="1.0" frictionloss="1.0"/>
        <geom material="panda_dark" friction="1 0.005 0.0001" condim="4"/>
      </default>
      <default class="pad">
        <geom type="box" size="0.008 0.004 0.008" friction="2 0.05 0.0001" solref="0.01 0.5"
              material="panda_pad"/>
      </default>
      <default class="mount">
        <geom type="box" material="mount_dark" group="2"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="panda_white" rgba="0.92 0.92 0.95 1"/>
    <material name="panda_dark" rgba="0.25 0.25 0.28 1"/>
    <material name="panda_pad" rgba="0.55 0.55 0.6 1"/>
    <material name="mount_dark" rgba="0.12 0.12 0.12 1"/>
  </asset>

  <worldbody>
    <!-- RethinkMount (visual only), root at world z 0.922 -->
    <body name="mount" pos="-0.56 0 0.922" childclass="panda">
      <geom class="mount" name="mount_controller" size="0.11 0.2 0.265" pos="-0.325 0 -0.38"/>
      <geom class="mount" name="mount_feet" size="0.385 0.35 0.155" pos="-0.1225 0 -0.758"/>
      <geom class="mount" name="mount_pedestal" size="0.16 0.16 0.31" pos="-0.02 0 -0.29"/>
    </body>

    <body name="link0" pos="-0.56 0 0.912" childclass="panda">
      <inertial pos="0 0 0.05" mass="4" diaginertia="0.4 0.4 0.4"/>
      <geom name="link0_collision" type="capsule" size="0.07" fromto="-0.04 0 0.05 0 0 0.14"/>
      <body name="link1" pos="0 0 0.333">
        <inertial pos="0 0 -0.07" mass="3" diaginertia="0.3 0.3 0.3"/>
        <joint name="joint1" range="-2.8973 2.8973" damping="0.1" armature="5.0"/>
        <geom name="link1_collision" type="capsule" size="0.065" fromto="0 0 -0.19 0 0 -0.03"/>
        <body name="link2" quat="0.707107 -0.707107 0 0">
          <inertial pos="0 -0.1 0" mass="3" diaginertia="0.3 0.3 0.3"/>
          <joint name="joint2" range="-1.7628 1.7628" damping="0.1" armature="2.5"/>
          <geom name="link2_collision" type="capsule" size="0.065" fromto="0 0 0 0 -0.2 0"/>
          <body name="link3" pos="0 -0.316 0" quat="0.707107 0.707107 0 0">
            <inertial pos="0.04 0 -0.05" mass="2" diaginertia="0.2 0.2 0.2"/>
            <joint name="joint3" range="-2.8973 2.8973" damping="0.1" armature="1.6666667"/>
            <geom name="link3_collision" type="capsule" size="0.06" fromto="0 0 -0.12 0.0825 0 0"/>
            <body name="link4" pos="0.0825 0 0" quat="0.707107 0.707107 0 0">
              <inertial pos="-0.04 0.05 0" mass="2" diaginertia="0.2 0.2 0.2"/>
              <joint name="joint4" range="-3.0718 -0.0698" damping="0.1" armature="1.25"/>
              <geom name="link4_collision" type="capsule" size="0.06" fromto="0 0 0 -0.0825 0.1 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.707107 -0.707107 0 0">
                <inertial pos="0 0 -0.15" mass="2" diaginertia="0.2 0.2 0.2"/>
                <joint name="joint5" range="-2.8973 2.8973" damping="0.1" armature="1.0"/>
                <geom name="link5_collision" type="capsule" size="0.055" fromto="0 0.03 -0.26 0 0.06 -0.04"/>
                <body name="link6" quat="0.707107 0.707107 0 0">
                  <inertial pos="0.06 0 0" mass="1.5" diaginertia="0.1 0.1 0.1"/>
                  <joint name="joint6" range="-0.0175 3.7525" damping="0.01" armature="0.8333333"/>
                  <geom name="link6_collision" type="capsule" size="0.05" fromto="0 0 -0.03 0.088 0 0"/>
                  <body name="link7" pos="0.088 0 0" quat="0.707107 0.707107 0 0">
                    <inertial pos="0 0 0.08" mass="0.5" diaginertia="0.05 0.05 0.05"/>
                    <joint name="joint7" range="-2.8973 2.8973" damping="0.01" armature="0.7142857"/>
                    <geom name="link7_collision" class="panda_dark" type="capsule" size="0.045"
                          fromto="0 0 0.0 0 0 0.08"/>
                    <body name="right_hand" pos="0 0 0.1065" quat="0.924 0 0 -0.383">
                      <inertial pos="0 0 0" mass="0.5" diaginertia="0.05 0.05 0.05"/>
                      <camera name="robot0_eye_in_hand" pos="0.05 0 0" quat="0 0.707108 0.707108 0"
                              fovy="75"/>
                      <body name="right_gripper" quat="0.707107 0 0 -0.707107">
                        <inertial pos="0 0 0.17" quat="0.707107 0.707107 0 0" mass="0.3"
                                  diaginertia="0.09 0.07 0.05"/>
                        <geom name="hand_collision" type="box" size="0.1 0.016 0.03" pos="0 0 0.035"/>
                        <site name="grip_site" pos="0 0 0.097" size="0.004" rgba="1 0 0 0.5"
                              group="4"/>
                        <body name="leftfinger" pos="0 0 0.0524" quat="0.707107 0 0 0.707107"
                              childclass="finger">
                          <inertial pos="0 0 0.05" mass="0.1" diaginertia="0.01 0.01 0.005"/>
                          <joint name="finger_joint1" range="0 0.04"/>
                          <geom name="finger1_collision" type="box" size="0.01 0.0065 0.025"
                                pos="0 0.014 0.025"/>
                          <body name="finger_joint1_tip" pos="0 0.0085 0.056">
                            <inertial pos="0 0 0" mass="0.01" diaginertia="0.01 0.01 0.01"/>
                            <geom name="finger1_pad_collision" class="pad" pos="0 -0.005 -0.015"/>
                          </body>
                        </body>
                        <body name="rightfinger" pos="0 0 0.0524" quat="0.707107 0 0 0.707107"
                              childclass="finger">
                          <inertial pos="0 0 0.05" mass="0.1" diaginertia="0.01 0.01 0.005"/>
                          <joint name="finger_joint2" range="-0.04 0"/>
                          <geom name="finger2_collision" type="box" size="0.01 0.0065 0.025"
                                pos="0 -0.014 0.025"/>
                          <body name="finger_joint2_tip" pos="0 -0.0085 0.056">
                            <inertial pos="0 0 0" mass="0.01" diaginertia="0.01 0.01 0.01"/>
                            <geom name="finger2_pad_collision" class="pad" pos="0 0.005 -0.015"/>
                          </body>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Arm: torque motors (the OSC / joint controllers compute torques); robosuite's limits. -->
    <motor name="torq_j1" joint="joint1" class="panda" ctrlrange="-80 80"/>
    <motor name="torq_j2" joint="joint2" class="panda" ctrlrange="-80 80"/>
    <motor name="torq_j3" joint="joint3" class="panda" ctrlrange="-80 80"/>
    <motor name="torq_j4" joint="joint4" class="panda" ctrlrange="-80 80"/>
    <motor name="torq_j5" joint="joint5" class="panda" ctrlrange="-80 80"/>
    <motor name="torq_j6" joint="joint6" class="panda" ctrlrange="-12 12"/>
    <motor name="torq_j7" joint="joint7" class="panda" ctrlrange="-12 12"/>
    <!-- Gripper: position servos, kp 1000, force limit 20 N. -->
    <position name="gripper_finger_j1" joint="finger_joint1" kp="1000" ctrlrange="0 0.04"
              forcerange="-20 20" ctrllimited="true" forcelimited="true"/>
    <position name="gripper_finger_j2" joint="finger_joint2" kp="1000" ctrlrange="-0.04 0"
              forcerange="-20 20" ctrllimited="true" forcelimited="true"/>
  </actuator>

</mujoco>
