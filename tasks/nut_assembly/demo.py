"""Scripted Nut Assembly demonstrator: for the square nut, then the round one, grasp its handle
from above, lift it over the peg tops, centre its hole over its peg, lower it down the peg, let
go and rise.

Reads privileged object poses; runs under `vmap`. Per-episode variety: hover height, grasp point
along the handle, speed, carrying height and random pauses.

A carried nut is servoed by its own pose (the hand's target is its current position plus the
nut's remaining offset), so it goes where it must wherever it sits in the hand. Both holes fit
their pegs at any yaw (square: 0.0455 against the peg's 0.0453 diagonal; round: 0.0312 apothem
against r 0.02), so only the position is aligned, to 2 mm, before the nut goes down.
"""

import jax
import jax.numpy as jnp

from rgen_jax.demos import scripted
from rgen_jax.sim.env import Env, State
from tasks.nut_assembly.task import PEGS, TABLE_Z

HOVER, DESCEND, GRASP, LIFT, ABOVE, ALIGN, LOWER, RELEASE, RETREAT = range(9)
N_PHASES = 9  # per nut; the round nut's phases follow the square nut's
_HANDLE_X = {"square": 0.054, "round": 0.06}  # handle centre along the nut's x (nut frame)
_PEG_TOP = TABLE_Z + 0.13
_CARRY = _PEG_TOP + 0.05  # a carried nut's centre this high (its bottom 4 cm over the peg tops)


def init_script(rng: jax.Array) -> scripted.ScriptState:
    """Per-episode random parameters of the demonstrator."""
    keys = jax.random.split(rng, 5)
    params = {
        "hover_dz": jax.random.uniform(keys[0], (), minval=0.04, maxval=0.08),
        "handle_dx": jax.random.uniform(keys[1], (), minval=-0.006, maxval=0.006),
        "speed": jax.random.uniform(keys[2], (), minval=0.6, maxval=1.0),
        "carry_dz": jax.random.uniform(keys[3], (), minval=0.0, maxval=0.03),
    }
    zero = jnp.zeros((), jnp.int32)
    return scripted.ScriptState(phase=zero, t=zero, pause=zero, params=params, rng=keys[4])


def _nut_targets(task, env, state, p, kind: str):
    """Per phase (position, rotation, gripper) targets and the phase's reached test for one nut."""
    d = state.data
    nut = d.xpos[task.nut_bodies[kind]]
    rot_n = d.xmat[task.nut_bodies[kind]].reshape(3, 3)
    peg = jnp.array([*PEGS[kind], 0.0])
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    q7 = d.qpos[env.robot.arm_qpos[6]]

    # Grasp: pads across the handle (along the nut's y), a 180-degree symmetry.
    hand_yaw = scripted.yaw_of(eef_rot)
    g_yaw = scripted.yaw_of(rot_n) + jnp.pi / 2
    g_yaw = hand_yaw + scripted.wrist_turn(g_yaw - hand_yaw, jnp.pi, q7)
    rot_g = scripted.top_down_yaw(g_yaw)
    grasp = nut + rot_n @ jnp.array([_HANDLE_X[kind] + p["handle_dx"], 0.0, 0.002])

    carry = jnp.array([peg[0], peg[1], _CARRY + p["carry_dz"]])
    hover = jnp.array([peg[0], peg[1], _PEG_TOP + 0.018])  # nut bottom 8 mm over the peg top
    lateral = (peg - nut).at[2].set(0.0)
    centred = jnp.linalg.norm(lateral) < 0.003
    down = jnp.where(centred, jnp.clip(TABLE_Z + 0.02 - nut[2], -0.015, 0.0), 0.0)
    targets = [
        (grasp.at[2].add(p["hover_dz"]), rot_g, -1.0),  # HOVER
        (grasp, rot_g, -1.0),  # DESCEND
        (grasp, rot_g, 1.0),  # GRASP
        (eef_pos.at[2].set(_CARRY + 0.03), eef_rot, 1.0),  # LIFT
        (eef_pos + (carry - nut), eef_rot, 1.0),  # ABOVE
        (eef_pos + (hover - nut), eef_rot, 1.0),  # ALIGN
        (eef_pos + lateral + jnp.array([0.0, 0.0, down]), eef_rot, 1.0),  # LOWER
        (eef_pos, eef_rot, -1.0),  # RELEASE
        (eef_pos.at[2].set(_CARRY + 0.05), eef_rot, -1.0),  # RETREAT
    ]
    opened = jnp.min(jnp.abs(d.qpos[env.robot.finger_qpos])) > 0.03  # pads clear of the handle
    special = {
        ALIGN: jnp.linalg.norm(hover - nut) < 0.002,
        LOWER: nut[2] < TABLE_Z + 0.035,
        RELEASE: opened,
        GRASP: jnp.zeros((), bool),
    }
    return targets, special


def script_step(task, env: Env, script: scripted.ScriptState, state: State):
    """One control step of the demonstrator: (action (7,), next ScriptState)."""
    p = script.params
    second = script.phase >= N_PHASES
    sq, sq_special = _nut_targets(task, env, state, p, "square")
    rd, rd_special = _nut_targets(task, env, state, p, "round")
    phase = jnp.clip(script.phase - jnp.where(second, N_PHASES, 0), 0, N_PHASES - 1)
    last = script.phase >= 2 * N_PHASES - 1  # the round nut's RETREAT: hold there

    def pick(i):  # field i of the current phase's target, of the nut being handled
        of = [jnp.stack([jnp.asarray(t[i]) for t in targets])[phase] for targets in (sq, rd)]
        return jnp.where(second, of[1], of[0])

    pos_t, rot_t, grip = pick(0), pick(1), pick(2)
    carrying = (phase == LIFT) | (phase == ABOVE)
    speed = jnp.where(carrying, jnp.minimum(p["speed"], 0.7), p["speed"])
    speed = jnp.where((phase == ALIGN) | (phase == LOWER), 0.3, speed)
    speed = jnp.where(script.pause > 0, 0.0, speed)
    action = scripted.pose_action(env, state, pos_t, rot_t, grip, speed)
    action = jnp.where(script.pause > 0, action.at[:6].set(0.0), action)

    pos_err, rot_err = scripted.pose_error(env, state, pos_t, rot_t)
    # Per phase: HOVER DESCEND GRASP LIFT ABOVE ALIGN LOWER RELEASE RETREAT.
    tol_pos = jnp.array([0.01, 0.003, 0.0, 0.03, 0.01, 0.0, 0.0, 0.0, 0.02])
    tol_rot = jnp.array([0.1, 0.05, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    timeout = jnp.array([50, 30, 8, 30, 50, 40, 40, 10, 25])
    reached = (pos_err < tol_pos[phase]) & (rot_err < tol_rot[phase])
    for k in (ALIGN, LOWER, RELEASE, GRASP):
        reached = jnp.where(phase == k, jnp.where(second, rd_special[k], sq_special[k]), reached)
    reached = reached & ~last
    t_out = jnp.where(last, 10**6, timeout[phase])
    script = scripted.advance(script, reached, t_out, max_pause=3)
    return action, script
