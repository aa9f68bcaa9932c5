"""Collect scripted source demonstrations into a robomimic-format HDF5 file.

  python -m rgen_jax.demos.collect --task threading --num 10 --variant D0 --out demos.hdf5

Runs the task's scripted demonstrator on a batch of environments at a time (one jitted
`vmap(scan)` per batch, cameras rendered every step), keeps the episodes that succeed (cut at
their first successful step) and writes the first `--num` of them; failures are not written.
"""

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from rgen_jax import geometry, parallel
from rgen_jax.demos import hdf5


def record_step(task, env, state, action) -> dict:
    """What a dataset stores of one step: obs, action, flat state, datagen_info (robomimic)."""
    d = state.data
    eef = geometry.pose_matrix(
        d.site_xpos[env.robot.eef_site], d.site_xmat[env.robot.eef_site].reshape(3, 3)
    )
    bodies = dict(zip(env.object_names, (int(b) for b in env.object_bodies), strict=True))
    # Stage reference objects that are no observed object (fixed pegs) are recorded too, as
    # MimicGen's get_object_poses does: generation transforms segments by their poses.
    for s in task.stages():
        bodies.setdefault(s.reference_object, task.model.body(s.reference_object).id)
    objects = {name: geometry.pose_matrix(d.xpos[b], d.xmat[b].reshape(3, 3))
               for name, b in bodies.items()}  # fmt: skip
    signals = {
        s.name: (s.termination(d) if s.termination is not None else task.success(d))
        for s in task.stages()
    }
    return {
        "obs": state.obs,
        "actions": action,
        "states": jnp.concatenate([d.qpos, d.qvel]),
        "datagen_info": {
            "eef_pose": eef,
            "object_poses": objects,
            "gripper_action": action[-1:],
            "subtask_term_signals": signals,
        },
    }


def make_episode_fn(task, env, policy=None, mesh=None):
    """jit(vmap) of one episode: per-step records of everything a dataset stores.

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

    def episode(rng):
        rng_env, rng_script = jax.random.split(rng)
        state = env.reset(rng_env)
        script = policy_init(rng_script, state)

        def body(carry, _):
            state, script = carry
            action, script = policy_step(script, state)
            record = record_step(task, env, state, action)
            state = env.step(state, action)
            return (state, script), (record, state.info["success"], state.info["unstable"])

        _, (records, success, unstable) = jax.lax.scan(
            body, (state, script), None, length=task.horizon
        )
        return records, success, unstable

    return parallel.data_parallel(jax.vmap(episode), mesh)


def collect(task, num: int, batch: int, seed: int, max_attempts: int, log=print):
    """Run batches until `num` successful episodes; returns (demos, attempts, successes,
    unstable episodes)."""
    env = task.make_env()
    episode = make_episode_fn(task, env)
    rng = jax.random.PRNGKey(seed)
    demos, attempts, n_success, n_unstable = [], 0, 0, 0
    while len(demos) < num and attempts < max_attempts:
        rng, rng_batch = jax.random.split(rng)
        t0 = time.perf_counter()
        records, success, unstable = jax.device_get(episode(jax.random.split(rng_batch, batch)))
        attempts += batch
        n_unstable += int(np.asarray(unstable).any(axis=1).sum())
        for i in range(batch):
            if not success[i].any() or unstable[i].any() or len(demos) >= num:
                continue
            end = int(np.argmax(success[i])) + 1
            demos.append(jax.tree.map(lambda x, i=i, end=end: np.asarray(x[i, :end]), records))
        n_success += int(np.asarray(success).any(axis=1).sum())
        log(
            f"batch of {batch}: {int(success.any(axis=1).sum())} succeeded "
            f"({time.perf_counter() - t0:.1f} s); kept {len(demos)}/{num}"
        )
    return demos, attempts, n_success, n_unstable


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
    demos, attempts, n_success, n_unstable = collect(task, num, batch, seed, max_attempts, log)
    wall = time.perf_counter() - t0
    if len(demos) < num:
        raise CollectionIncomplete(
            f"only {len(demos)} of {num} demos succeeded in {attempts} attempts"
        )
    m = task.model
    env_args = {
        "task": task.name,
        "variant": task.variant,
        "horizon": task.horizon,
        "cameras": list(config.cameras),
        "image_size": [config.render.height, config.render.width],
        "objects": list(task.objects),
        "stages": [
            {
                "name": s.name,
                "reference_object": s.reference_object,
                "offset": list(s.offset),
                "has_termination": s.termination is not None,
            }
            for s in task.stages()
        ],
        "sim": {
            "timestep": float(m.opt.timestep),
            "n_substeps": config.n_substeps,
            "solver_iterations": int(m.opt.iterations),
            "cone": "elliptic" if int(m.opt.cone) == 1 else "pyramidal",
            "impratio": float(m.opt.impratio),
        },
        "collection": {
            "attempts": attempts,
            "successes": n_success,
            "unstable": n_unstable,
            "seed": seed,
            "wall_s": wall,
        },
    }
    hdf5.write_demos(out, demos, env_args, overwrite=overwrite)
    return {"out": str(out), "demos": len(demos), "attempts": attempts,
            "success_rate": n_success / attempts, "wall_s": round(wall, 1)}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rgen_jax.demos.collect",
        description=__doc__,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    p.add_argument("--task", required=True)
    p.add_argument("--variant", default="D0")
    p.add_argument("--num", type=int, default=10, help="successful demos to write")
    p.add_argument("--batch", type=int, default=16, help="episodes per jitted batch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-attempts", type=int, default=1000)
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--no-cameras",
        action="store_true",
        help="store no images (generation needs none; images can be rendered from the states)",
    )
    args = p.parse_args(argv)
    # MJX physics in float32 needs full-precision matmuls (TF32 on GPUs perturbs contacts).
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        summary = collect_dataset(
            args.task, args.out, num=args.num, variant=args.variant, batch=args.batch,
            seed=args.seed, max_attempts=args.max_attempts, cameras=not args.no_cameras,
            overwrite=args.overwrite,
        )  # fmt: skip
    except (ValueError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except CollectionIncomplete as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
