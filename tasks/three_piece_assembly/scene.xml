<!--
  MimicGen Three Piece Assembly (reference/tasks.md 4): put piece_1 into the base's hole, then
  piece_2 over piece_1's ridge. robosuite builds each piece from cubes (BoxPatternObject); here
  the cubes of each solid part are merged into one box, same outer shape, same mass, and the body
  frames sit at the bounding-box centres as robosuite's do, so the success check reads the same
  points:
    base     frame 0.19 x 0.19 x 0.038, hole 0.114 x 0.114, 4 bars, density 10000 (8.8 kg);
    piece_1  plate 0.102 x 0.102 x 0.034 + ridge 0.034 (x) x 0.102 (y) x 0.068 on top (59 g);
    piece_2  two legs 0.04 x 0.12 x 0.08 around a 0.04 slot, plate 0.12 x 0.12 x 0.04, knob
             0.04 cube on top (141 g).
  Seated, piece_2's legs rest on the base's rim (3 mm overlap), 1 mm inside the success band.
-->
<mujoco model="three_piece_assembly">
  <include file="../common/arena.xml"/>
  <include file="../common/panda.xml"/>
  <!-- impratio 1 (arena: robosuite's 20), as Coffee: with 20 a seated piece_2, perched on the base's rim by
       its 3 mm leg overlap, yawed 4 degrees and walked 2.5 cm out of the success band within 10
       control steps; with 1 it rests still (tests/test_three_piece_assembly.py). -->
  <option impratio="1"/>
  <custom>
    <numeric name="max_contact_points" data="40"/>
  </custom>
  <default>
    <default class="obj">
      <geom type="box" contype="0" conaffinity="0" density="100" friction="1 0.005 0.0001"/>
    </default>
  </default>
  <asset>
    <material name="base" rgba="0.45 0.3 0.2 1"/>
    <material name="piece_1" rgba="0.2 0.6 0.3 1"/>
    <material name="piece_2" rgba="0.25 0.4 0.85 1"/>
  </asset>
  <worldbody>
    <body name="base" pos="0 0 0.82">
      <freejoint name="base_joint"/>
      <geom class="obj" name="base_bar_py" size="0.095 0.019 0.019" pos="0 0.076 0"
            density="10000" material="base"/>
      <geom class="obj" name="base_bar_ny" size="0.095 0.019 0.019" pos="0 -0.076 0"
            density="10000" material="base"/>
      <geom class="obj" name="base_bar_px" size="0.019 0.057 0.019" pos="0.076 0 0"
            density="10000" material="base"/>
      <geom class="obj" name="base_bar_nx" size="0.019 0.057 0.019" pos="-0.076 0 0"
            density="10000" material="base"/>
    </body>
    <body name="piece_1" pos="-0.15 0.15 0.852">
      <freejoint name="piece_1_joint"/>
      <geom class="obj" name="piece_1_plate" size="0.051 0.051 0.017" pos="0 0 -0.034"
            material="piece_1"/>
      <geom class="obj" name="piece_1_ridge" size="0.017 0.051 0.034" pos="0 0 0.017"
            material="piece_1"/>
    </body>
    <body name="piece_2" pos="0.15 -0.15 0.881">
      <freejoint name="piece_2_joint"/>
      <geom class="obj" name="piece_2_leg_px" size="0.02 0.06 0.04" pos="0.04 0 -0.04"
            material="piece_2"/>
      <geom class="obj" name="piece_2_leg_nx" size="0.02 0.06 0.04" pos="-0.04 0 -0.04"
            material="piece_2"/>
      <geom class="obj" name="piece_2_plate" size="0.06 0.06 0.02" pos="0 0 0.02"
            material="piece_2"/>
      <geom class="obj" name="piece_2_knob" size="0.02 0.02 0.02" pos="0 0 0.06"
            material="piece_2"/>
    </body>
  </worldbody>
  <contact>
    <!-- Everything on the table. -->
    <pair geom1="base_bar_py" geom2="table_collision"/>
    <pair geom1="base_bar_ny" geom2="table_collision"/>
    <pair geom1="base_bar_px" geom2="table_collision"/>
    <pair geom1="base_bar_nx" geom2="table_collision"/>
    <pair geom1="piece_1_plate" geom2="table_collision"/>
    <pair geom1="piece_2_leg_px" geom2="table_collision"/>
    <pair geom1="piece_2_leg_nx" geom2="table_collision"/>
    <pair geom1="piece_2_plate" geom2="table_collision"/>
    <!-- piece_1 in the base's hole (its plate meets the bars). -->
    <pair geom1="piece_1_plate" geom2="base_bar_py"/>
    <pair geom1="piece_1_plate" geom2="base_bar_ny"/>
    <pair geom1="piece_1_plate" geom2="base_bar_px"/>
    <pair geom1="piece_1_plate" geom2="base_bar_nx"/>
    <!-- piece_2 over piece_1 and onto the base's rim. -->
    <pair geom1="piece_2_leg_px" geom2="base_bar_py"/>
    <pair geom1="piece_2_leg_px" geom2="base_bar_ny"/>
    <pair geom1="piece_2_leg_px" geom2="base_bar_px"/>
    <pair geom1="piece_2_leg_nx" geom2="base_bar_py"/>
    <pair geom1="piece_2_leg_nx" geom2="base_bar_ny"/>
    <pair geom1="piece_2_leg_nx" geom2="base_bar_nx"/>
    <pair geom1="piece_2_leg_px" geom2="piece_1_plate"/>
    <pair geom1="piece_2_leg_nx" geom2="piece_1_plate"/>
    <pair geom1="piece_2_leg_px" geom2="piece_1_ridge"/>
    <pair geom1="piece_2_leg_nx" geom2="piece_1_ridge"/>
    <pair geom1="piece_2_plate" geom2="piece_1_ridge"/>
    <!-- The gripper and the parts it holds (piece_1 by its ridge, piece_2 by its knob). The pad
         pairs have torsional friction (condim 4, as Coffee's pod): with condim 3 piece_1 swung
         about the pads' axis while carried and reached the hole tilted by 7-25 degrees, which
         jammed it between the bars in 3 of 16 D2 demos. -->
    <pair geom1="piece_1_ridge" geom2="finger1_pad_collision"/>
    <pair geom1="piece_1_ridge" geom2="finger2_pad_collision"/>
    <pair geom1="piece_1_ridge" geom2="finger1_collision"/>
    <pair geom1="piece_1_ridge" geom2="finger2_collision"/>
    <pair geom1="piece_1_ridge" geom2="hand_collision"/>
    <pair geom1="piece_1_plate" geom2="finger1_pad_collision"/>
    <pair geom1="piece_1_plate" geom2="finger2_pad_collision"/>
    <pair geom1="piece_2_knob" geom2="finger1_pad_collision"/>
    <pair geom1="piece_2_knob" geom2="finger2_pad_collision"/>
    <pair geom1="piece_2_knob" geom2="finger1_collision"/>
    <pair geom1="piece_2_knob" geom2="finger2_collision"/>
    <pair geom1="piece_2_knob" geom2="hand_collision"/>
    <pair geom1="piece_2_plate" geom2="finger1_pad_collision"/>
    <pair geom1="piece_2_plate" geom2="finger2_pad_collision"/>
    <!-- The fingers meet the base's bars and piece_2's legs instead of passing through. -->
    <pair geom1="base_bar_py" geom2="finger1_collision"/>
    <pair geom1="base_bar_py" geom2="finger2_collision"/>
    <pair geom1="base_bar_ny" geom2="finger1_collision"/>
    <pair geom1="base_bar_ny" geom2="finger2_collision"/>
    <pair geom1="base_bar_px" geom2="finger1_collision"/>
    <pair geom1="base_bar_px" geom2="finger2_collision"/>
    <pair geom1="base_bar_nx" geom2="finger1_collision"/>
    <pair geom1="base_bar_nx" geom2="finger2_collision"/>
    <pair geom1="piece_2_leg_px" geom2="finger1_collision"/>
    <pair geom1="piece_2_leg_px" geom2="finger2_collision"/>
    <pair geom1="piece_2_leg_nx" geom2="finger1_collision"/>
    <pair geom1="piece_2_leg_nx" geom2="finger2_collision"/>
    <!-- Fingers on the table and the base's rim. -->
    <pair geom1="finger1_pad_collision" geom2="table_collision"/>
    <pair geom1="finger2_pad_collision" geom2="table_collision"/>
  </contact>
</mujoco>
