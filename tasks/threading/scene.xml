<!--
  MimicGen Threading (reference/tasks.md 2): thread the needle through the tripod's ring.
  Body frames sit at the bounding-box centres, as robosuite's CompositeObjects do, so the success
  check (needle shaft centre vs ring centre) reads the same points.
  The ring is robosuite's 20 cells of a 6x6 grid merged into 4 bars: the same solid (outer 0.024,
  opening 0.016 x 0.016, 0.01 thick along body x) with 4 collision pairs per partner instead of 20.
  `ring_center` marks the mean of the 20 cell centres, body (0, 0, 0.088).
-->
<mujoco model="threading">
  <include file="../common/arena.xml"/>
  <include file="../common/panda.xml"/>
  <custom>
    <numeric name="max_contact_points" data="32"/>
  </custom>
  <default>
    <default class="obj">
      <geom contype="0" conaffinity="0" density="100" friction="1 0.005 0.0001"/>
    </default>
  </default>
  <asset>
    <material name="needle_metal" rgba="0.7 0.72 0.75 1"/>
    <material name="needle_handle" rgba="0.8 0.25 0.2 1"/>
    <material name="tripod" rgba="0.2 0.45 0.8 1"/>
    <material name="ring" rgba="0.95 0.75 0.1 1"/>
  </asset>
  <worldbody>
    <body name="needle_obj" pos="-0.1 -0.2 0.82">
      <freejoint name="needle_joint"/>
      <geom class="obj" name="needle_obj_needle" type="box" size="0.005 0.06 0.005" pos="0 -0.02 0"
            friction="0.3 0.005 0.0001" material="needle_metal"/>
      <geom class="obj" name="needle_obj_handle" type="box" size="0.02 0.02 0.02" pos="0 0.06 0"
            material="needle_handle"/>
    </body>
    <body name="tripod_obj" pos="0 0.15 0.901">
      <freejoint name="tripod_joint"/>
      <site name="ring_center" pos="0 0 0.088" size="0.002" group="4"/>
      <geom class="obj" name="tripod_obj_ring_top" type="box" size="0.005 0.012 0.002"
            pos="0 0 0.098" friction="0.3 0.005 0.0001" material="ring"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_ring_bottom" type="box" size="0.005 0.012 0.002"
            pos="0 0 0.078" friction="0.3 0.005 0.0001" material="ring"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_ring_left" type="box" size="0.005 0.002 0.008"
            pos="0 -0.010 0.088" friction="0.3 0.005 0.0001" material="ring"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_ring_right" type="box" size="0.005 0.002 0.008"
            pos="0 0.010 0.088" friction="0.3 0.005 0.0001" material="ring"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <!-- Legs lean 30 degrees towards the centre (axis = 0.5 * towards-centre + 0.866 * z). -->
      <geom class="obj" name="tripod_obj_tripod_0" type="capsule" size="0.01 0.03"
            pos="-0.04 -0.04 -0.06" zaxis="0.353553 0.353553 0.866025" material="tripod"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_tripod_1" type="capsule" size="0.01 0.03"
            pos="-0.04 0.04 -0.06" zaxis="0.353553 -0.353553 0.866025" material="tripod"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_tripod_2" type="capsule" size="0.01 0.03"
            pos="0.04 0 -0.06" zaxis="-0.5 0 0.866025" material="tripod"
            solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_post_0" type="box" size="0.05 0.05 0.005"
            pos="0 0 -0.015" material="tripod" solref="0.02 1" solimp="0.9 0.95 0.001"/>
      <geom class="obj" name="tripod_obj_post_1" type="box" size="0.005 0.005 0.043"
            pos="0 0 0.033" material="tripod" solref="0.02 1" solimp="0.9 0.95 0.001"/>
    </body>
  </worldbody>
  <contact>
    <!-- Objects on the table. -->
    <pair geom1="needle_obj_needle" geom2="table_collision"/>
    <pair geom1="needle_obj_handle" geom2="table_collision"/>
    <pair geom1="tripod_obj_tripod_0" geom2="table_collision"/>
    <pair geom1="tripod_obj_tripod_1" geom2="table_collision"/>
    <pair geom1="tripod_obj_tripod_2" geom2="table_collision"/>
    <pair geom1="tripod_obj_post_0" geom2="table_collision"/>
    <!-- Gripper and needle. -->
    <pair geom1="needle_obj_needle" geom2="finger1_pad_collision"/>
    <pair geom1="needle_obj_needle" geom2="finger2_pad_collision"/>
    <pair geom1="needle_obj_handle" geom2="finger1_pad_collision"/>
    <pair geom1="needle_obj_handle" geom2="finger2_pad_collision"/>
    <pair geom1="needle_obj_needle" geom2="finger1_collision"/>
    <pair geom1="needle_obj_needle" geom2="finger2_collision"/>
    <pair geom1="needle_obj_handle" geom2="finger1_collision"/>
    <pair geom1="needle_obj_handle" geom2="finger2_collision"/>
    <pair geom1="needle_obj_handle" geom2="hand_collision"/>
    <!-- Needle through the ring; the handle cannot pass it. -->
    <pair geom1="needle_obj_needle" geom2="tripod_obj_ring_top"/>
    <pair geom1="needle_obj_needle" geom2="tripod_obj_ring_bottom"/>
    <pair geom1="needle_obj_needle" geom2="tripod_obj_ring_left"/>
    <pair geom1="needle_obj_needle" geom2="tripod_obj_ring_right"/>
    <pair geom1="needle_obj_needle" geom2="tripod_obj_post_1"/>
    <pair geom1="needle_obj_handle" geom2="tripod_obj_ring_top"/>
    <pair geom1="needle_obj_handle" geom2="tripod_obj_post_1"/>
    <!-- Gripper knocking the tripod. -->
    <pair geom1="tripod_obj_post_1" geom2="finger1_collision"/>
    <pair geom1="tripod_obj_post_1" geom2="finger2_collision"/>
    <pair geom1="tripod_obj_ring_top" geom2="hand_collision"/>
    <!-- The hand and fingers meet the tripod's ring and post instead of passing through. -->
    <pair geom1="tripod_obj_ring_top" geom2="finger1_collision"/>
    <pair geom1="tripod_obj_ring_top" geom2="finger2_collision"/>
    <pair geom1="tripod_obj_ring_left" geom2="hand_collision"/>
    <pair geom1="tripod_obj_ring_left" geom2="finger1_collision"/>
    <pair geom1="tripod_obj_ring_left" geom2="finger2_collision"/>
    <pair geom1="tripod_obj_ring_right" geom2="hand_collision"/>
    <pair geom1="tripod_obj_ring_right" geom2="finger1_collision"/>
    <pair geom1="tripod_obj_ring_right" geom2="finger2_collision"/>
    <pair geom1="tripod_obj_ring_bottom" geom2="hand_collision"/>
    <pair geom1="tripod_obj_ring_bottom" geom2="finger1_collision"/>
    <pair geom1="tripod_obj_ring_bottom" geom2="finger2_collision"/>
    <pair geom1="tripod_obj_post_1" geom2="hand_collision"/>
    <pair geom1="tripod_obj_post_1" geom2="link7_collision"/>
    <!-- Fingers on the table. -->
    <pair geom1="finger1_pad_collision" geom2="table_collision"/>
    <pair geom1="finger2_pad_collision" geom2="table_collision"/>
  </contact>
</mujoco>
