"""Residual RL training-loop throughput on a task scene: environment steps/s, compile time and
peak memory per (environments, batch size, updates per step), one JSON line each.

The skill environment is the task's own (physics, cameras for `--obs image`, the last stage's
success as the reward) with start states from fresh resets and an untrained skill model as the
base policy: what the rate depends on (physics step, networks, updates) is the fine-tuning
run's, the learning is not measured here.

  python bench/rl_throughput.py --task threading --envs 1024 4096 --updates 2 8 --batch 256 1024
"""

import argparse
import dataclasses
import itertools
import json
import sys
import time

import jax
from flax import nnx

import tasks
from rgen_jax import pipeline
from rgen_jax.policy import networks as nets
from rgen_jax.rl import drq, loop
from rgen_jax.sim import env as env_lib


def skill_env(task, env, ncfg, pool: int, budget: int) -> loop.ResidualEnv:
    starts = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), pool))
    obs0 = jax.tree.map(lambda x: x[0], starts.obs)
    size = int(nets.lowdim_vector(obs0, ncfg.lowdim).shape[0])
    gd, state = nnx.split(nets.HSPNet(nets.SKILL, ncfg, size, nnx.Rngs(0)))
    keys = ncfg.cameras + ncfg.lowdim

    def reset(rng):
        return jax.tree.map(lambda x: x[jax.random.randint(rng, (), 0, pool)], starts)

    def step(s, action):
        s = env.step(s, action, env_lib.OSC)
        return s, task.success(s.data), s.info["unstable"]

    return loop.ResidualEnv(
        reset=reset,
        observe=lambda s: {k: s.obs[k] for k in keys},
        step=step,
        base_action=lambda obs: nets.gmm_mode(ncfg, nnx.merge(gd, state)(obs)),
        budget=budget,
    ), size


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default="threading")
    p.add_argument("--obs", default="state", choices=("state", "image"))
    p.add_argument("--envs", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--batch", type=int, nargs="+", default=[256, 1024])
    p.add_argument("--updates", type=int, nargs="+", default=[2, 8])
    p.add_argument("--hidden", type=int, default=1024)
    p.add_argument("--chunk", type=int, default=20, help="iterations per jitted call")
    p.add_argument("--chunks", type=int, default=4, help="timed calls after the first")
    p.add_argument("--capacity", type=int, default=200, help="replay slots per environment")
    p.add_argument("--out", help="append the JSON lines to this file too")
    p.add_argument("--lock", help="ignored (the GPU queue of earlier scripts passed it)")
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")
    task = tasks.make(args.task, "D2")
    cams = task.cameras if args.obs == "image" else ()
    task.env_config = dataclasses.replace(task.env_config, cameras=cams, terminate_on_success=False)
    env = task.make_env()
    cfg = pipeline.PipelineConfig(task=args.task, obs=args.obs)
    ncfg = pipeline.net_config(cfg, task)
    rl_env, size = skill_env(task, env, ncfg, pool=1024, budget=200)
    device = jax.devices()[0].device_kind
    for n_env, batch, upd in itertools.product(args.envs, args.batch, args.updates):
        agent_cfg = drq.DrQConfig(cameras=ncfg.cameras, lowdim=ncfg.lowdim, hidden=args.hidden,
                                  augment_pad=4 if cams else 0)  # fmt: skip
        lc = loop.LoopConfig(num_envs=n_env, batch_size=batch, updates_per_step=upd,
                             capacity=args.capacity, seed_frames=0, chunk=args.chunk)  # fmt: skip
        agent, st = drq.make(agent_cfg, size, jax.random.PRNGKey(0))
        trainer = loop.Trainer(rl_env, agent, lc)
        try:
            t0 = time.perf_counter()
            ls = trainer.init(jax.random.PRNGKey(1), st)
            ls, m = trainer.run_chunk(ls)
            jax.block_until_ready(m)
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(args.chunks):
                ls, m = trainer.run_chunk(ls)
            jax.block_until_ready(m)
            wall = time.perf_counter() - t0
        except Exception as err:  # noqa: BLE001 (an out-of-memory configuration is a result)
            row = {"envs": n_env, "batch": batch, "updates": upd, "error": str(err)[:300]}
            print(json.dumps(row), flush=True)
            continue
        steps = args.chunks * args.chunk * n_env
        mem = jax.devices()[0].memory_stats() or {}
        row = {
            "bench": "rl_throughput", "card": device, "date": time.strftime("%Y-%m-%d"),
            "task": args.task, "obs": args.obs, "envs": n_env, "batch": batch, "updates": upd,
            "hidden": args.hidden, "compile_s": round(compile_s, 1),
            "env_steps_per_s": round(steps / wall), "updates_per_s": round(
                args.chunks * args.chunk * upd / wall, 1),
            "projected_2M_s": round(2e6 / (steps / wall)),
            "peak_gb": round(mem.get("peak_bytes_in_use", 0) / 1e9, 2),
            "unstable_frac": round(float(m["failures"]) / max(float(m["episodes"]), 1.0), 3),
        }  # fmt: skip
        line = json.dumps(row)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
        del ls
    return 0


if __name__ == "__main__":
    sys.exit(main())
