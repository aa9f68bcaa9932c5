"""Scripted Coffee Preparation demonstrator, one phase list through the five stages:

1. grasp the mug by its handle from above (pads across the handle bar); a mug whose handle is
   out of a downward hand's reach (D2's far edge) is first slid closer, pinched by its near wall;
   one whose handle points back at the robot's base (neither grasp leaves joint 7 room for both
   the grasp and the carrying turn) is first grasped, turned on the table and let go;
2. carry it, turning it so the handle points out of the machine, slide it under the pod holder
   onto the drip plate, let go; then, with the hand level and pointing into the machine, turned
   45 degrees towards the robot's base, put the closed fingertips under the lid's front edge and
   lift the lid along its arc to its stop;
3. grasp the drawer's handle bar from above and pull the drawer out past 0.19 m;
4. and 5. Coffee's demonstrator (`tasks/coffee/demo.py`): grasp the pod from above, seat it in
   the holder, push the lid shut.

Reads privileged object poses; runs under `vmap`. Per-episode variety: hover heights, the grasp
point on the handle, speed, release heights, where under the lid it lifts, how far the drawer is
pulled, and random pauses.

The hand never passes over the holder with the mug: the handle (6.3 cm from the mug's axis)
points along the machine's +y, so a hand over it stays 1.3 cm in front of the holder and the
closed lid. Of the two grasps 180 degrees apart, `_mug_choice` takes one that keeps joint 7 in
range at the grasp and ends the carry (`_carry_turn`, either way round) nearest _Q7_PLACED; it
is latched when the mug phases start, since re-evaluated each step it flipped mid-turn.

The pod is carried in beside the open lid, along its hinge axis, where the straight carry would
sweep the long hand through it (`coffee_demo.pod_phases(lid_lane=True)`: the drawer leaves the
pod behind the lid's plane when the machine is turned towards the robot).

A handle grasp whose fingers closed on air is tried again from the mug hover (`script_step`).

On robosuite's physics (Euler, air, the mixed contacts; docs/benchmarks.md) the mug grasp
fails: in the lift the handle slides out of the pads, or the pinch goes unstable, and no D0
episode of a CPU sample of 8 succeeds; its settings come from the earlier physics (implicitfast,
no air).
"""

import jax
import jax.numpy as jnp

from rgen_jax.demos import scripted
from rgen_jax.sim.env import Env, State
from tasks.coffee import demo as coffee_demo
from tasks.coffee_preparation import task as task_lib

# Mug frame (tasks/coffee_preparation/make_scene.py).
_MUG_AXIS_Y = -0.0225  # the mug body's axis
_MUG_BOTTOM = -0.0386
_HANDLE_BAR_Y = 0.0405
_HANDLE_GRIP_Z = 0.008  # grip site here puts the pads' centre 1.2 cm up the 4.6 cm bar
# Machine frame (tasks/coffee/scene.xml.in).
_PLATE_TOP_Z = -0.1005
_MUG_ON_PLATE_Y = 0.115  # mug axis on the plate (plate y 0.05 to 0.15, tower face at 0.05)
_LID_BOTTOM_Z = 0.106 - coffee_demo.LID_HALF_THICK
_FINGER_HALF = 0.01  # closed fingertips, half their extent across the pads' axis
_Q7_PLACED = -0.4  # joint 7 when the mug is let go (see _carry_turn)
# Joint 7 where the carry ends (see _carry_turn): the lid stage's level hand then turns it by about
# +1.66 rad (from a carry ending at 1.43 or 1.66 it runs into its limit, from -1.01 it does not).
_Q7_CARRIED = (-2.4, 0.9)
_Q7_GRASP = 2.8  # joint 7 at a handle grasp stays within this (the hover stalled at 2.90)
_ROBOT_BASE = jnp.array([-0.56, 0.0, 0.912])  # tasks/common/panda.xml link0
_MUG_TOP = 0.0418  # mug frame (make_scene.MUG_Z)
# Where the mug's handle is farther than _REACH_DOWN from the base (about 10 % of D2 resets: mug x
# up to 0.2875 plus the handle's 6.3 cm; D0's farthest handle, 0.81 m, is still grasped), the hand
# first pinches the cup's near wall from above, slides the mug towards the base until the handle
# is within _DRAGGED, and lets go. Closed fingers dragging from inside the cup tip it over (the
# pull acts at the rim), and a pinch with the hand tilted out (which reaches 6 cm farther) lifts
# and tilts the mug about the pinch.
_REACH_DOWN = 0.815  # D0 never passes it (its farthest handle: 0.811 m)
_DRAGGED = 0.74
_WALL_R = 0.0325  # the wall's middle, from the cup's axis (make_scene: 3.5 cm out, 5 mm thick)
_RIM_GRIP_DEPTH = 0.012  # grip site under the rim
_OVER_CUP = 0.05  # grip site within this of the cup's axis: over the cup (its wall ends at 3.5 cm)
# Where the lid is within _LID_NEAR (horizontal) of the base, the lifting hand turns this far from
# the lid's inward normal towards the base (see _lid_phases). Over 8 D2 resets on the CPU (7 of
# them near, earlier physics): 30 deg 3/8, 45 deg 6/8, 60 deg 6/8; straight in, or from a side
# when near, 3/8.
_LID_TURN = jnp.pi / 4
_LID_NEAR = 0.42  # m; D0's lid is 0.50 away, where a turned hand cannot reach the drawer after
# Over the open lid's edge, above its hinge: the lid is 8.8 cm long and stops at 120 degrees
# (its edge 7.6 cm up); from here the line down to `away` passes 6 cm over that edge.
_OVER_EDGE_Z = 0.15
_VIA = jnp.array([-0.05, -0.05, 1.05])  # grip site, between the machine and the drawer
# Drawer link frame (robosuite's LongDrawerObject).
_DRAWER_BAR = jnp.array([0.0, -0.22, 0.04])
# Slide position to pull to: just past stage 3's -0.19, so the hand lets go within a few steps
# of the stage's signal. Generation starts the pod's segment 5-10 steps after that signal, in
# the frame of the pod, which rides in the drawer: a pull still going on then (a pull to
# -0.23..-0.25) moves the pod under its own segment and every generated pod grasp misses.
_DRAWER_TARGET = -0.2
# In the drawer the pads close along the world x: along y the hand would meet the cabinet's top.
_POD_PADS = jnp.array([1.0, 0.0, 0.0])

N_RIM_PHASES = 7  # the far mug's; the turn on the table follows them
N_TURN_PHASES = 8  # the mug turned on the table; the mug hover follows them
N_PHASES = N_RIM_PHASES + N_TURN_PHASES + 9 + 6 + 8 + 14  # ... mug, lid, drawer, Coffee's pod
_HOVER = N_RIM_PHASES + N_TURN_PHASES  # the mug grasp's hover, descend, grasp, lift
_LIFT = _HOVER + 3
# Fingers closed past this (each finger's joint, m) in the lift hold nothing: on the handle bar
# (1.3 cm across) they stop at 0.007, closed on air at 0.001.
_MISSED = 0.004


def init_script(rng: jax.Array) -> scripted.ScriptState:
    """Per-episode random parameters of the demonstrator."""
    keys = jax.random.split(rng, 13)

    def u(i, lo, hi):
        return jax.random.uniform(keys[i], (), minval=lo, maxval=hi)

    params = {
        # Coffee's, for stages 4 and 5.
        "hover_dz": u(0, 0.04, 0.08),
        "grasp_dz": u(1, 0.0, 0.005),
        "speed": u(2, 0.75, 1.0),  # Coffee's 0.6-1.0 left too little of the 800 steps at D2
        "carry_dz": u(3, 0.02, 0.04),
        "push_r": u(4, 0.06, 0.08),
        "release_dz": u(5, 0.001, 0.003),
        # Mug, lid and drawer.
        "handle_dy": u(6, -0.002, 0.002),
        "handle_dz": u(7, -0.003, 0.003),
        "mug_hover_dz": u(8, 0.06, 0.09),  # fingertips over the rim (0.03: through it)
        "mug_release_dz": u(9, 0.001, 0.003),
        "lid_r": u(10, 0.079, 0.083),
        "pull": u(11, 0.0, 0.005),
        # The mug grasp, latched from `_mug_choice` when the mug phases start.
        "mug_offset": jnp.zeros(()),
        "mug_turn": jnp.zeros(()),
        "mug_q7_goal": jnp.zeros(()),
    }
    zero = jnp.zeros((), jnp.int32)
    return scripted.ScriptState(phase=zero, t=zero, pause=zero, params=params, rng=keys[12])


def _machine_point(machine_pos, machine_rot, y, z):
    return machine_pos + machine_rot @ jnp.array([0.0, y, z])


def _rim_phases(task, env, state, p) -> list[scripted.Phase]:
    """Bring a mug whose handle is out of a downward hand's reach closer: pinch the cup's near
    wall from above, slide the mug towards the base (3 mm over the table) until the
    handle is within _DRAGGED, let go, rise over the rim and move over the handle at that height.
    Every phase is skipped (`Phase.skip`) where there is nothing to do: the handle within reach,
    the hand not at the wall, above the rim, or not over the cup."""
    d = state.data
    mug = d.xpos[task.mug_body]
    rot_u = d.xmat[task.mug_body].reshape(3, 3)
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    handle = mug + rot_u @ jnp.array([0.0, _HANDLE_BAR_Y, _HANDLE_GRIP_Z])
    reach = jnp.linalg.norm(handle[:2] - _ROBOT_BASE[:2])
    far = reach > _REACH_DOWN
    axis = mug + rot_u @ jnp.array([0.0, _MUG_AXIS_Y, 0.0])
    out = axis[:2] - _ROBOT_BASE[:2]
    heading = jnp.arctan2(out[1], out[0])
    inwards = -jnp.array([jnp.cos(heading), jnp.sin(heading), 0.0])
    hand_yaw = scripted.yaw_of(eef_rot)
    q7 = d.qpos[env.robot.arm_qpos[6]]
    yaw = hand_yaw + scripted.wrist_turn(heading - hand_yaw, jnp.pi, q7)
    rot = scripted.top_down_yaw(yaw)  # pads across the wall
    rim = mug[2] + _MUG_TOP
    wall = (axis + _WALL_R * inwards).at[2].set(rim - _RIM_GRIP_DEPTH)  # pinched here
    above = wall.at[2].add(0.05)
    at_wall = jnp.linalg.norm(eef_pos - wall) < 0.02  # holding it (or about to)
    rest_z = task_lib.TABLE_Z - _MUG_BOTTOM
    # Slid, just clear of the table: lifted by its wall, the mug swings about the pinch.
    carried = (mug + 0.05 * inwards).at[2].set(rest_z + 0.003)
    opened = scripted.fingers_open(env, state, 0.02)
    Ph = scripted.Phase
    return [
        Ph(above, rot, -1.0, 0.01, 0.15, 50, skip=~far),  # over the wall
        Ph(wall, rot, -1.0, 0.006, 0.15, 20, speed=0.5, skip=~far),  # fingers either side of it
        Ph(wall, rot, 1.0, timeout=8, skip=~far),  # pinch
        Ph(eef_pos + carried - mug, rot, 1.0, timeout=120, speed=0.5,
           reached=reach < _DRAGGED, skip=~at_wall),  # slide in
        Ph(eef_pos, eef_rot, -1.0, timeout=15, reached=opened, skip=~at_wall),  # let go
        # Up, out of the cup, and high enough that the open fingers pass over the rim on the way
        # to the handle (they tipped the mug from 4 cm).
        Ph(eef_pos.at[2].set(rim + 0.08), eef_rot, -1.0, 0.01, 1.0, 30,
           skip=eef_pos[2] > rim + 0.07),
        # Over to the handle at that height: the mug hover's straight line descends as it goes,
        # and from over the near wall it swept the fingers through the far wall (D2 key 21).
        Ph(handle.at[2].set(jnp.maximum(eef_pos[2], rim + 0.07)), eef_rot, -1.0, 0.01, 1.0, 40,
           skip=jnp.linalg.norm(eef_pos[:2] - axis[:2]) > _OVER_CUP),
    ]  # fmt: skip


def _mug_choice(task, env, state) -> dict[str, jax.Array]:
    """Which of the two handle grasps (pads across the bar, 180 degrees apart) to take, and whether
    the mug must first be turned on the table; latched into `ScriptState.params` when the mug
    phases start (see `script_step`), since re-evaluated each step the choice can flip mid-turn.

    A grasp leaves joint 7 (-1 rad per rad of hand yaw) within _Q7_GRASP (at its limit the hover
    stalls), and of those the one whose carrying turn ends joint 7 nearest
    _Q7_PLACED is taken. The final hand yaw is fixed by the machine up to the grasp's 180 degrees,
    so where the handle points at the robot's base one grasp ends the carry with joint 7 out of
    range and the other is out of range at the grasp itself. Then (`mug_turn`) the grasp in range
    is taken, the mug turned on the table until joint 7 reaches `mug_q7_goal` (-+pi/2, midway
    between the limits), and let go, which brings the other grasp into range for the carry."""
    d = state.data
    mug = d.xpos[task.mug_body]
    rot_u = d.xmat[task.mug_body].reshape(3, 3)
    m_pos = d.xpos[task.machine_body]
    m_rot = d.xmat[task.machine_body].reshape(3, 3)
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    q7 = d.qpos[env.robot.arm_qpos[6]]
    hand_yaw = scripted.yaw_of(eef_rot)
    mug_yaw = scripted.yaw_of(rot_u)
    offsets = jnp.array([0.0, jnp.pi])
    handle = mug + rot_u @ jnp.array([0.0, _HANDLE_BAR_Y, _HANDLE_GRIP_Z])
    # Joint 7 at each grasp: the hand's turn there the short way (as the controller turns it),
    # and the base joint's turn on the way (+1 rad per rad).
    reach = scripted.nearest_turn(_azimuth(handle) - _azimuth(eef_pos), 2 * jnp.pi)
    g = q7 - scripted.nearest_turn(mug_yaw + offsets - hand_yaw, 2 * jnp.pi) + reach
    cost = jax.vmap(lambda g_: _carry_turn(m_pos, m_rot, mug, rot_u, g_)[1])(g)
    cost = jnp.where(jnp.abs(g) < _Q7_GRASP, cost, 100.0 + cost)
    best = jnp.argmin(cost)
    other = g[1 - best]
    return {
        "mug_offset": offsets[best],
        "mug_turn": (cost[best] >= 10.0).astype(jnp.float32),
        "mug_q7_goal": -jnp.sign(other) * jnp.pi / 2,
    }


def _mug_on_plate(m_pos, m_rot, y, dz):
    """Mug frame origin for its axis at machine (0, y), its bottom dz over the drip plate."""
    axis = _machine_point(m_pos, m_rot, y, _PLATE_TOP_Z - _MUG_BOTTOM + dz)
    return axis - m_rot @ jnp.array([0.0, _MUG_AXIS_Y, 0.0])


def _azimuth(p):
    """Direction of a point from the robot's base about the vertical (rad)."""
    return jnp.arctan2(p[1] - _ROBOT_BASE[1], p[0] - _ROBOT_BASE[0])


def _carry_turn(m_pos, m_rot, mug, rot_u, q7_now):
    """The hand's turn that brings the held handle along the machine's +y, of the ways round the
    one that ends joint 7 within _Q7_CARRIED and nearest _Q7_PLACED (from there the level hand
    of the lid stage is in reach: let go at 1.43 or 1.66 rad, its wrist ran into the limit, D2
    seeds 3 and 1). Joint 7 turns by -1 rad per rad of hand yaw, and by +1 per rad the base joint
    turns on the way to the plate. Returns (turn, cost): the cost is 10 or more where no way
    round ends within _Q7_CARRIED."""
    delta = scripted.nearest_turn(scripted.yaw_of(m_rot) - scripted.yaw_of(rot_u), 2 * jnp.pi)
    cands = delta + 2 * jnp.pi * jnp.arange(-1.0, 2.0)
    rest = _mug_on_plate(m_pos, m_rot, _MUG_ON_PLATE_Y, 0.0)
    end = q7_now - cands + scripted.nearest_turn(_azimuth(rest) - _azimuth(mug), 2 * jnp.pi)
    ok = (end > _Q7_CARRIED[0]) & (end < _Q7_CARRIED[1])
    cost = jnp.where(ok, jnp.abs(end - _Q7_PLACED), 10.0 + jnp.abs(end - _Q7_PLACED))
    return cands[jnp.argmin(cost)], jnp.min(cost)


def _mug_phases(task, env, state, p) -> list[scripted.Phase]:
    d = state.data
    mug = d.xpos[task.mug_body]
    rot_u = d.xmat[task.mug_body].reshape(3, 3)
    m_pos = d.xpos[task.machine_body]
    m_rot = d.xmat[task.machine_body].reshape(3, 3)
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    q7 = d.qpos[env.robot.arm_qpos[6]]

    # Grasp: pads across the bar (along the mug's x), the grasp latched by `_mug_choice`.
    rot_g = scripted.top_down_yaw(scripted.yaw_of(rot_u) + p["mug_offset"])
    grasp = mug + rot_u @ jnp.array(
        [0.0, _HANDLE_BAR_Y + p["handle_dy"], _HANDLE_GRIP_Z + p["handle_dz"]]
    )
    hover = grasp.at[2].add(p["mug_hover_dz"])

    # Turning the mug on the table first (`mug_turn`): lifted just clear, about its own axis,
    # joint 7 to `mug_q7_goal`; let go, then up to the hover with the wrist on its way round
    # (to 0, so that the hover's half turn to the other grasp goes the right way).
    no_turn = p["mug_turn"] < 0.5
    rest_z = task_lib.TABLE_Z - _MUG_BOTTOM
    axis = mug + rot_u @ jnp.array([0.0, _MUG_AXIS_Y, 0.0])
    lifted_dz = rest_z + 0.015 - mug[2]
    spin = jnp.clip(q7 - p["mug_q7_goal"], -0.3, 0.3)  # hand yaw still to turn, at most 0.3 ahead
    spun = axis + scripted.rot_z(spin) @ (eef_pos - axis)
    unwind = scripted.rot_z(jnp.clip(q7, -0.3, 0.3)) @ eef_rot  # joint 7 towards 0

    # Carrying: servo the mug itself, the remaining turn the chosen way round, at most 0.3 rad
    # ahead (the controller would take the short way round; a faster turn swings the mug).
    turn = _carry_turn(m_pos, m_rot, mug, rot_u, q7)[0]
    rot_carry = scripted.rot_z(jnp.clip(turn, -0.3, 0.3)) @ eef_rot

    def mug_at(y, dz):
        return _mug_on_plate(m_pos, m_rot, y, dz)

    def eef_for(mug_target):
        return eef_pos + mug_target - mug

    pre = mug_at(_MUG_ON_PLATE_Y + 0.07, 0.03)
    slide = mug_at(_MUG_ON_PLATE_Y, 0.012)
    rest = mug_at(_MUG_ON_PLATE_Y, p["mug_release_dz"])
    lift_z = pre[2] + 0.03  # mug bottom 6 cm over the plate
    yaw_ok = jnp.abs(turn) < 0.05
    opened = scripted.fingers_open(env, state, 0.02)
    up = eef_pos.at[2].set(m_pos[2] + _LID_BOTTOM_Z + 0.06)

    Ph = scripted.Phase
    return [
        # The turn on the table (skipped unless `mug_turn`).
        Ph(hover, rot_g, -1.0, 0.01, 0.1, 60, skip=no_turn),  # hover
        Ph(grasp, rot_g, -1.0, 0.003, 0.05, 40, skip=no_turn),  # descend
        Ph(grasp, rot_g, 1.0, timeout=8, skip=no_turn),  # grasp
        Ph(eef_pos.at[2].add(lifted_dz), eef_rot, 1.0, 0.005, 1.0, 20, skip=no_turn),  # lift
        Ph(spun.at[2].add(lifted_dz), scripted.rot_z(spin) @ eef_rot, 1.0, timeout=80, speed=0.5,
           reached=jnp.abs(q7 - p["mug_q7_goal"]) < 0.08, skip=no_turn),  # turn it
        Ph(eef_pos.at[2].add(rest_z + 0.002 - mug[2]), eef_rot, 1.0, timeout=25, speed=0.3,
           reached=mug[2] <= rest_z + 0.003, skip=no_turn),  # put it down
        Ph(eef_pos, eef_rot, -1.0, timeout=15, reached=opened, skip=no_turn),  # let go
        Ph(eef_pos.at[2].set(hover[2]), unwind, -1.0, timeout=40,
           reached=(eef_pos[2] > hover[2] - 0.01) & (jnp.abs(q7) < 0.15), skip=no_turn),  # up
        # The grasp and the carry.
        Ph(hover, rot_g, -1.0, 0.01, 0.1, 60),  # hover
        Ph(grasp, rot_g, -1.0, 0.003, 0.05, 40),  # descend
        Ph(grasp, rot_g, 1.0, timeout=8),  # grasp
        Ph(eef_pos.at[2].add(lift_z - mug[2]), eef_rot, 1.0, 0.01, 1.0, 30),  # lift
        Ph(eef_for(pre), rot_carry, 1.0, timeout=100, speed=0.6,
           reached=(jnp.linalg.norm(pre - mug) < 0.01) & yaw_ok),  # carry, turning
        Ph(eef_for(slide), rot_carry, 1.0, timeout=50, speed=0.4,
           reached=(jnp.linalg.norm(slide - mug) < 0.004) & yaw_ok),  # slide under the holder
        Ph(eef_for(rest), rot_carry, 1.0, timeout=25, speed=0.3,
           reached=mug[2] <= rest[2] + 0.001),  # lower onto the plate
        Ph(eef_pos, eef_rot, -1.0, timeout=15, reached=opened),  # release
        Ph(up, eef_rot, -1.0, 0.015, 1.0, 30),  # up, clear of the handle
    ]  # fmt: skip


def _lid_phases(task, env, state, p) -> list[scripted.Phase]:
    d = state.data
    m_pos = d.xpos[task.machine_body]
    m_rot = d.xmat[task.machine_body].reshape(3, 3)
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    hinge = task.hinge_angle(d)
    # The hand level, fingers closed, their tips under the lid's overhanging front edge, which
    # they lift along its arc. The hand points into the machine; where the lid stands within
    # _LID_NEAR of the robot's base (70 % of D2 resets) it turns _LID_TURN about the vertical
    # towards the base: pointing straight in there (or along the edge from a side) folds the arm
    # onto the limits of joints 5-7, and the lift stalls or the drawer is out of reach after.
    a_in = -m_rot[:, 1]
    lid_front = _machine_point(m_pos, m_rot, coffee_demo.HINGE[1] + p["lid_r"], 0.0)
    to_base = (_ROBOT_BASE - lid_front).at[2].set(0.0)
    turn = jnp.where(jnp.linalg.norm(to_base) < _LID_NEAR, _LID_TURN, 0.0)
    turn = jnp.where(jnp.cross(a_in, to_base)[2] >= 0, turn, -turn)
    a = scripted.rot_z(turn) @ a_in
    # Turned, the leading corner of the fingertips goes deeper under the lid than their middle:
    # the middle stays far enough out for the corner to stay within the 1.2 cm overhang.
    depth = coffee_demo.LID_LENGTH - p["lid_r"]
    depth = jnp.where(
        turn == 0.0,
        depth,
        jnp.maximum(0.003, depth + 0.002 - _FINGER_HALF * jnp.abs(jnp.sin(turn))),
    )
    r = coffee_demo.LID_LENGTH - depth
    up = jnp.array([0.0, 0.0, 1.0])
    x = jnp.cross(up, a)
    x = x * jnp.where(jnp.dot(eef_rot[:, 0], x) < 0, -1.0, 1.0)
    rot_h = jnp.stack([x, jnp.cross(a, x), a], axis=1)
    tip_z = _LID_BOTTOM_Z - _FINGER_HALF - 0.0025
    under = _machine_point(m_pos, m_rot, coffee_demo.HINGE[1] + r, tip_z)
    # Near the base (turned), the nearer the level hand is to the base the more the arm opens: 9 cm
    # in front of the edge IK has joint 2 at 1.33 and joint 4 at -0.90, and the OSC, unfolding on
    # the way there, can run joint 2 into its limit and never reach in under the edge. 4.5 cm in
    # front IK keeps joint 4 near -1.3, close to the pose under the edge (-1.54).
    near = turn != 0.0
    out = under - jnp.where(near, 0.06, 0.11) * a + jnp.where(near, 0.08, 0.06) * up
    back = under - jnp.where(near, 0.045, 0.09) * a
    below = -(coffee_demo.LID_HALF_THICK + _FINGER_HALF + 0.001)
    lead = jnp.minimum(hinge + 0.35, 2.3)
    lift = coffee_demo.lid_point(m_pos, m_rot, r, lead, below)
    away = under - 0.12 * a + 0.1 * up  # out in front, above the closed lid's height
    # The lift can end with the fingertips beyond the open lid's edge, over the tower (the lid is
    # flung to its stop and the hand follows); the way down to `away` would then hook the edge
    # and slam the lid shut. So first straight up, well above the edge (the folded arm does not
    # bring the hand forward there: aimed forward, it rises and goes farther back); skipped where
    # the fingertips are in front of the hinge already.
    eef_m = m_rot.T @ (eef_pos - m_pos)
    hinge_y, hinge_z = coffee_demo.HINGE[1], coffee_demo.HINGE[2]
    over_edge = m_pos + m_rot @ eef_m.at[2].set(jnp.maximum(eef_m[2], hinge_z + _OVER_EDGE_Z))
    Ph = scripted.Phase
    return [
        Ph(out, rot_h, 1.0, 0.02, 0.2, 40),  # out in front of the lid, turning the hand level
        Ph(back, rot_h, 1.0, 0.015, 0.15, 40),  # down, below the lid's edge
        Ph(under, rot_h, 1.0, 0.003, 0.1, 40, speed=0.4),  # fingertips under the edge
        Ph(lift, rot_h, 1.0, timeout=100, speed=0.5, reached=hinge > 2.085),  # lift to the stop
        Ph(over_edge, rot_h, 1.0, 0.02, 1.0, 25, skip=eef_m[1] > hinge_y),  # up, off the lid
        Ph(away, rot_h, 1.0, 0.03, 1.0, 30),  # back out
    ]


def _drawer_phases(task, env, state, p) -> list[scripted.Phase]:
    d = state.data
    link = d.xpos[task.drawer_link_body]
    rot_l = d.xmat[task.drawer_link_body].reshape(3, 3)
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    bar = link + rot_l @ _DRAWER_BAR
    rot_d = scripted.top_down_rotation(rot_l[:, 1], prefer_x=eef_rot[:, 0])
    grasp = bar - jnp.array([0.0, 0.0, scripted.PAD_ABOVE_SITE])
    q = task.drawer_position(d)
    target = _DRAWER_TARGET - p["pull"]
    pull = eef_pos + rot_l[:, 1] * (target - q)  # opening is the link's -y
    opened = scripted.fingers_open(env, state, 0.02)
    pod = d.xpos[task.pod_body]
    over_pod = pod.at[2].set(bar[2] + 0.1)
    rot_pod = scripted.top_down_rotation(_POD_PADS, prefer_x=eef_rot[:, 0])
    Ph = scripted.Phase
    return [
        # Through a waypoint near the reset pose, already turned for the bar: after lifting the
        # lid near the robot the arm is folded (joint 4 at its limit), and going straight to the
        # bar it unfolded into a stretched posture that could not reach down to it.
        Ph(_VIA, rot_d, -1.0, 0.06, 0.5, 40),
        Ph(grasp.at[2].add(0.06 + p["hover_dz"]), rot_d, -1.0, 0.01, 0.1, 70),  # hover
        Ph(grasp, rot_d, -1.0, 0.003, 0.05, 40),  # descend
        Ph(grasp, rot_d, 1.0, timeout=8),  # grasp the bar
        Ph(pull, rot_d, 1.0, timeout=80, speed=0.6, reached=q < target + 0.005),  # pull
        Ph(eef_pos, eef_rot, -1.0, timeout=15, reached=opened),  # release
        Ph(eef_pos.at[2].set(bar[2] + 0.1), eef_rot, -1.0, 0.02, 1.0, 30),  # up
        # Over the pod, high: a straight line down to it would push the front panel shut.
        Ph(over_pod, rot_pod, -1.0, 0.02, 0.2, 50),
    ]


def script_step(task, env: Env, script: scripted.ScriptState, state: State):
    """One control step of the demonstrator: (action (7,), next ScriptState)."""
    # The mug grasp is chosen up to the first step of the turn on the table and again at the first
    # step of the hover (after a turn), then kept.
    turn_0 = N_RIM_PHASES
    latch = (script.phase < turn_0) | (
        ((script.phase == turn_0) | (script.phase == _HOVER)) & (script.t == 0)
    )
    choice = _mug_choice(task, env, state)
    p = {**script.params, **{k: jnp.where(latch, v, script.params[k]) for k, v in choice.items()}}
    script = script.replace(params=p)
    phases = (
        _rim_phases(task, env, state, p)
        + _mug_phases(task, env, state, p)
        + _lid_phases(task, env, state, p)
        + _drawer_phases(task, env, state, p)
        + coffee_demo.pod_phases(task, env, state, p, prefer_axis=_POD_PADS, lid_lane=True)
    )
    assert len(phases) == N_PHASES, len(phases)  # at trace time
    action, script = scripted.run_phases(env, state, script, phases, p["speed"], max_pause=3)
    # A handle grasp that closed on air is tried again from the hover (the grasp re-chosen there
    # for the mug as it now stands), rather than carrying nothing through the other stages. After
    # the hover's turn of the hand (up to 2.5 rad about the vertical) the arm can go on turning
    # in the OSC's nullspace and drift the hand 1.1-1.4 cm off the 7 mm bar while the fingers
    # close. The second try starts with the hand turned.
    fingers = jnp.max(jnp.abs(state.data.qpos[env.robot.finger_qpos]))
    missed = (script.phase == _LIFT) & (fingers < _MISSED)
    script = script.replace(
        phase=jnp.where(missed, _HOVER, script.phase), t=jnp.where(missed, 0, script.t)
    )
    return action, script
