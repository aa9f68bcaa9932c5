<!--
  Test scene: the table arena, the Panda, and one free 4 cm box (used by the tests and benchmarks
  until the tasks exist). Contacts: box on the table, box against pads / fingers / hand.
-->
<mujoco model="box_scene">
  <include file="arena.xml"/>
  <include file="panda.xml"/>
  <custom>
    <numeric name="max_contact_points" data="16"/>
  </custom>
  <asset>
    <material name="box_red" rgba="0.85 0.2 0.15 1"/>
  </asset>
  <worldbody>
    <body name="box" pos="0 0 0.82">
      <freejoint name="box_joint"/>
      <geom name="box_g0" type="box" size="0.02 0.02 0.02" density="500" material="box_red"
            contype="0" conaffinity="0" friction="1 0.005 0.0001"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="box_g0" geom2="table_collision"/>
    <pair geom1="box_g0" geom2="finger1_pad_collision"/>
    <pair geom1="box_g0" geom2="finger2_pad_collision"/>
    <pair geom1="box_g0" geom2="finger1_collision"/>
    <pair geom1="box_g0" geom2="finger2_collision"/>
    <pair geom1="box_g0" geom2="hand_collision"/>
    <pair geom1="finger1_pad_collision" geom2="table_collision"/>
    <pair geom1="finger2_pad_collision" geom2="table_collision"/>
  </contact>
</mujoco>
