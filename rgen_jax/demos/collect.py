"""Collect scripted source demonstrations into a robomimic-format HDF5 file (the library side
of `python -m rgen_jax.demos`).

Runs the task's scripted demonstrator on a batch of environments at a time (one jitted
`vmap(scan)` per batch, cameras rendered every step), keeps the episodes that succeed (cut at
their first successful step) and writes the first `num` of them; failures are not written.
"""

import dataclasses
import os
import time

import jax
import numpy as np

from rgen_jax import parallel
from rgen_jax.demos import hdf5
from rgen_jax.sim.wrappers import batched_scan


def make_episode_fn(task, env, policy=None, mesh=None):
    """jit of a batch of episodes (`batched_scan`): per-step records of everything a dataset
    stores.

    Args:
      policy: `(init(rng, state) -> carry, step(carry, state) -> (action, carry))`; by default
        the task's scripted demonstrator.
      mesh: split the batch over these devices (`parallel.make_mesh`); None: one device.

    Returns:
      `episode(keys (B, 2)) -> (records, success (B, T), unstable (B, T))`.
    """
    if policy is None:
        init_script, script_step = task.demonstrator()
        policy = (
            lambda rng, state: init_script(rng),
            lambda script, state: script_step(env, script, state),
        )
    policy_init, policy_step = policy

    def start(rng):
        rng_env, rng_script = jax.random.split(rng)
        state = env.reset(rng_env)
        return state, policy_init(rng_script, state)

    def body(carry, _):
        state, script = carry
        action, script = policy_step(script, state)
        record = hdf5.record_step(task, env, state, action)
        state = env.step(state, action)
        return (state, script), (record, state.info["success"], state.info["unstable"])

    def episodes(keys):
        _, out = batched_scan(body, jax.vmap(start)(keys), length=task.horizon)
        return out

    return parallel.data_parallel(episodes, mesh)


def collect(task, num: int, batch: int, seed: int, max_attempts: int, log=print):
    """Run batches until `num` successful episodes; returns (demos, attempts, successes,
    unstable episodes, the episode key of each demo). A demo's key given to an episode of
    `make_episode_fn` resets its scene again (and draws the scripted policy's randomness)."""
    env = task.make_env()
    episode = make_episode_fn(task, env)
    rng = jax.random.PRNGKey(seed)
    demos, keys, attempts, n_success, n_unstable = [], [], 0, 0, 0
    while len(demos) < num and attempts < max_attempts:
        rng, rng_batch = jax.random.split(rng)
        t0 = time.perf_counter()
        batch_keys = jax.random.split(rng_batch, batch)
        records, success, unstable = jax.device_get(episode(batch_keys))
        attempts += batch
        n_unstable += int(np.asarray(unstable).any(axis=1).sum())
        for i in range(batch):
            if not success[i].any() or unstable[i].any() or len(demos) >= num:
                continue
            end = int(np.argmax(success[i])) + 1
            demos.append(jax.tree.map(lambda x, i=i, end=end: np.asarray(x[i, :end]), records))
            keys.append(np.asarray(batch_keys[i]).tolist())
        n_success += int(np.asarray(success).any(axis=1).sum())
        log(
            f"batch of {batch}: {int(success.any(axis=1).sum())} succeeded "
            f"({time.perf_counter() - t0:.1f} s); kept {len(demos)}/{num}"
        )
    return demos, attempts, n_success, n_unstable, keys


class CollectionIncomplete(RuntimeError):
    """Fewer than `num` demos succeeded within `max_attempts`; nothing was written."""


def collect_dataset(task_name: str, out: str | os.PathLike, *, num: int = 10,
                    variant: str = "D0", batch: int = 16, seed: int = 0,
                    max_attempts: int = 1000, cameras: bool = True, overwrite: bool = False,
                    log=print) -> dict:  # fmt: skip
    """Collect `num` successful scripted demos of task `task_name` at `variant` into `out`
    (robomimic HDF5); returns {out, demos, attempts, success_rate, wall_s}.

    Bad input raises ValueError or FileExistsError before any work; fewer successes than `num`
    raise CollectionIncomplete. `cameras=False` stores no images (generation needs none; they
    can be rendered from the states)."""
    if num < 1 or batch < 1:
        raise ValueError("--num and --batch must be >= 1")
    if os.path.exists(out) and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    import tasks  # noqa: PLC0415 (by name: the task registry, imported where a name is resolved)

    task = tasks.make(task_name, variant)
    # Keep whole episodes: a demo is cut at its first success here, not by the env.
    config = dataclasses.replace(task.env_config, terminate_on_success=False)
    if not cameras:
        config = dataclasses.replace(config, cameras=())
    task.env_config = config
    task.demonstrator()  # fail early if the task has none
    t0 = time.perf_counter()
    demos, attempts, n_success, n_unstable, keys = collect(
        task, num, batch, seed, max_attempts, log
    )
    wall = time.perf_counter() - t0
    if len(demos) < num:
        raise CollectionIncomplete(
            f"only {len(demos)} of {num} demos succeeded in {attempts} attempts"
        )
    env_args = {
        **hdf5.scene_args(task, config),
        "collection": {
            "attempts": attempts,
            "successes": n_success,
            "unstable": n_unstable,
            "seed": seed,
            "wall_s": wall,
            # Per demo, the key its episode ran under (the scripted policy draws from it too).
            "episode_keys": keys,
        },
    }
    hdf5.write_demos(out, demos, env_args, overwrite=overwrite)
    return {"out": str(out), "demos": len(demos), "attempts": attempts,
            "success_rate": n_success / attempts, "wall_s": round(wall, 1)}  # fmt: skip
