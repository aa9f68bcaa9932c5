"""Trace, lower and compile time of the programs every run compiles first, one JSON line each.

  python bench/compile_time.py --programs plan gen_skill env_step --task threading --batch 2

  plan:      one connect plan (IK, retreat, RRT-connect, shortcuts), vmapped over --batch
             targets in the task's scene (the planner that skill-mode generation and the HSP
             embed);
  gen_skill: one batch of skill-mode generation attempts (scripted source demos collected
             first, outside the timing: --sources of them);
  env_step:  a scan of 10 control steps of --batch environments, zero actions.
Each program is traced, lowered and compiled once, then run three times (run_s: the fastest;
it includes no compilation). On a CPU set XLA_FLAGS=--xla_cpu_use_fusion_emitters=false.
The persistent compilation cache is not used, so every compile is cold.
"""

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import tasks
from rgen_jax import geometry
from rgen_jax.datagen import run as datagen_run
from rgen_jax.datagen import skill
from rgen_jax.demos import collect
from rgen_jax.demos import source as src_lib
from rgen_jax.planning import planner as planner_lib
from rgen_jax.sim import EnvConfig

PROGRAMS = ("plan", "gen_skill", "env_step")


def _plan_program(task, batch):
    planner = planner_lib.Planner(task.model)
    env = task.make_env()
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    qpos = jax.vmap(lambda k: env.reset(k).data.qpos)(keys)
    # Targets in the 10 cm cube from (0.45, 0, 1.05) m (world frame), pointing down.
    pos = jnp.asarray([0.45, 0.0, 1.05]) + jax.random.uniform(keys[0], (batch, 3), maxval=0.1)
    down = jnp.asarray(np.diag([1.0, -1.0, -1.0]), jnp.float32)
    targets = jax.vmap(lambda p: geometry.pose_matrix(p, down))(pos)
    return jax.jit(jax.vmap(planner.plan)), (keys, qpos, targets)


def _gen_program(task, batch, n_sources):
    demos = collect.collect(task, n_sources, n_sources, seed=0, max_attempts=4 * n_sources,
                            log=lambda s: None)[0]  # fmt: skip
    if len(demos) < n_sources:
        raise SystemExit(f"error: only {len(demos)} of {n_sources} source demos succeeded")
    sources = src_lib.task_sources(task, demos, 0, skill_only=True)
    fn = datagen_run.make_batch_fn(task, sources, "skill", skill.SkillGenConfig())
    return fn, (jax.random.split(jax.random.PRNGKey(1), batch),)


def _env_program(task, batch):
    env = task.make_env()

    def roll(keys):
        state = jax.vmap(env.reset)(keys)
        step = jax.vmap(env.step)

        def body(s, _):
            s = step(s, jnp.zeros((batch, 7)))
            return s, s.data.qpos

        return jax.lax.scan(body, state, None, length=10)[1]

    return jax.jit(roll), (jax.random.split(jax.random.PRNGKey(0), batch),)


def measure(name, fn, args):
    t0 = time.perf_counter()
    traced = fn.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    runs = []
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t)
    return {
        "program": name,
        "trace_s": round(t1 - t0, 2),
        "lower_s": round(t2 - t1, 2),
        "compile_s": round(t3 - t2, 2),
        "run_s": round(min(runs), 3),
        "hlo_mb": round(len(lowered.as_text()) / 1e6, 2),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--programs", nargs="+", default=list(PROGRAMS), choices=PROGRAMS)
    p.add_argument("--task", default="threading", choices=sorted(tasks.REGISTRY))
    p.add_argument("--variant", default="D0")
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--sources", type=int, default=2, help="source demos for gen_skill")
    p.add_argument("--out", help="append the JSON lines here too")
    args = p.parse_args(argv)
    if args.batch < 1 or args.sources < 1:
        p.error("--batch and --sources must be >= 1")
    cfg = EnvConfig(cameras=(), terminate_on_success=False)
    task = tasks.make(args.task, args.variant, env_config=cfg)
    build = {
        "plan": lambda: _plan_program(task, args.batch),
        "gen_skill": lambda: _gen_program(task, args.batch, args.sources),
        "env_step": lambda: _env_program(task, args.batch),
    }
    for name in args.programs:
        row = measure(name, *build[name]())
        row.update(task=args.task, variant=args.variant, batch=args.batch,
                   device=jax.devices()[0].device_kind, date=time.strftime("%Y-%m-%d"))  # fmt: skip
        line = json.dumps(row)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
