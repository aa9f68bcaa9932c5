"""Motion-planning throughput: batched IK + RRT-connect to each new scene's first initiation pose.

  python bench/plan_throughput.py --task threading --source S.hdf5 --variant D2 --batch 1024 \\
      --out r.jsonl

For `--batch` fresh resets of the task, one jitted `vmap` of `SkillGen.plan_stage` for stage 0
(select a source skill segment, transform it to the object, IK, RRT-connect with shortcutting,
per-step joint targets) from the initial configuration. Reports plans/s after a warm-up
call, compile time, and the IK / RRT / overall planning success rates.
"""

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from _lock import timed_section

import tasks
from rgen_jax.datagen import skill
from rgen_jax.demos import hdf5
from rgen_jax.demos import source as src_lib


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", required=True, choices=sorted(tasks.REGISTRY))
    p.add_argument("--source", required=True)
    p.add_argument("--variant", default="D2")
    p.add_argument("--batch", type=int, nargs="+", default=[1024])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", help="append one JSON line per batch size")
    p.add_argument(
        "--lock", help="flock this file around the warm-up and timed calls (parallel jobs)"
    )
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")
    task = tasks.make(args.task, args.variant)
    task.env_config = dataclasses.replace(task.env_config, cameras=())
    env = task.make_env()
    demos, _ = hdf5.read_demos(args.source)
    sources = src_lib.task_sources(task, demos, args.seed, skill_only=True)
    gen = skill.SkillGen(task, env, sources)

    def one(key):
        k_env, k_plan = jax.random.split(key)
        state = env.reset(k_env)
        _, _, _, _, plan_ok, diag = gen.plan_stage(k_plan, state, jnp.asarray(0), jnp.asarray(-1.0))
        return plan_ok, diag

    fn = jax.jit(jax.vmap(one))
    for batch in args.batch:
        keys = jax.random.split(jax.random.PRNGKey(args.seed), batch)
        t0 = time.perf_counter()
        compiled = fn.lower(keys).compile()
        compile_s = time.perf_counter() - t0
        walls, outs = [], []
        with timed_section(args.lock):
            jax.block_until_ready(compiled(keys))
            for r in range(args.repeats):
                keys = jax.random.split(jax.random.PRNGKey(args.seed + 1 + r), batch)
                t0 = time.perf_counter()
                outs.append(jax.device_get(compiled(keys)))
                walls.append(time.perf_counter() - t0)
        ok = np.concatenate([o[0] for o in outs])
        diag = {k: np.concatenate([o[1][k] for o in outs]) for k in outs[0][1]}
        # Reset (and forward kinematics) is part of each call but tiny next to the planning.
        row = {
            "bench": "plan",
            "task": args.task,
            "variant": args.variant,
            "batch": batch,
            "plans_per_s": round(batch / float(np.median(walls)), 1),
            "wall_s_median": round(float(np.median(walls)), 3),
            "compile_s": round(compile_s, 1),
            "plan_success": float(ok.mean()),
            "ik_success": float(diag["ik_ok"].mean()),
            "rrt_success": float(diag["rrt_ok"].mean()),
            "start_free": float(diag["start_free"].mean()),
            "goal_free": float(diag["goal_free"].mean()),
            "steps_needed_p95": float(np.percentile(diag["steps_needed"], 95)),
            "plans": int(ok.size),
            "device": jax.devices()[0].device_kind,
            "date": time.strftime("%Y-%m-%d"),
        }
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
