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


def _nut_phases(task, env, state, p, kind: str) -> list[scripted.Phase]:
    """The phases HOVER ... RETREAT for one nut."""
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
    opened = scripted.fingers_open(env, state, 0.03)  # pads clear of the handle
    carrying = jnp.minimum(p["speed"], 0.7)
    Ph = scripted.Phase
    return [
        Ph(grasp.at[2].add(p["hover_dz"]), rot_g, -1.0, 0.01, 0.1, 50),  # HOVER
        Ph(grasp, rot_g, -1.0, 0.003, 0.05, 30),  # DESCEND
        Ph(grasp, rot_g, 1.0, timeout=8),  # GRASP
        Ph(eef_pos.at[2].set(_CARRY + 0.03), eef_rot, 1.0, 0.03, 1.0, 30, carrying),  # LIFT
        Ph(eef_pos + (carry - nut), eef_rot, 1.0, 0.01, 1.0, 50, carrying),  # ABOVE
        Ph(
            eef_pos + (hover - nut),
            eef_rot,
            1.0,
            timeout=40,
            speed=0.3,
            reached=jnp.linalg.norm(hover - nut) < 0.002,
        ),  # ALIGN  # fmt: skip
        Ph(
            eef_pos + lateral + jnp.array([0.0, 0.0, down]),
            eef_rot,
            1.0,
            timeout=40,
            speed=0.3,
            reached=nut[2] < TABLE_Z + 0.035,
        ),  # LOWER  # fmt: skip
        Ph(eef_pos, eef_rot, -1.0, timeout=10, reached=opened),  # RELEASE
        Ph(eef_pos.at[2].set(_CARRY + 0.05), eef_rot, -1.0, 0.02, 1.0, 25),  # RETREAT
    ]


def script_step(task, env: Env, script: scripted.ScriptState, state: State):
    """One control step of the demonstrator: (action (7,), next ScriptState). The round nut's
    phases follow the square nut's; its RETREAT is held to the end."""
    p = script.params
    phases = _nut_phases(task, env, state, p, "square") + _nut_phases(task, env, state, p, "round")
    return scripted.run_phases(env, state, script, phases, p["speed"], max_pause=3)
