"""Scripted Three Piece Assembly demonstrator: grasp piece_1 by its ridge, lower it into the
base's hole square to the frame, let go; grasp piece_2 by its knob, carry it over piece_1 with
its slot along the ridge, lower it until it rests, let go.

Reads privileged object poses; runs under `vmap`. Per-episode variety: hover height, grasp
point along the ridge, grasp depth, speed, carrying height and random pauses.

A carried piece is servoed by its own pose, wherever it sits in the hand: the hand's position
target is its current position plus the piece's remaining offset, and its rotation target is its
current rotation turned about the vertical by the piece's remaining yaw error. The tight fits
set the tolerances: piece_1's plate has 6 mm of play in the hole (about 6 degrees of yaw), and
piece_2's slot is 6 mm wider than the ridge (about 3 degrees), so each piece is aligned above
its seat before it goes down.
"""

import jax
import jax.numpy as jnp

from rgen_jax.demos import scripted
from rgen_jax.sim.env import Env, State

(
    HOVER_1,
    DESCEND_1,
    GRASP_1,
    LIFT_1,
    ABOVE_BASE,
    ALIGN_1,
    LOWER_1,
    RELEASE_1,
    RETREAT_1,
    HOVER_2,
    DESCEND_2,
    GRASP_2,
    LIFT_2,
    ABOVE_PIECE_1,
    ALIGN_2,
    LOWER_2,
    RELEASE_2,
    RETREAT_2,
) = range(18)
_BASE_HALF_Z = 0.019  # base frame half-height: the table top is at base z - this
_P1_HALF_Z = 0.051  # piece_1 body frame above its plate's bottom (= ridge top below)
_P2_HALF_Z = 0.08  # piece_2 body frame above its legs' bottom (= knob top below)
_KNOB_DZ = 0.06  # knob centre above piece_2's frame
_CLEAR = 0.19  # carrying height of a piece's bottom above the table (piece_2 stands 0.16)


def init_script(rng: jax.Array) -> scripted.ScriptState:
    """Per-episode random parameters of the demonstrator."""
    keys = jax.random.split(rng, 7)
    params = {
        "hover_dz": jax.random.uniform(keys[0], (), minval=0.04, maxval=0.08),
        "ridge_dy": jax.random.uniform(keys[1], (), minval=-0.004, maxval=0.004),
        # Pads 3.4-4 cm below the ridge's top, 2.5 cm above piece_1's centre of mass: at
        # 2.2-2.8 cm (4 cm above it) piece_1 swung 12-50 degrees in the pads in 4 of 16 D2
        # episodes (seed 11) and jammed in the hole or tipped at release; deeper, it went in in
        # all 48 episodes of seeds 4, 7 and 11 (bench/demo_success.py).
        "grasp_depth": jax.random.uniform(keys[2], (), minval=0.034, maxval=0.040),
        "speed": jax.random.uniform(keys[3], (), minval=0.6, maxval=1.0),
        "carry_dz": jax.random.uniform(keys[4], (), minval=0.0, maxval=0.03),
        "knob_dz": jax.random.uniform(keys[5], (), minval=-0.004, maxval=0.004),
    }
    zero = jnp.zeros((), jnp.int32)
    return scripted.ScriptState(phase=zero, t=zero, pause=zero, params=params, rng=keys[6])


def script_step(task, env: Env, script: scripted.ScriptState, state: State):
    """One control step of the demonstrator: (action (7,), next ScriptState)."""
    d = state.data
    p = script.params
    base, p1, p2 = (d.xpos[b] for b in (task.base_body, task.piece_1_body, task.piece_2_body))
    rot_b, rot_1, rot_2 = (
        d.xmat[b].reshape(3, 3) for b in (task.base_body, task.piece_1_body, task.piece_2_body)
    )
    eef_pos, eef_rot = scripted.eef_pose(env, state)
    table = base[2] - _BASE_HALF_Z
    hand_yaw = scripted.yaw_of(eef_rot)
    q7 = d.qpos[env.robot.arm_qpos[6]]

    # piece_1: pads across the ridge (along piece_1's x), the turn of at most 90 degrees.
    g1_yaw = hand_yaw + scripted.wrist_turn(scripted.yaw_of(rot_1) - hand_yaw, jnp.pi, q7)
    rot_g1 = scripted.top_down_yaw(g1_yaw)
    grasp_1 = p1 + rot_1 @ jnp.array([0.0, p["ridge_dy"], _P1_HALF_Z - p["grasp_depth"]])

    # Into the hole: the plate square to the base (a 90-degree symmetry), centred on it.
    turn_1 = scripted.wrist_turn(scripted.yaw_of(rot_b) - scripted.yaw_of(rot_1), jnp.pi / 2, q7)
    rot_1_goal = scripted.rot_z(turn_1) @ eef_rot
    carry_1 = jnp.array([base[0], base[1], table + _CLEAR + p["carry_dz"] + _P1_HALF_Z])
    hover_1 = jnp.array([base[0], base[1], table + 2 * _BASE_HALF_Z + 0.015 + _P1_HALF_Z])
    lateral_1 = (base - p1).at[2].set(0.0)
    seat_1 = table + _P1_HALF_Z + 0.004
    above_base = eef_pos + (carry_1 - p1)
    align_1 = eef_pos + (hover_1 - p1)
    # Down only while centred over the hole (the plate has 6 mm of play).
    down_1 = jnp.where(jnp.linalg.norm(lateral_1) < 0.003, jnp.clip(seat_1 - p1[2], -0.015, 0.0), 0)
    lower_1 = eef_pos + lateral_1 + jnp.array([0.0, 0.0, down_1])
    retreat_1 = eef_pos.at[2].set(table + _CLEAR + 0.05)

    # piece_2: pads across the knob along piece_2's x or y (a 90-degree symmetry).
    g2_yaw = hand_yaw + scripted.wrist_turn(scripted.yaw_of(rot_2) - hand_yaw, jnp.pi / 2, q7)
    rot_g2 = scripted.top_down_yaw(g2_yaw)
    grasp_2 = p2 + jnp.array([0.0, 0.0, _KNOB_DZ + p["knob_dz"]])

    # Onto piece_1: the slot (piece_2's y) along the ridge (piece_1's y), a 180-degree symmetry.
    turn_2 = scripted.wrist_turn(scripted.yaw_of(rot_1) - scripted.yaw_of(rot_2), jnp.pi, q7)
    rot_2_goal = scripted.rot_z(turn_2) @ eef_rot
    ridge_top = p1[2] + _P1_HALF_Z
    carry_2 = jnp.array([p1[0], p1[1], table + _CLEAR + p["carry_dz"] + _P2_HALF_Z])
    hover_2 = jnp.array([p1[0], p1[1], ridge_top + 0.02 + _P2_HALF_Z])
    lateral_2 = (p1 - p2).at[2].set(0.0)
    rest_2 = table + 2 * _BASE_HALF_Z + _P2_HALF_Z  # legs on the base's rim
    down_2 = jnp.clip(rest_2 - 0.004 - p2[2], -0.01, 0.0)
    lower_2 = eef_pos + lateral_2 + jnp.array([0.0, 0.0, down_2])
    retreat_2 = eef_pos.at[2].set(table + _CLEAR + 0.1)

    # To piece_1's hover over the top of piece_2 (it stands 0.16 m, a hand start only 4 cm above
    # it): the straight way down from the start knocked piece_2 over where it stood between (D2
    # seed 11, episodes 5 and 13 of 16). High until over the grasp, then down to the hover.
    above_1 = grasp_1.at[2].add(p["hover_dz"])
    over_1 = jnp.linalg.norm((grasp_1 - eef_pos)[:2]) < 0.02
    above_1 = jnp.where(over_1, above_1, above_1.at[2].max(table + _CLEAR + 0.02))

    aligned_1 = (jnp.linalg.norm(hover_1 - p1) < 0.002) & (jnp.abs(turn_1) < 0.03)
    aligned_2 = (jnp.linalg.norm(hover_2 - p2) < 0.0015) & (jnp.abs(turn_2) < 0.015)
    opened = scripted.fingers_open(env, state, 0.03)  # pads clear of the piece
    # piece_1 hangs from its ridge like a pendulum (its centre of mass 2.5 cm below the pads), so
    # it is carried at most at 0.6 of the full speed, or it swings in the grasp.
    carry_speed = jnp.minimum(p["speed"], 0.6)

    Ph = scripted.Phase
    phases = [
        Ph(above_1, rot_g1, -1.0, 0.01, 0.1, 50, reached=over_1),  # HOVER_1
        Ph(grasp_1, rot_g1, -1.0, 0.003, 0.05, 30),  # DESCEND_1
        Ph(grasp_1, rot_g1, 1.0, timeout=8),  # GRASP_1
        Ph(
            eef_pos.at[2].set(table + _CLEAR + 0.05), eef_rot, 1.0, 0.03, 1.0, 30, speed=carry_speed
        ),  # LIFT_1  # fmt: skip
        Ph(above_base, rot_1_goal, 1.0, 0.01, 0.1, 60, speed=carry_speed),  # ABOVE_BASE
        Ph(align_1, rot_1_goal, 1.0, timeout=50, speed=0.3, reached=aligned_1),  # ALIGN_1
        Ph(
            lower_1, rot_1_goal, 1.0, timeout=30, speed=0.3, reached=p1[2] <= seat_1 + 0.002
        ),  # LOWER_1  # fmt: skip
        Ph(eef_pos, eef_rot, -1.0, timeout=10, reached=opened),  # RELEASE_1
        Ph(retreat_1, eef_rot, -1.0, 0.02, 1.0, 25),  # RETREAT_1
        Ph(grasp_2.at[2].add(p["hover_dz"]), rot_g2, -1.0, 0.01, 0.1, 50),  # HOVER_2
        Ph(grasp_2, rot_g2, -1.0, 0.003, 0.05, 30),  # DESCEND_2
        Ph(grasp_2, rot_g2, 1.0, timeout=8),  # GRASP_2
        Ph(
            eef_pos.at[2].set(table + _CLEAR + 0.08 + _KNOB_DZ), eef_rot, 1.0, 0.03, 1.0, 30
        ),  # LIFT_2  # fmt: skip
        Ph(eef_pos + (carry_2 - p2), rot_2_goal, 1.0, 0.01, 0.1, 60),  # ABOVE_PIECE_1
        Ph(
            eef_pos + (hover_2 - p2), rot_2_goal, 1.0, timeout=50, speed=0.3, reached=aligned_2
        ),  # ALIGN_2  # fmt: skip
        Ph(
            lower_2, rot_2_goal, 1.0, timeout=50, speed=0.3, reached=p2[2] <= rest_2 + 0.003
        ),  # LOWER_2  # fmt: skip
        Ph(eef_pos, eef_rot, -1.0, timeout=10, reached=opened),  # RELEASE_2
        Ph(retreat_2, eef_rot, -1.0),  # RETREAT_2: held to the end
    ]
    return scripted.run_phases(env, state, script, phases, p["speed"], max_pause=3)
