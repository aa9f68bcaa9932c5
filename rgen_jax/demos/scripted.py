"""Building blocks of scripted (waypoint state-machine) demonstrators.

A demonstrator is a pure function `(ScriptState, env State) -> (action, ScriptState)` of one
environment that reads privileged state, so it runs under `vmap` with the environment. Its phases
each name a target grip_site pose and a gripper command; the phase advances when the target is
reached (or its time runs out), after an optional pause. Per-episode randomness (approach offsets,
speed, pauses) lives in `ScriptState.params`, drawn once at reset, so ten demos differ.
"""

import jax
import jax.numpy as jnp
from flax import struct

from rgen_jax import geometry
from rgen_jax.sim import controller as ctl
from rgen_jax.sim.env import Env, State


@struct.dataclass
class ScriptState:
    """Progress of one scripted episode.

    Attributes:
      phase: () int32 current phase.
      t: () int32 control steps spent in the current phase.
      pause: () int32 steps still to wait before the phase's motion starts.
      params: task-specific per-episode random parameters (dict of arrays).
      rng: PRNG key for pauses.
    """

    phase: jax.Array
    t: jax.Array
    pause: jax.Array
    params: dict[str, jax.Array]
    rng: jax.Array


def eef_pose(env: Env, state: State) -> tuple[jax.Array, jax.Array]:
    """Current grip_site position (3,) and rotation (3, 3), world frame."""
    d = state.data
    return d.site_xpos[env.robot.eef_site], d.site_xmat[env.robot.eef_site].reshape(3, 3)


def top_down_rotation(finger_axis: jax.Array, prefer_x: jax.Array | None = None) -> jax.Array:
    """grip_site rotation pointing straight down with the pads closing along `finger_axis`.

    The grip_site x axis is the pad-separation axis and z points out of the hand. With
    `prefer_x`, of the two equivalent choices (+/- finger_axis) the one nearer `prefer_x` is
    returned (pass the current x axis to turn the wrist by at most 90 degrees).
    """
    u = finger_axis.at[2].set(0.0)
    u = u / jnp.maximum(jnp.linalg.norm(u), 1e-9)
    if prefer_x is not None:
        u = jnp.where(jnp.dot(u, prefer_x) < 0, -u, u)
    z = jnp.array([0.0, 0.0, -1.0])
    return jnp.stack([u, jnp.cross(z, u), z], axis=1)


def pose_action(
    env: Env,
    state: State,
    target_pos: jax.Array,
    target_rot: jax.Array,
    gripper: jax.Array,
    max_action: jax.Array,
) -> jax.Array:
    """(7,) OSC action towards a target pose, each arm dimension clipped to +-max_action."""
    pos, rot = eef_pose(env, state)
    arm = ctl.target_pose_to_action(env.config.controller, pos, rot, target_pos, target_rot)
    return jnp.concatenate([jnp.clip(arm, -max_action, max_action), gripper[None]])


def pose_error(env: Env, state: State, target_pos, target_rot) -> tuple[jax.Array, jax.Array]:
    """Position (m) and rotation (rad) error of grip_site to a target."""
    pos, rot = eef_pose(env, state)
    return jnp.linalg.norm(target_pos - pos), geometry.rotation_angle(rot, target_rot)


def advance(
    script: ScriptState,
    reached: jax.Array,
    timeout: jax.Array,
    max_pause: int,
) -> ScriptState:
    """Step the phase clock; move to the next phase when reached or timed out."""
    rng, rng_pause = jax.random.split(script.rng)
    in_pause = script.pause > 0
    done = ~in_pause & (reached | (script.t >= timeout))
    new_pause = jax.random.randint(rng_pause, (), 0, max_pause + 1)
    return script.replace(
        phase=jnp.where(done, script.phase + 1, script.phase),
        t=jnp.where(done, 0, script.t + jnp.where(in_pause, 0, 1)),
        pause=jnp.where(done, new_pause, jnp.maximum(script.pause - 1, 0)),
        rng=rng,
    )


def relative_transform(
    pos_a: jax.Array, rot_a: jax.Array, pos_b: jax.Array, rot_b: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Pose of frame b in frame a: (R_a^T (p_b - p_a), R_a^T R_b)."""
    return rot_a.T @ (pos_b - pos_a), rot_a.T @ rot_b


def compose(
    pos_a: jax.Array, rot_a: jax.Array, pos_ab: jax.Array, rot_ab: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """World pose of frame b given a's world pose and b's pose in a."""
    return pos_a + rot_a @ pos_ab, rot_a @ rot_ab
