"""End-to-end distillation (the paper's section 4.5 and App. C.6): the hybrid policy's
successful episodes, executed in the OSC action space alone (`HSPConfig.connect_osc`: connect
segments as OSC delta poses, Gaussian action noise 0.01), become a robomimic dataset on which
one behaviour-cloned policy learns the whole task; that policy then runs without a planner.

`collect` gathers the trajectories, `skill_samples` turns them into one BC sample set (every
step, all stages, the skill imitation's inputs and targets), `make_rollout` evaluates the
distilled policy.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from rgen_jax.policy import networks as nets
from rgen_jax.sim.wrappers import batched_scan

# What a dataset keeps of a rollout's trajectory (`HSP.rollout(trajectory=True)`).
DEMO_KEYS = ("obs", "actions", "states", "datagen_info", "skill_info")
# The hybrid variants whose trajectories the paper distils (Table 3): the fine-tuned policy
# with the privileged pose teacher, and HSP-Priv for the baseline row.
SOURCE_VARIANTS = ("reinforcegen_priv", "hsp_priv")


def trajectory_demos(traj: dict, limit: int | None = None) -> list[dict]:
    """The successful episodes of a batch's trajectory (host arrays, (T, B, ...)), each cut at
    its first successful step (that step's action included) and kept only where it stayed
    stable until then; at most `limit`. Each demo holds `DEMO_KEYS`, (T_i, ...) per key."""
    success, unstable = np.asarray(traj["success"]), np.asarray(traj["unstable"])
    demos = []
    for i in range(success.shape[1]):
        if limit is not None and len(demos) >= limit:
            break
        if not success[:, i].any():
            continue
        end = int(np.argmax(success[:, i])) + 1
        if unstable[:end, i].any():
            continue
        demos.append(
            jax.tree.map(
                lambda x, i=i, end=end: np.asarray(x[:end, i]), {k: traj[k] for k in DEMO_KEYS}
            )  # fmt: skip
        )
    return demos


def collect(rollout, num: int, batch: int, seed: int, max_attempts: int, log=print):
    """Batches of `rollout(keys (batch, 2)) -> traj` (a jitted `HSP.rollout(...,
    trajectory=True)`'s fifth output) until `num` successful trajectories or `max_attempts`
    episodes; returns (demos, attempts, successes, seconds). Episode `i` of the run uses
    `fold_in(PRNGKey(seed), i)`, so the batch size changes no episode."""
    base = jax.random.PRNGKey(seed)
    demos, attempts, successes, t0 = [], 0, 0, time.perf_counter()
    while len(demos) < num and attempts < max_attempts:
        keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(
            jnp.arange(attempts, attempts + batch)
        )
        traj = jax.device_get(rollout(keys))
        successes += int(np.asarray(traj["success"]).any(axis=0).sum())
        demos += trajectory_demos(traj, num - len(demos))
        attempts += batch
        log(f"[distill_e2e] {attempts} episodes: {successes} succeeded, kept {len(demos)}/{num}")
    return demos, attempts, successes, time.perf_counter() - t0


def skill_samples(demos: list[dict], obs_keys: tuple[str, ...]) -> dict:
    """Every step of every demo as one skill sample set (numpy): `obs` key -> (N, ...),
    `action` (N, 7) and `demo` (N,), as `bc.stage_samples` gives a stage's skill samples."""
    if not demos:
        raise ValueError("no trajectories to distil")
    return {
        "obs": {k: np.concatenate([np.asarray(d["obs"][k]) for d in demos]) for k in obs_keys},
        "action": np.concatenate([np.asarray(d["actions"], np.float32) for d in demos]),
        "demo": np.concatenate(
            [np.full(len(d["actions"]), i, np.int32) for i, d in enumerate(demos)]
        ),  # fmt: skip
    }


def make_rollout(env, graphdef: nnx.GraphDef, net_config: nets.NetConfig, horizon: int):
    """jit of the distilled policy alone (the GMM's mode each step, OSC, no planner) from fresh
    resets: `rollout(state, keys (B, 2)) -> (success (B,) bool, steps (B,) int32 to success,
    unstable (B,) bool)`, `state` the model's `nnx.State`."""

    def episodes(state, keys):
        model = nnx.merge(graphdef, state)

        def start(key):
            s = env.reset(jax.random.split(key)[0])
            z = jnp.zeros((), bool)
            return s, z, jnp.zeros((), jnp.int32), z

        def body(carry, _):
            s, done, steps, unstable = carry
            action = nets.gmm_mode(net_config, model(s.obs))
            s2 = env.step(s, action)
            ok = s2.info["success"]
            carry = (
                s2,
                done | ok,
                jnp.where(done, steps, steps + 1),
                unstable | (s2.info["unstable"] & ~done),
            )
            return carry, None

        carry = jax.vmap(start)(keys)
        (_, done, steps, unstable), _ = batched_scan(body, carry, length=horizon)
        return done & ~unstable, steps, unstable

    return jax.jit(episodes)
