"""Source demos as stage segments on the device, and the object-centric transform (MimicGen).

A source demo is split into its task's stages at the first 0->1 edge of each non-final stage's
termination signal plus a random offset in that stage's range (the final stage runs to the end).
Each segment keeps, per step, the controller's target pose of grip_site (what the OSC was asked
to reach: the recorded pose moved by the recorded delta action) and the gripper command, and the
pose of the stage's reference object at the segment's first step. For a new scene the segment is
carried along with the object:

    T_world_eef_new = T_world_obj_new @ inv(T_world_obj_src) @ T_world_eef_src.

A stage marked `carried` (an insert: the previous stage's object travels in the hand) can
instead be carried so that the held object, not the hand, follows the source's path relative to
the reference object, whatever the grasp: with T_eef_held the held object's pose in the grip
frame at the segment's start (source) and now (new scene),

    T_world_eef_new = T_world_obj_new @ inv(T_world_obj_src) @ T_world_eef_src
                      @ T_eef_held_src @ inv(T_eef_held_new).

MimicGen does not do this (its replay is the first formula); skill-mode generation and the
privileged teacher do, for the stages that ask for it.
"""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rgen_jax import geometry


@struct.dataclass
class SourceSegments:
    """Every source demo's stage segments, padded to one length.

    Attributes:
      T_world_eef: (S, K, L, 4, 4) grip_site target pose of source s, stage k, step l.
      gripper: (S, K, L) gripper command (-1 open, +1 closed) at each step.
      length: (S, K) int32 number of valid steps of each segment (>= 1).
      T_world_obj: (S, K, 4, 4) pose of the stage's reference object at the segment's start.
      start: (S, K) int32 index of the segment's first step in its source demo.
      T_eef_held: (S, K, 4, 4) pose of the held object (the previous stage's reference object)
        in the grip_site frame at the segment's start (identity where the stage is not carried).
      carried: (K,) bool the stage is carried by its held object (`Stage.carried`).
    """

    T_world_eef: jax.Array
    gripper: jax.Array
    length: jax.Array
    T_world_obj: jax.Array
    start: jax.Array
    T_eef_held: jax.Array | None = None
    carried: jax.Array | None = None


def stage_bounds(
    signals: list[np.ndarray | None],
    offsets: list[tuple[int, int]],
    n_steps: int,
    rng: np.random.Generator,
) -> list[tuple[int, int]]:
    """[start, end) of each stage of one demo.

    Args:
      signals: per stage its (T,) termination signal, None for the final stage.
      offsets: per stage the (lo, hi) inclusive range of the random offset after the signal edge.
      n_steps: T, the demo's length.

    Raises:
      ValueError: a non-final stage's signal never rises, or the stages do not fit in order.
    """
    bounds, start = [], 0
    for k, (sig, (lo, hi)) in enumerate(zip(signals, offsets, strict=True)):
        if k == len(signals) - 1:
            end = n_steps
        else:
            if sig is None:
                raise ValueError(f"stage {k} is not the last stage but has no termination signal")
            s = np.asarray(sig).astype(bool).reshape(-1)
            rises = np.flatnonzero(s & ~np.concatenate([[False], s[:-1]]))
            rises = rises[rises > start]
            if len(rises) == 0:
                raise ValueError(f"stage {k}'s termination signal never rises after step {start}")
            end = int(rises[0]) + int(rng.integers(lo, hi + 1))
            end = min(max(end, start + 1), n_steps - 1)
        if end <= start:
            raise ValueError(f"stage {k} would be empty (start {start}, end {end})")
        bounds.append((start, end))
        start = end
    return bounds


def target_poses(eef_pose: np.ndarray, actions: np.ndarray, max_dpos: float, max_drot: float):
    """(T, 4, 4) controller targets: the recorded pose moved by the recorded delta action.

    The inverse of `controller.target_pose_to_action` (robosuite OSC `set_goal`, delta mode).
    """
    a = np.clip(actions, -1.0, 1.0)
    rot = np.asarray(jax.vmap(geometry.axis_angle_to_mat)(jnp.asarray(a[:, 3:6] * max_drot)))
    out = np.array(eef_pose, dtype=np.float64)
    out[:, :3, 3] = eef_pose[:, :3, 3] + a[:, :3] * max_dpos
    out[:, :3, :3] = rot @ eef_pose[:, :3, :3]
    return out


def build_sources(
    demos: list[dict],
    stages,
    max_dpos: float,
    max_drot: float,
    rng: np.random.Generator,
    skill_only: bool = False,
) -> SourceSegments:
    """Split every demo (robomimic dict from `demos.hdf5.read_demos`) into padded segments.

    Args:
      stages: the task's `Stage`s (name, reference_object, offset, approach).
      skill_only: keep only each stage's skill part: from the first step where grip_site is
        within `stage.approach` of the reference object (skill mode; the planner does the rest).
    """
    if not demos:
        raise ValueError("no source demos")
    segs = []
    for i, demo in enumerate(demos):
        info = demo["datagen_info"]
        n = len(demo["actions"])
        signals = [
            np.asarray(info["subtask_term_signals"][s.name]) if k < len(stages) - 1 else None
            for k, s in enumerate(stages)
        ]
        try:
            bounds = stage_bounds(signals, [s.offset for s in stages], n, rng)
        except ValueError as err:
            raise ValueError(f"source demo {i}: {err}") from err
        targets = target_poses(np.asarray(info["eef_pose"]), demo["actions"], max_dpos, max_drot)
        grip = np.sign(np.asarray(demo["actions"])[:, -1])
        per_stage = []
        eef_pos = np.asarray(info["eef_pose"])[:, :3, 3]
        for k, (s, (lo, hi)) in enumerate(zip(stages, bounds, strict=True)):
            obj = np.asarray(info["object_poses"][s.reference_object])
            a = lo
            if skill_only and s.approach is not None:
                near = np.linalg.norm(eef_pos[lo:hi] - obj[lo:hi, :3, 3], axis=-1) < s.approach
                if near.any():
                    a = lo + int(np.argmax(near))
            held = np.eye(4)
            if s.carried:
                if k == 0:
                    raise ValueError(f"stage {s.name!r} is carried but holds nothing (stage 0)")
                T_held = np.asarray(info["object_poses"][stages[k - 1].reference_object])[a]
                held = np.asarray(pose_inv(jnp.asarray(info["eef_pose"][a]))) @ T_held
            per_stage.append((targets[a:hi], grip[a:hi], obj[a], a, held))
        segs.append(per_stage)
    n_src, n_stage = len(segs), len(stages)
    max_len = max(len(seg[0]) for per in segs for seg in per)
    eef = np.tile(np.eye(4), (n_src, n_stage, max_len, 1, 1))
    grip = np.zeros((n_src, n_stage, max_len))
    length = np.zeros((n_src, n_stage), np.int32)
    obj = np.zeros((n_src, n_stage, 4, 4))
    held = np.zeros((n_src, n_stage, 4, 4))
    start = np.zeros((n_src, n_stage), np.int32)
    for i, per in enumerate(segs):
        for k, (t, g, o, a, h) in enumerate(per):
            n = len(t)
            eef[i, k, :n], grip[i, k, :n], length[i, k] = t, g, n
            eef[i, k, n:], grip[i, k, n:] = t[-1], g[-1]  # pad by holding the last target
            obj[i, k], start[i, k], held[i, k] = o, a, h
    f32 = jnp.float32
    return SourceSegments(
        T_world_eef=jnp.asarray(eef, f32),
        gripper=jnp.asarray(grip, f32),
        length=jnp.asarray(length),
        T_world_obj=jnp.asarray(obj, f32),
        start=jnp.asarray(start),
        T_eef_held=jnp.asarray(held, f32),
        carried=jnp.asarray([s.carried for s in stages]),
    )


def task_sources(task, demos: list[dict], seed: int, skill_only: bool) -> SourceSegments:
    """`build_sources` with the task's stages and controller scaling; the split offsets come
    from `seed`, so generation and the HSP's privileged teacher see the same segments."""
    ccfg = task.env_config.controller
    return build_sources(
        demos,
        task.stages(),
        ccfg.max_delta_pos,
        ccfg.max_delta_rot,
        np.random.default_rng(seed),
        skill_only=skill_only,
    )


def pose_inv(T: jax.Array) -> jax.Array:
    """Inverse of a (..., 4, 4) rigid transform."""
    rot_t = jnp.swapaxes(T[..., :3, :3], -1, -2)
    pos = -(rot_t @ T[..., :3, 3:])[..., 0]
    out = jnp.zeros_like(T).at[..., :3, :3].set(rot_t).at[..., :3, 3].set(pos)
    return out.at[..., 3, 3].set(1.0)


def transform_to_object(
    T_world_eef_src: jax.Array, T_world_obj_src: jax.Array, T_world_obj_new: jax.Array
) -> jax.Array:
    """Carry (..., 4, 4) eef poses along with their reference object (see the module docstring)."""
    return T_world_obj_new @ pose_inv(T_world_obj_src) @ T_world_eef_src


def pose_distance(T_a: jax.Array, T_b: jax.Array) -> jax.Array:
    """MimicGen's nearest-object distance: position L2 (m) + rotation angle (rad), weights 1, 1."""
    dpos = jnp.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    rel = jnp.swapaxes(T_a[..., :3, :3], -1, -2) @ T_b[..., :3, :3]
    cos = jnp.clip((jnp.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return dpos + jnp.arccos(cos)


def select_source(
    rng: jax.Array, T_world_obj_src: jax.Array, T_world_obj_now: jax.Array, strategy: str, k: int
) -> jax.Array:
    """Index of the source demo to use for one stage.

    Args:
      T_world_obj_src: (S, 4, 4) each source's reference-object pose at this stage's start.
      T_world_obj_now: (4, 4) the reference object's pose now.
      strategy: "random" (uniform) or "nearest" (uniform among the k nearest by `pose_distance`).
    """
    n_src = T_world_obj_src.shape[0]
    if strategy == "random":
        return jax.random.randint(rng, (), 0, n_src)
    if strategy != "nearest":
        raise ValueError(f"unknown source selection {strategy!r}; use 'random' or 'nearest'")
    k = min(k, n_src)
    dist = pose_distance(T_world_obj_src, T_world_obj_now[None])
    nearest = jnp.argsort(dist)[:k]
    return nearest[jax.random.randint(rng, (), 0, k)]


def transformed_segment(
    rng: jax.Array,
    sources: SourceSegments,
    k: jax.Array,
    T_world_obj: jax.Array,
    selection: str = "random",
    nearest_k: int = 3,
    T_eef_held: jax.Array | None = None,
    keep: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Pick a source for stage `k` and carry its segment to the reference object's pose.

    `keep`: () int32, a source index to use instead of selecting one when >= 0 (MimicGen's
    per-episode selection, `select_src_per_subtask: false`: the first stage's choice is kept).

    Returns the source index and its (L, 4, 4) eef targets in the new scene; the first is the
    stage's initiation pose (the privileged teacher I^Priv of the paper, HSP-Class of
    SkillMimicGen, when `sources` hold skill segments). With `T_eef_held` (4, 4), the held
    object's pose in the grip frame now, a carried stage follows its held object instead (see
    the module docstring); other stages ignore it.
    """
    s = select_source(rng, sources.T_world_obj[:, k], T_world_obj, selection, nearest_k)
    if keep is not None:
        s = jnp.where(keep >= 0, keep, s)
    seg = transform_to_object(sources.T_world_eef[s, k], sources.T_world_obj[s, k], T_world_obj)
    if T_eef_held is not None and sources.carried is not None:
        regrip = sources.T_eef_held[s, k] @ pose_inv(T_eef_held)
        seg = jnp.where(sources.carried[k], seg @ regrip, seg)
    return s, seg


def held_in_hand(
    sources: SourceSegments, d, eef_site: int, ref_bodies: jax.Array, k: jax.Array
) -> jax.Array | None:
    """`transformed_segment`'s T_eef_held for stage `k` of MJX data `d`: the pose of the previous
    stage's reference object in the grip_site frame (identity at stage 0); None when no stage of
    `sources` is carried (nothing to compute)."""
    if sources.carried is None or not np.any(np.asarray(sources.carried)):
        return None
    b = ref_bodies[jnp.maximum(k - 1, 0)]
    T_eef = geometry.pose_matrix(d.site_xpos[eef_site], d.site_xmat[eef_site].reshape(3, 3))
    T_held = geometry.pose_matrix(d.xpos[b], d.xmat[b].reshape(3, 3))
    return jnp.where(k > 0, pose_inv(T_eef) @ T_held, jnp.eye(4))
