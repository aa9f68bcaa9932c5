"""MimicGen-mode generation: transformed source segments replayed open loop, batched.

Per environment and stage: pick a source demo (random or nearest reference-object pose), read
the reference object's pose now, carry that source's segment along with the object, join it to
the previous target by `n_interp` linear-interpolation steps, and follow the targets with OSC
delta actions plus N(0, noise^2) on the six arm dimensions; the gripper is copied. An episode
is kept when the task succeeds at any step (the caller filters). Everything is one jitted
`vmap(scan)` over episodes; no Python loops over environments or steps.
"""

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from rgen_jax import geometry
from rgen_jax.demos import source as src_lib
from rgen_jax.sim import controller as ctl
from rgen_jax.sim.env import Env, State


@dataclasses.dataclass(frozen=True)
class MimicGenConfig:
    """MimicGen's generation settings (reference/tasks.md 7).

    Attributes:
      n_interp: interpolation steps between consecutive segments.
      action_noise: std of the Gaussian noise on the normalised arm actions.
      selection: source selection, "random" or "nearest".
      nearest_k: the k of "nearest".
      per_stage_selection: select a source at every stage (MimicGen's
        `select_src_per_subtask: true`); False, as all five MimicGen task configs, selects one
        at the first stage and replays that demo's segments throughout the episode.
    """

    n_interp: int = 5
    action_noise: float = 0.05
    selection: str = "random"
    nearest_k: int = 3
    per_stage_selection: bool = False


@struct.dataclass
class ReplayState:
    """Progress of one generated episode.

    Attributes:
      stage: () int32 current stage.
      t: () int32 steps taken in the current stage (interpolation steps first).
      source: () int32 source demo used for the current stage.
      T_world_obj: (4, 4) reference object pose when the current stage started.
      T_from: (4, 4) target pose the interpolation starts from (the last target so far).
      T_target: (4, 4) the latest target pose.
      pending: () bool the current stage's segment is used up; the next stage begins at the
        next step (reading its reference object's pose then).
      rng: PRNG key.
    """

    stage: jax.Array
    t: jax.Array
    source: jax.Array
    T_world_obj: jax.Array
    T_from: jax.Array
    T_target: jax.Array
    pending: jax.Array
    rng: jax.Array


def interpolate_pose(T_a: jax.Array, T_b: jax.Array, frac: jax.Array) -> jax.Array:
    """Linear in position, along the geodesic in rotation; frac 0 -> T_a, 1 -> T_b."""
    rel = geometry.mat_to_axis_angle(T_b[:3, :3] @ T_a[:3, :3].T)
    rot = geometry.axis_angle_to_mat(frac * rel) @ T_a[:3, :3]
    return geometry.pose_matrix(T_a[:3, 3] + frac * (T_b[:3, 3] - T_a[:3, 3]), rot)


class MimicGenReplay:
    """Builds the per-step policy of MimicGen generation for one task's environment.

    Args:
      env: the task's environment.
      ref_bodies: per stage, the body id of its reference object.
      sources: the source segments (`source.build_sources`).
      config: generation settings.
    """

    def __init__(
        self,
        env: Env,
        ref_bodies: tuple[int, ...],
        sources: src_lib.SourceSegments,
        config: MimicGenConfig = MimicGenConfig(),
    ):
        if len(ref_bodies) != sources.length.shape[1]:
            raise ValueError(
                f"{len(ref_bodies)} reference objects for {sources.length.shape[1]} stages"
            )
        self.env = env
        self.ref_bodies = jnp.asarray(ref_bodies, jnp.int32)
        self.sources = sources
        self.config = config
        self.n_stages = len(ref_bodies)

    def _object_pose(self, state: State, stage: jax.Array) -> jax.Array:
        b = self.ref_bodies[stage]
        return geometry.pose_matrix(state.data.xpos[b], state.data.xmat[b].reshape(3, 3))

    def _begin_stage(self, rs: ReplayState, state: State, stage: jax.Array) -> ReplayState:
        rng, rng_sel = jax.random.split(rs.rng)
        T_obj = self._object_pose(state, stage)
        cfg = self.config
        source = src_lib.select_source(
            rng_sel, self.sources.T_world_obj[:, stage], T_obj, cfg.selection, cfg.nearest_k
        )
        if not cfg.per_stage_selection:
            source = jnp.where(stage > 0, rs.source, source)
        return rs.replace(
            stage=stage,
            t=jnp.zeros((), jnp.int32),
            source=source,
            T_world_obj=T_obj,
            T_from=rs.T_target,
            pending=jnp.zeros((), bool),
            rng=rng,
        )

    def init(self, rng: jax.Array, state: State) -> ReplayState:
        """Start an episode: the first stage begins from the current grip_site pose."""
        d = state.data
        site = self.env.robot.eef_site
        T_eef = geometry.pose_matrix(d.site_xpos[site], d.site_xmat[site].reshape(3, 3))
        zero = jnp.zeros((), jnp.int32)
        rs = ReplayState(
            stage=zero,
            t=zero,
            source=zero,
            T_world_obj=jnp.eye(4),
            T_from=T_eef,
            T_target=T_eef,
            pending=jnp.zeros((), bool),
            rng=rng,
        )
        return self._begin_stage(rs, state, jnp.zeros((), jnp.int32))

    def target(self, rs: ReplayState) -> tuple[jax.Array, jax.Array]:
        """(4, 4) target pose and gripper command at this step of the current stage."""
        s, k, n = rs.source, rs.stage, self.config.n_interp
        seg_eef = self.sources.T_world_eef[s, k]
        length = self.sources.length[s, k]
        l_idx = jnp.clip(rs.t - n, 0, length - 1)
        T_src = seg_eef[l_idx]
        T_new = src_lib.transform_to_object(T_src, self.sources.T_world_obj[s, k], rs.T_world_obj)
        T_first = src_lib.transform_to_object(
            seg_eef[0], self.sources.T_world_obj[s, k], rs.T_world_obj
        )
        frac = (rs.t + 1).astype(jnp.float32) / (n + 1)
        T_interp = interpolate_pose(rs.T_from, T_first, frac)
        T = jnp.where(rs.t < n, T_interp, T_new)
        grip = self.sources.gripper[s, k, jnp.where(rs.t < n, 0, l_idx)]
        return T, grip

    def step(self, rs: ReplayState, state: State) -> tuple[jax.Array, ReplayState]:
        """(7,) OSC action for this step, and the replay state for the next one."""
        nxt = jnp.minimum(rs.stage + 1, self.n_stages - 1)
        begun = self._begin_stage(rs, state, nxt)
        rs = jax.tree.map(lambda a, b: jnp.where(rs.pending, a, b), begun, rs)
        T, grip = self.target(rs)
        d = state.data
        site = self.env.robot.eef_site
        arm = ctl.target_pose_to_action(
            self.env.config.controller,
            d.site_xpos[site],
            d.site_xmat[site].reshape(3, 3),
            T[:3, 3],
            T[:3, :3],
        )
        rng, rng_noise = jax.random.split(rs.rng)
        arm = arm + self.config.action_noise * jax.random.normal(rng_noise, (6,))
        action = jnp.concatenate([jnp.clip(arm, -1.0, 1.0), grip[None]])
        t = rs.t + 1
        seg_end = t >= self.config.n_interp + self.sources.length[rs.source, rs.stage]
        pending = seg_end & (rs.stage < self.n_stages - 1)
        return action, rs.replace(t=t, T_target=T, pending=pending, rng=rng)
