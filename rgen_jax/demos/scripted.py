"""Building blocks of scripted (waypoint state-machine) demonstrators.

A demonstrator is a pure function `(ScriptState, env State) -> (action, ScriptState)` of one
environment that reads privileged state, so it runs under `vmap` with the environment. Its phases
each name a target grip_site pose and a gripper command; the phase advances when the target is
reached (or its time runs out), after an optional pause. Per-episode randomness (approach offsets,
speed, pauses) lives in `ScriptState.params`, drawn once at reset, so ten demos differ.
"""

from typing import NamedTuple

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


def fingers_open(env: Env, state: State, gap: float) -> jax.Array:
    """Whether both fingers stand open wider than `gap` (m, each finger's joint): a release is
    done, the pads clear of what they held."""
    return jnp.min(jnp.abs(state.data.qpos[env.robot.finger_qpos])) > gap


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


class Phase(NamedTuple):
    """One waypoint of a demonstrator: a grip_site target and when it counts as reached.

    Attributes:
      pos, rot: target position (3,) and rotation (3, 3), world frame.
      grip: gripper command (-1 open, 1 closed).
      tol_pos, tol_rot: reached when within both (m, rad); 0 never (the phase then ends by its
        timeout, e.g. while the gripper closes).
      timeout: control steps after which the phase ends anyway.
      speed: largest normalised arm action (None: the episode's speed).
      reached: a test of its own (e.g. "the pod is seated"): with tolerances of 0 it alone
        decides, otherwise the pose test must hold too (e.g. "at the pose and aligned").
      skip: while true, the phase is passed over: each step, the run moves on from the current
        phase past every phase to skip before it acts (a branch taken only in some episodes).
    """

    pos: jax.Array
    rot: jax.Array
    grip: float
    tol_pos: float = 0.0
    tol_rot: float = 0.0
    timeout: int = 50
    speed: float | None = None
    reached: jax.Array | None = None
    skip: jax.Array | None = None


def run_phases(
    env: Env,
    state: State,
    script: ScriptState,
    phases: list[Phase],
    speed: jax.Array,
    max_pause: int = 3,
) -> tuple[jax.Array, ScriptState]:
    """One control step through a list of phases: act towards the current phase's target (no arm
    motion while paused) and advance when it is reached or times out. The last phase holds its
    target for the rest of the episode. Phases to skip from the current one on are passed over
    first. Returns (action (7,), next ScriptState)."""
    n = len(phases)
    skips = jnp.stack([jnp.asarray(False if ph.skip is None else ph.skip) for ph in phases])
    active = (jnp.arange(n) >= script.phase) & ~skips
    first = jnp.where(active.any(), jnp.argmax(active), n - 1)
    script = script.replace(phase=first, t=jnp.where(first != script.phase, 0, script.t))
    phase = first  # in [0, n - 1]
    pos_t = jnp.stack([jnp.asarray(ph.pos) for ph in phases])[phase]
    rot_t = jnp.stack([jnp.asarray(ph.rot) for ph in phases])[phase]
    grip = jnp.array([ph.grip for ph in phases], jnp.float32)[phase]
    speeds = jnp.stack([jnp.asarray(speed if ph.speed is None else ph.speed, jnp.float32)
                        for ph in phases])  # fmt: skip
    moving = jnp.where(script.pause > 0, 0.0, speeds[phase])
    action = pose_action(env, state, pos_t, rot_t, grip, moving)
    action = jnp.where(script.pause > 0, action.at[:6].set(0.0), action)

    pos_err, rot_err = pose_error(env, state, pos_t, rot_t)
    tol_pos = jnp.array([ph.tol_pos for ph in phases])[phase]
    tol_rot = jnp.array([ph.tol_rot for ph in phases])[phase]
    reached = (pos_err < tol_pos) & (rot_err < tol_rot)
    custom = jnp.array([ph.reached is not None for ph in phases])[phase]
    tests = jnp.stack([jnp.asarray(False if ph.reached is None else ph.reached)
                       for ph in phases])  # fmt: skip
    posed = tol_pos > 0
    reached = jnp.where(custom, tests[phase] & (reached | ~posed), reached)
    last = script.phase >= n - 1
    timeout = jnp.array([ph.timeout for ph in phases])[phase]
    script = advance(script, reached & ~last, jnp.where(last, 10**6, timeout), max_pause)
    return action, script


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


# -- Yaw helpers for top-down grasps ---------------------------------------------------------

Q7_LIMIT = 2.8973  # Panda joint 7 range (rad)
PAD_ABOVE_SITE = 0.0036  # the pads' centre sits this far above grip_site (gripper z down, m)


def yaw_of(rot: jax.Array) -> jax.Array:
    """Yaw (rad) of a rotation matrix's x axis about world z."""
    return jnp.arctan2(rot[1, 0], rot[0, 0])


def nearest_turn(delta: jax.Array, period: float) -> jax.Array:
    """`delta` wrapped into [-period / 2, period / 2) (a symmetry of `period` radians)."""
    return delta - period * jnp.round(delta / period)


def wrist_turn(
    delta: jax.Array, period: float, q7: jax.Array, margin: float = 0.4, near: float = 0.3
) -> jax.Array:
    """The smallest turn of a downward hand about the vertical equivalent to `delta` (mod
    `period`) that keeps the wrist (joint 7 at `q7`, which turns such a hand by -1 rad per rad of
    yaw) `margin` inside its limits; if none does, the one that leaves it most central. The
    predicted end q7 - turn changes little while the hand turns, so the choice holds along the
    way; the other joints turn the hand a little too, so a turn within `near` (rad) of done is
    kept while it leaves the wrist `margin / 4` inside its limits. Without that hysteresis a hand
    aligned with joint 7 just at `margin` swapped to a turn a period away and back, swinging the
    held object by tens of degrees."""
    base = nearest_turn(delta, period)
    cands = base + period * jnp.arange(-2, 3)
    cands = cands[jnp.argsort(jnp.abs(cands))]
    inside = jnp.where(jnp.abs(cands) < near, margin / 4, margin)
    ok = jnp.abs(q7 - cands) < Q7_LIMIT - inside
    return jnp.where(ok.any(), cands[jnp.argmax(ok)], cands[jnp.argmin(jnp.abs(q7 - cands))])


def rot_z(angle: jax.Array) -> jax.Array:
    """Rotation matrix about world z."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def top_down_yaw(yaw: jax.Array) -> jax.Array:
    """grip_site rotation pointing down with the pads closing along the world direction `yaw`."""
    return top_down_rotation(jnp.array([jnp.cos(yaw), jnp.sin(yaw), 0.0]))
