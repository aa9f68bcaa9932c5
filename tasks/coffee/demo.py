"""Scripted Coffee demonstrator: grasp the pod from above, lower it into the holder, let go, then
reach over the open lid and push it shut from behind.

Reads privileged object poses; runs under `vmap`. Per-episode variety: hover height, grasp
height on the pod, speed, carrying height, where along the lid it pushes, and random pauses.

The lid is pushed on its top face (which faces backwards while the lid stands open at 2pi/3),
at a point that leads the measured hinge angle, so the push follows the lid down its arc; past
vertical, gravity helps. Pad/holder contacts are not modelled (tasks/coffee/scene.xml has no such
pairs), so the pod is carried nearly to its seat before it is released.
"""

import jax
import jax.numpy as jnp

from rgen_jax.demos import scripted
from rgen_jax.sim.env import Env, State

(
    HOVER,
    DESCEND,
    GRASP,
    LIFT,
    ABOVE,
    ALIGN,
    LOWER,
    RELEASE,
    RETREAT,
    OVER,
    BEHIND,
    PUSH,
    PRESS,
) = range(13)
_SEATED_DZ = 0.0071  # pod centre above the holder centre when the pod rests on the floor
HINGE = jnp.array([0.0, 0.0605, 0.106])  # lid hinge axis point, machine frame
LID_LENGTH = 0.088
LID_HALF_THICK = 0.0095
# The open lid's lane (`pod_phases(lid_lane=True)`), machine frame: a hand carried at the holder's
# height is clear of the open lid where its centre is in front of `_LANE_Y` (the lid's front face
# at the hinge, 6.9 cm, + the hand's half thickness 1.6 cm + 1 cm) or beside `_LANE_X` (the lid's
# half width 3 cm + the long hand's half length 10 cm + 1 cm).
_LANE_Y = 0.095
_LANE_X = 0.14


def init_script(rng: jax.Array) -> scripted.ScriptState:
    """Per-episode random parameters of the demonstrator."""
    keys = jax.random.split(rng, 7)
    params = {
        "hover_dz": jax.random.uniform(keys[0], (), minval=0.04, maxval=0.08),
        "grasp_dz": jax.random.uniform(keys[1], (), minval=0.0, maxval=0.005),
        "speed": jax.random.uniform(keys[2], (), minval=0.6, maxval=1.0),
        "carry_dz": jax.random.uniform(keys[3], (), minval=0.02, maxval=0.04),
        "push_r": jax.random.uniform(keys[4], (), minval=0.06, maxval=0.08),
        "release_dz": jax.random.uniform(keys[5], (), minval=0.001, maxval=0.003),
    }
    zero = jnp.zeros((), jnp.int32)
    return scripted.ScriptState(phase=zero, t=zero, pause=zero, params=params, rng=keys[6])


def lid_point(machine_pos, machine_rot, r, angle, n):
    """World point at distance r from the hinge along the lid at `angle`, n off its top face."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    local = HINGE + r * jnp.array([0.0, c, s]) + n * jnp.array([0.0, -s, c])
    return machine_pos + machine_rot @ local


def lane_beside_lid(machine_pos, machine_rot, eef_pos, above_pos) -> tuple[jax.Array, jax.Array]:
    """(clear, via): whether the straight carry of the hand from `eef_pos` to `above_pos` keeps
    clear of the open lid, and the point beside the lid, in line with `above_pos` along the hinge
    axis on the hand's side, to go through where it does not. The line is clear where it first
    comes in front of the lid (machine-frame y `_LANE_Y`) beside it (|x| >= `_LANE_X`)."""
    e, a = machine_rot.T @ (eef_pos - machine_pos), machine_rot.T @ (above_pos - machine_pos)
    s = jnp.clip((_LANE_Y - e[1]) / jnp.where(a[1] > e[1], a[1] - e[1], 1.0), 0.0, 1.0)
    clear = (e[1] >= _LANE_Y) | (jnp.abs(e[0] + s * (a[0] - e[0])) >= _LANE_X)
    side = jnp.where(e[0] >= 0.0, 1.0, -1.0)
    return clear, machine_pos + machine_rot @ a.at[0].set(side * (_LANE_X + 0.02))


def pod_phases(
    task, env: Env, state: State, p: dict, prefer_axis=None, lid_lane=False
) -> list[scripted.Phase]:
    """The demonstrator's phases HOVER ... PRESS from `state`: grasp the pod, seat it in the
    holder, close the lid. `task` has `pod_body`, `holder_body`, `machine_body`, `hinge_angle`
    and `lid_closed` (Coffee; Coffee Preparation reuses them for its last two stages). The pads
    close along the pod's x or y, whichever is nearer `prefer_axis` (default: the hand's x, the
    smaller wrist turn).

    `lid_lane`: one more phase, LANE, between LIFT and ABOVE (so 14 phases, ABOVE ... PRESS one
    later). Where the straight carry to ABOVE would sweep the long hand through the open lid (a
    pod starting behind the lid's plane, as Coffee Preparation's drawer puts it for a machine
    turned towards the robot), the hand first goes beside the lid, in line with the holder along
    the hinge axis, and comes in along that axis; skipped where the straight carry is clear."""
    d = state.data
    pod = d.xpos[task.pod_body]
    pod_rot = d.xmat[task.pod_body].reshape(3, 3)
    holder = d.xpos[task.holder_body]
    machine_pos = d.xpos[task.machine_body]
    machine_rot = d.xmat[task.machine_body].reshape(3, 3)
    hinge = task.hinge_angle(d)
    eef_pos, eef_rot = scripted.eef_pose(env, state)

    # Grasp: top-down, pads closing across the pod's core along its x or y (the pod is nearly
    # round, so either holds it).
    cand_x, cand_y = pod_rot[:, 0], pod_rot[:, 1]
    prefer = eef_rot[:, 0] if prefer_axis is None else prefer_axis
    axis = jnp.where(
        jnp.abs(jnp.dot(cand_x, prefer)) >= jnp.abs(jnp.dot(cand_y, prefer)),
        cand_x,
        cand_y,
    )
    rot_grasp = scripted.top_down_rotation(axis, prefer_x=eef_rot[:, 0])
    grasp = pod + jnp.array([0.0, 0.0, p["grasp_dz"] - scripted.PAD_ABOVE_SITE])

    # Carrying: turn the pads parallel to the lid hinge (the long hand then clears the open lid)
    # and servo the pod itself, wherever it sits in the hand, over the holder and down.
    rot_carry = scripted.top_down_rotation(machine_rot[:, 0], prefer_x=eef_rot[:, 0])
    eef_from_pod = eef_pos - pod  # eef target = pod target + this
    holder_top = holder[2] + 0.028
    carry_z = holder_top + 0.0231 + p["carry_dz"]
    lateral = (holder - pod).at[2].set(0.0)
    aligned = jnp.linalg.norm(lateral) < 0.001
    above_pos = jnp.array([holder[0], holder[1], carry_z]) + eef_from_pod
    align_pos = eef_pos + lateral + jnp.array([0.0, 0.0, carry_z - pod[2]])
    seat_z = holder[2] + _SEATED_DZ + p["release_dz"]
    down = jnp.clip(seat_z - pod[2], -0.015, 0.0)
    lower_pos = eef_pos + lateral + jnp.array([0.0, 0.0, down])

    # Lid: over its tip, down behind its top face, then push along its arc.
    rot_push = scripted.top_down_rotation(machine_rot[:, 0], prefer_x=eef_rot[:, 0])
    clear = LID_HALF_THICK + 0.035
    over_pos = lid_point(machine_pos, machine_rot, LID_LENGTH + 0.035, hinge, 0.0)
    over_pos = over_pos.at[2].set(jnp.maximum(over_pos[2], holder_top + 0.12))
    behind_pos = lid_point(machine_pos, machine_rot, p["push_r"], hinge, clear)
    lead = jnp.maximum(hinge - 0.35, -0.05)
    push_pos = lid_point(machine_pos, machine_rot, p["push_r"], lead, LID_HALF_THICK + 0.004)
    press_pos = lid_point(machine_pos, machine_rot, p["push_r"], -0.03, LID_HALF_THICK + 0.004)
    retreat_pos = jnp.array([eef_pos[0], eef_pos[1], holder_top + 0.12])
    opened = scripted.fingers_open(env, state, 0.025)  # pads clear of the pod

    Ph = scripted.Phase
    lane = []
    if lid_lane:
        lane_clear, lane_pos = lane_beside_lid(machine_pos, machine_rot, eef_pos, above_pos)
        lane = [Ph(lane_pos, rot_carry, 1.0, 0.02, 0.15, 60, skip=lane_clear)]  # LANE
    return [
        Ph(grasp.at[2].add(p["hover_dz"]), rot_grasp, -1.0, 0.01, 0.1, 60),  # HOVER
        Ph(grasp, rot_grasp, -1.0, 0.003, 0.05, 40),  # DESCEND
        Ph(grasp, rot_grasp, 1.0, timeout=8),  # GRASP
        Ph(
            eef_pos.at[2].set(carry_z + 0.03 + eef_from_pod[2]), rot_grasp, 1.0, 0.015, 1.0, 40
        ),  # LIFT  # fmt: skip
        *lane,
        Ph(above_pos, rot_carry, 1.0, 0.008, 0.1, 60),  # ABOVE
        Ph(align_pos, rot_carry, 1.0, timeout=30, speed=0.25, reached=aligned),  # ALIGN
        Ph(
            lower_pos,
            rot_carry,
            1.0,
            timeout=50,
            speed=0.4,
            reached=(pod[2] <= seat_z + 0.001) & aligned,
        ),  # LOWER  # fmt: skip
        Ph(eef_pos, eef_rot, -1.0, timeout=15, reached=opened),  # RELEASE
        Ph(retreat_pos, eef_rot, -1.0, 0.02, 1.0, 30),  # RETREAT
        Ph(over_pos, rot_push, 1.0, 0.02, 0.15, 50),  # OVER
        Ph(behind_pos, rot_push, 1.0, 0.01, 0.1, 40),  # BEHIND
        Ph(push_pos, rot_push, 1.0, timeout=80, speed=0.5, reached=task.lid_closed(d)),  # PUSH
        Ph(press_pos, rot_push, 1.0),  # PRESS: held to the end
    ]


def script_step(task, env: Env, script: scripted.ScriptState, state: State):
    """One control step of the demonstrator: (action (7,), next ScriptState)."""
    phases = pod_phases(task, env, state, script.params)
    return scripted.run_phases(env, state, script, phases, script.params["speed"], max_pause=3)
