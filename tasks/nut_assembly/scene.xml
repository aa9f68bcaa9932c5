<!--
  robosuite Nut Assembly (reference/tasks.md 5): put the square nut on the square peg and the round
  nut on the round peg.
  Geometry and contact parameters are robosuite's, with two changes for MJX:
    - the round peg is a capsule (r 0.02, the same 0.2 m span) instead of a cylinder, which MJX
      cannot collide with boxes; its rounded top only helps a nut onto it;
    - the table top is at z = 0.8 (this arena's), not 0.82, so the pegs sit 0.02 lower than
      robosuite's (centre at table + 0.03) and stand the same 0.13 m above the table.
  Nuts: density 100, condim 4, solref (0.02, 1), solimp (0.998, 0.998, 0.001), friction
  (0.95, 0.3, 0.1), free-joint damping 0.0005; the first wall (-x, robosuite square-nut.xml) has
  rolling friction 0.2.
-->
<mujoco model="nut_assembly">
  <include file="../common/arena.xml"/>
  <include file="../common/panda.xml"/>
  <!-- impratio 1 (arena: robosuite's 20), as Coffee and Three Piece Assembly. -->
  <option impratio="1"/>
  <custom>
    <numeric name="max_contact_points" data="32"/>
  </custom>
  <default>
    <default class="nut">
      <geom type="box" contype="0" conaffinity="0" density="100" condim="4" solref="0.02 1" solimp="0.998 0.998 0.001" friction="0.95 0.3 0.1"/>
    </default>
  </default>
  <asset>
    <material name="peg" rgba="0.5 0.5 0.55 1"/>
    <material name="square_nut" rgba="0.85 0.6 0.15 1"/>
    <material name="round_nut" rgba="0.3 0.55 0.85 1"/>
  </asset>
  <worldbody>
    <body name="square_peg" pos="0.23 0.1 0.83">
      <geom name="peg1" type="box" size="0.016 0.016 0.1" friction="1 0.005 0.0001"
            contype="0" conaffinity="0" material="peg"/>
    </body>
    <body name="round_peg" pos="0.23 -0.1 0.83">
      <geom name="peg2" type="capsule" size="0.02 0.08" friction="1 0.005 0.0001"
            contype="0" conaffinity="0" material="peg"/>
    </body>
    <body name="square_nut" pos="-0.11 0.15 0.81">
      <joint name="square_nut_joint" type="free" damping="0.0005"/>
      <geom class="nut" name="square_nut_wall_px" size="0.0105 0.04375 0.01" pos="0.03325 0 0" material="square_nut"/>
      <geom class="nut" name="square_nut_wall_nx" size="0.0105 0.04375 0.01" pos="-0.03325 0 0" material="square_nut" friction="0.95 0.3 0.2"/>
      <geom class="nut" name="square_nut_wall_py" size="0.03125 0.0105 0.01" pos="0 0.03325 0" material="square_nut"/>
      <geom class="nut" name="square_nut_wall_ny" size="0.03125 0.0105 0.01" pos="0 -0.03325 0" material="square_nut"/>
      <geom class="nut" name="square_nut_handle" size="0.02525 0.015875 0.01" pos="0.054 0 0" material="square_nut"/>
      <site name="square_nut_handle_site" pos="0.054 0 0" size="0.003" group="4"/>
    </body>
    <body name="round_nut" pos="-0.11 -0.15 0.81">
      <joint name="round_nut_joint" type="free" damping="0.0005"/>
      <geom class="nut" name="round_nut_side_0" size="0.01125 0.0225 0.01" pos="0.04245 0.00000 0" quat="1.000000 0 0 0.000000" material="round_nut"/>
      <geom class="nut" name="round_nut_side_1" size="0.01125 0.0225 0.01" pos="0.03000 0.03000 0" quat="0.923880 0 0 0.382683" material="round_nut"/>
      <geom class="nut" name="round_nut_side_2" size="0.01125 0.0225 0.01" pos="0.00000 0.04245 0" quat="0.707107 0 0 0.707107" material="round_nut"/>
      <geom class="nut" name="round_nut_side_3" size="0.01125 0.0225 0.01" pos="-0.03000 0.03000 0" quat="0.382683 0 0 0.923880" material="round_nut"/>
      <geom class="nut" name="round_nut_side_4" size="0.01125 0.0225 0.01" pos="-0.04245 0.00000 0" quat="0.000000 0 0 1.000000" material="round_nut"/>
      <geom class="nut" name="round_nut_side_5" size="0.01125 0.0225 0.01" pos="-0.03000 -0.03000 0" quat="-0.382683 0 0 0.923880" material="round_nut"/>
      <geom class="nut" name="round_nut_side_6" size="0.01125 0.0225 0.01" pos="-0.00000 -0.04245 0" quat="-0.707107 0 0 0.707107" material="round_nut"/>
      <geom class="nut" name="round_nut_side_7" size="0.01125 0.0225 0.01" pos="0.03000 -0.03000 0" quat="-0.923880 0 0 0.382683" material="round_nut"/>
      <geom class="nut" name="round_nut_handle" size="0.02525 0.015875 0.01" pos="0.06 0 0" material="round_nut"/>
      <site name="round_nut_handle_site" pos="0.06 0 0" size="0.003" group="4"/>
    </body>
  </worldbody>
  <contact>
    <!-- Nuts on the table. -->
    <pair geom1="square_nut_wall_px" geom2="table_collision"/>
    <pair geom1="square_nut_wall_nx" geom2="table_collision"/>
    <pair geom1="square_nut_wall_py" geom2="table_collision"/>
    <pair geom1="square_nut_wall_ny" geom2="table_collision"/>
    <pair geom1="square_nut_handle" geom2="table_collision"/>
    <pair geom1="round_nut_side_0" geom2="table_collision"/>
    <pair geom1="round_nut_side_1" geom2="table_collision"/>
    <pair geom1="round_nut_side_2" geom2="table_collision"/>
    <pair geom1="round_nut_side_3" geom2="table_collision"/>
    <pair geom1="round_nut_side_4" geom2="table_collision"/>
    <pair geom1="round_nut_side_5" geom2="table_collision"/>
    <pair geom1="round_nut_side_6" geom2="table_collision"/>
    <pair geom1="round_nut_side_7" geom2="table_collision"/>
    <pair geom1="round_nut_handle" geom2="table_collision"/>
    <!-- Nuts on both pegs (a nut carried past the other peg collides with it too). -->
    <pair geom1="square_nut_wall_px" geom2="peg1"/>
    <pair geom1="square_nut_wall_nx" geom2="peg1"/>
    <pair geom1="square_nut_wall_py" geom2="peg1"/>
    <pair geom1="square_nut_wall_ny" geom2="peg1"/>
    <pair geom1="square_nut_handle" geom2="peg1"/>
    <pair geom1="round_nut_side_0" geom2="peg1"/>
    <pair geom1="round_nut_side_1" geom2="peg1"/>
    <pair geom1="round_nut_side_2" geom2="peg1"/>
    <pair geom1="round_nut_side_3" geom2="peg1"/>
    <pair geom1="round_nut_side_4" geom2="peg1"/>
    <pair geom1="round_nut_side_5" geom2="peg1"/>
    <pair geom1="round_nut_side_6" geom2="peg1"/>
    <pair geom1="round_nut_side_7" geom2="peg1"/>
    <pair geom1="round_nut_handle" geom2="peg1"/>
    <pair geom1="square_nut_wall_px" geom2="peg2"/>
    <pair geom1="square_nut_wall_nx" geom2="peg2"/>
    <pair geom1="square_nut_wall_py" geom2="peg2"/>
    <pair geom1="square_nut_wall_ny" geom2="peg2"/>
    <pair geom1="square_nut_handle" geom2="peg2"/>
    <pair geom1="round_nut_side_0" geom2="peg2"/>
    <pair geom1="round_nut_side_1" geom2="peg2"/>
    <pair geom1="round_nut_side_2" geom2="peg2"/>
    <pair geom1="round_nut_side_3" geom2="peg2"/>
    <pair geom1="round_nut_side_4" geom2="peg2"/>
    <pair geom1="round_nut_side_5" geom2="peg2"/>
    <pair geom1="round_nut_side_6" geom2="peg2"/>
    <pair geom1="round_nut_side_7" geom2="peg2"/>
    <pair geom1="round_nut_handle" geom2="peg2"/>
    <!-- The gripper and the handles; pad pairs with torsional friction (condim 4), stiff: with
         MuJoCo's default solref/solimp the nut, held by its handle 5-6 cm off its centre, crept
         round in the pads by 35-88 degrees in scripted D2 episodes (2/4 succeeded), with these by
         8-30 degrees (4/4; CPU, 2026-12-14). -->
    <pair geom1="square_nut_handle" geom2="finger1_pad_collision"/>
    <pair geom1="square_nut_handle" geom2="finger2_pad_collision"/>
    <pair geom1="square_nut_handle" geom2="finger1_collision"/>
    <pair geom1="square_nut_handle" geom2="finger2_collision"/>
    <pair geom1="square_nut_handle" geom2="hand_collision"/>
    <pair geom1="round_nut_handle" geom2="finger1_pad_collision"/>
    <pair geom1="round_nut_handle" geom2="finger2_pad_collision"/>
    <pair geom1="round_nut_handle" geom2="finger1_collision"/>
    <pair geom1="round_nut_handle" geom2="finger2_collision"/>
    <pair geom1="round_nut_handle" geom2="hand_collision"/>
    <!-- Fingers on the table and the pegs. -->
    <pair geom1="finger1_pad_collision" geom2="table_collision"/>
    <pair geom1="finger1_pad_collision" geom2="peg1"/>
    <pair geom1="finger1_pad_collision" geom2="peg2"/>
    <pair geom1="finger2_pad_collision" geom2="table_collision"/>
    <pair geom1="finger2_pad_collision" geom2="peg1"/>
    <pair geom1="finger2_pad_collision" geom2="peg2"/>
    <!-- The hand and fingers meet the pegs and the nuts' walls instead of passing through. -->
    <pair geom1="peg1" geom2="hand_collision"/>
    <pair geom1="peg1" geom2="finger1_collision"/>
    <pair geom1="peg1" geom2="finger2_collision"/>
    <pair geom1="peg2" geom2="hand_collision"/>
    <pair geom1="peg2" geom2="finger1_collision"/>
    <pair geom1="peg2" geom2="finger2_collision"/>
    <pair geom1="square_nut_wall_px" geom2="finger1_collision"/>
    <pair geom1="square_nut_wall_px" geom2="finger2_collision"/>
    <pair geom1="square_nut_wall_nx" geom2="finger1_collision"/>
    <pair geom1="square_nut_wall_nx" geom2="finger2_collision"/>
    <pair geom1="square_nut_wall_py" geom2="finger1_collision"/>
    <pair geom1="square_nut_wall_py" geom2="finger2_collision"/>
    <pair geom1="square_nut_wall_ny" geom2="finger1_collision"/>
    <pair geom1="square_nut_wall_ny" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_0" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_0" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_1" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_1" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_2" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_2" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_3" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_3" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_4" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_4" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_5" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_5" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_6" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_6" geom2="finger2_collision"/>
    <pair geom1="round_nut_side_7" geom2="finger1_collision"/>
    <pair geom1="round_nut_side_7" geom2="finger2_collision"/>
  </contact>
</mujoco>
