"""Scripted Threading demonstrator: grasp the shaft from above, lift, align with the ring, insert.

Reads privileged object poses; runs under `vmap`. Per-episode variety: hover height, grasp point
along the shaft, speed, the stand-off before insertion, and random pauses between phases.
"""

import jax
import jax.numpy as jnp

from rgen_jax.demos import scripted
from rgen_jax.sim.env import Env, State

HOVER, DESCEND, CLOSE, LIFT, ABOVE, PRE, INSERT, HOLD = range(8)
_SHAFT_IN_BODY = jnp.array([0.0, -0.02, 0.0])  # shaft geom centre in the needle body frame
_TIP_TO_CENTRE = 0.06  # shaft centre to tip (m)


def init_script(rng: jax.Array) -> scripted.ScriptState:
    """Per-episode random parameters of the demonstrator."""
    keys = jax.random.split(rng, 6)
    params = {
        "hover_dz": jax.random.uniform(keys[0], (), minval=0.05, maxval=0.09),
        "grasp_y": jax.random.uniform(keys[1], (), minval=-0.012, maxval=0.008),
        "speed": jax.random.uniform(keys[2], (), minval=0.6, maxval=1.0),
        "standoff": jax.random.uniform(keys[3], (), minval=0.02, maxval=0.04),
        "lift_z": jax.random.uniform(keys[4], (), minval=1.03, maxval=1.07),
        "u_sign": jnp.zeros(()),  # finger direction (+/- needle x), chosen at the first step
    }
    zero = jnp.zeros((), jnp.int32)
    return scripted.ScriptState(phase=zero, t=zero, pause=zero, params=params, rng=keys[5])


def script_step(task, env: Env, script: scripted.ScriptState, state: State):
    """One control step of the demonstrator: (action (7,), next ScriptState)."""
    d = state.data
    p = script.params
    needle_pos = d.xpos[task.needle_body]
    needle_rot = d.xmat[task.needle_body].reshape(3, 3)
    tripod_rot = d.xmat[task.tripod_body].reshape(3, 3)
    ring = d.site_xpos[task.ring_site]
    eef_pos, eef_rot = scripted.eef_pose(env, state)

    # Grasp: top-down, pads closing across the shaft (needle x), centred on the shaft.
    grasp = needle_pos + needle_rot @ jnp.array([0.0, p["grasp_y"], 0.0])
    grasp = grasp.at[2].add(-scripted.PAD_ABOVE_SITE)

    # Insertion: tip along the ring axis, coming from the side the needle is on.
    axis = tripod_rot[:, 0].at[2].set(0.0)
    axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-9)
    side = jnp.where(jnp.dot(ring - needle_pos, axis) >= 0, 1.0, -1.0)
    tip_dir = side * axis
    y_axis = -tip_dir  # needle +y (towards the handle) points away from the ring
    z_axis = jnp.array([0.0, 0.0, 1.0])
    rot_needle_goal = jnp.stack([jnp.cross(y_axis, z_axis), y_axis, z_axis], axis=1)

    # Top-down grasp across the shaft, pads closing along +u or -u (u = needle x). The choice is
    # made once, at the first step, by predicting joint 7 (the wrist roll, which the Panda has to
    # spend on every gripper yaw the base joint does not supply: yaw = j1 - j7 + const) at the
    # grasp and at the insertion, and keeping the sign whose prediction stays further inside the
    # joint limits.
    q = d.qpos[env.robot.arm_qpos]
    u = needle_rot[:, 0]

    def base_yaw(point):
        return jnp.arctan2(point[1], point[0] + 0.56)  # robot base at (-0.56, 0)

    def wrap(a):
        return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi

    def worst_j7(sign):
        uu = sign * u
        x_ins = rot_needle_goal @ (needle_rot.T @ uu)
        yaw_now = jnp.arctan2(eef_rot[1, 0], eef_rot[0, 0])
        yaw_g, yaw_i = jnp.arctan2(uu[1], uu[0]), jnp.arctan2(x_ins[1], x_ins[0])
        j1_now, j1_g, j1_i = q[0], base_yaw(needle_pos), base_yaw(ring)
        j7_g = q[6] + (j1_g - j1_now) - wrap(yaw_g - yaw_now)
        j7_i = j7_g + (j1_i - j1_g) - wrap(yaw_i - yaw_g)
        return jnp.maximum(jnp.abs(j7_g), jnp.abs(j7_i))

    best = jnp.where(worst_j7(1.0) <= worst_j7(-1.0), 1.0, -1.0)
    u_sign = jnp.where(p["u_sign"] == 0, best, p["u_sign"])
    script = script.replace(params={**p, "u_sign": u_sign})
    u = u_sign * u
    rot_grasp = scripted.top_down_rotation(u)
    eef_in_needle = scripted.relative_transform(needle_pos, needle_rot, eef_pos, eef_rot)

    def eef_for_shaft(shaft_centre):
        body = shaft_centre - rot_needle_goal @ _SHAFT_IN_BODY
        return scripted.compose(body, rot_needle_goal, *eef_in_needle)

    pre_pos, pre_rot = eef_for_shaft(ring - tip_dir * (_TIP_TO_CENTRE + 0.005 + p["standoff"]))
    # Alignment of the needle itself with the hole (what insertion needs, whatever the grasp
    # slipped): lateral offset of the shaft centre from the ring axis, and the shaft's tilt.
    shaft = d.geom_xpos[task.shaft_geom]
    rel = tripod_rot.T @ (shaft - ring)
    lateral = jnp.linalg.norm(rel[1:])
    tilt = jnp.arccos(jnp.clip(jnp.dot(-needle_rot[:, 1], tip_dir), -1.0, 1.0))
    aligned = (lateral < 0.0015) & (tilt < 0.035)
    # Insertion servo: push the shaft along the hole axis a few mm per step while cancelling its
    # measured lateral offset, so controller lag or grasp slip cannot walk it into the ring.
    remaining = jnp.dot(ring + tip_dir * 0.002 - shaft, tip_dir)
    lateral_world = tripod_rot[:, 1:] @ rel[1:]
    push = tip_dir * jnp.clip(remaining, 0.0, 0.006) - lateral_world
    in_pos = eef_pos + push
    _, in_rot = eef_for_shaft(ring + tip_dir * 0.002)
    above_pos = pre_pos.at[2].set(jnp.maximum(pre_pos[2] + 0.05, p["lift_z"]))

    lift_pos = jnp.array([eef_pos[0], eef_pos[1], p["lift_z"]])
    Ph = scripted.Phase
    phases = [
        Ph(grasp.at[2].add(p["hover_dz"]), rot_grasp, -1.0, 0.012, 0.1, 60),  # HOVER
        Ph(grasp, rot_grasp, -1.0, 0.004, 0.06, 40),  # DESCEND
        Ph(grasp, rot_grasp, 1.0, timeout=10),  # CLOSE
        Ph(lift_pos, eef_rot, 1.0, 0.015, 1.0, 40),  # LIFT
        Ph(above_pos, pre_rot, 1.0, 0.015, 0.1, 60),  # ABOVE
        Ph(pre_pos, pre_rot, 1.0, 0.01, 0.1, 80, speed=0.25, reached=aligned),  # PRE
        Ph(in_pos, in_rot, 1.0, 0.0005, 0.04, 80, speed=0.2),  # INSERT
        Ph(in_pos, in_rot, 1.0, speed=0.2),  # HOLD: held to the end
    ]
    return scripted.run_phases(env, state, script, phases, p["speed"], max_pause=3)
