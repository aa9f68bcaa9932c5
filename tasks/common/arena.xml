<!--
  robosuite TableArena for MJX: 0.8 x 0.8 x 0.05 table with its top at z = 0.8, a floor, lights and
  the fixed cameras (reference/tasks.md 1.2, 1.7). Physics options are robosuite's (base.xml): 2 ms
  timestep, Euler with implicit joint damping (eulerdamp, as MuJoCo's default), the elliptic cone,
  impratio 20 and its air (density 1.2, viscosity 2e-5). The air matters: robosuite's Panda links
  carry inflated inertias (0.05-0.4 kg m^2), and MuJoCo's inertia-box drag of those boxes resists
  a wrist turn with torques of several Nm (rgen_jax/sim/reference.py checks the paths). MJX has
  the inertia-box fluid model for Euler only, not for implicitfast. The solver runs 10 Newton
  iterations (robosuite: 100): at 4 the 7.6 g needle resting on its handle gained energy and a
  pushed box was thrown; at 10 the eef path and a push match C MuJoCo at 100 (README).
-->
<mujoco model="table_arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="elliptic" impratio="20"
          density="1.2" viscosity="0.00002" iterations="10" ls_iterations="8"/>
  <visual>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <material name="table" rgba="0.62 0.5 0.38 1"/>
    <material name="floor" rgba="0.32 0.34 0.38 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor" contype="0" conaffinity="0"/>
    <body name="table" pos="0 0 0.775">
      <geom name="table_collision" type="box" size="0.4 0.4 0.025" friction="1 0.005 0.0001"
            material="table" contype="0" conaffinity="0"/>
      <geom name="table_leg1" type="box" size="0.02 0.02 0.375" pos="0.35 0.35 -0.4"
            material="table" contype="0" conaffinity="0" group="2"/>
      <geom name="table_leg2" type="box" size="0.02 0.02 0.375" pos="-0.35 0.35 -0.4"
            material="table" contype="0" conaffinity="0" group="2"/>
      <geom name="table_leg3" type="box" size="0.02 0.02 0.375" pos="0.35 -0.35 -0.4"
            material="table" contype="0" conaffinity="0" group="2"/>
      <geom name="table_leg4" type="box" size="0.02 0.02 0.375" pos="-0.35 -0.35 -0.4"
            material="table" contype="0" conaffinity="0" group="2"/>
    </body>
    <camera name="agentview" pos="0.5 0 1.35" quat="0.653 0.271 0.271 0.653" fovy="45"/>
    <camera name="agentview_full" pos="0.753078 0 1.519473"
            quat="0.643241 0.293668 0.293668 0.643241" fovy="45"/>
    <camera name="sideview" pos="-0.0565 1.2761 1.4880"
            quat="0.009905 0.006878 0.591223 0.806418" fovy="45"/>
    <camera name="frontview" pos="1.6 0 1.45" quat="0.56 0.43 0.43 0.56" fovy="45"/>
  </worldbody>
</mujoco>
