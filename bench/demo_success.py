"""Success rate of a task's scripted demonstrator over many batched episodes.

  python bench/demo_success.py --task threading --variant D0 D2 --episodes 512 --out r.jsonl

Runs `--episodes` episodes of the demonstrator as one jitted `batched_scan` (no cameras), and
reports per variant: task success, each stage's termination signal, the phase each failed
episode ended in (the failure modes), unstable episodes, wall time and compile time. Physics
settings can be overridden to measure their effect on the rates.
"""

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from _lock import timed_section
from sim_throughput import apply_numerics, parse_numerics

import tasks
from rgen_jax.sim.wrappers import batched_scan


def make_eval(task, env):
    init_script, script_step = task.demonstrator()
    stages = task.stages()

    def start(rng):
        rng_env, rng_script = jax.random.split(rng)
        hit = {
            "success": jnp.zeros((), bool),
            "stages": jnp.zeros((len(stages),), bool),
            "unstable": jnp.zeros((), bool),
        }
        return env.reset(rng_env), init_script(rng_script), hit

    def body(carry, _):
        state, script, hit = carry
        action, script = script_step(env, script, state)
        state = env.step(state, action)
        d = state.data
        signals = jnp.stack(
            [s.termination(d) if s.termination is not None else task.success(d) for s in stages]
        )
        hit = {
            "success": hit["success"] | state.info["success"],
            "stages": hit["stages"] | signals,
            "unstable": hit["unstable"] | state.info["unstable"],
        }
        return (state, script, hit), None

    def episodes(keys):
        (_, script, hit), _ = batched_scan(body, jax.vmap(start)(keys), length=task.horizon)
        return hit, script.phase

    return jax.jit(episodes)


def run(task_name, variant, episodes, seed, env_overrides, scene=None, lock=None, numerics=None):
    task = tasks.make(task_name, variant, scene=scene)
    apply_numerics(task, numerics)
    config = dataclasses.replace(
        task.env_config, cameras=(), terminate_on_success=False, **env_overrides
    )
    task.env_config = config
    env = task.make_env()
    fn = make_eval(task, env)
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    t0 = time.perf_counter()
    compiled = fn.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    print(f"{task_name} {variant}: compiled in {compile_s:.1f} s; rolling out", flush=True)
    with timed_section(lock):
        t0 = time.perf_counter()
        hit, phase = jax.device_get(compiled(keys))
        wall = time.perf_counter() - t0
    success = np.asarray(hit["success"])
    failed_phase = np.asarray(phase)[~success]
    m = task.model
    return {
        "bench": "demo",
        "task": task_name,
        "variant": variant,
        "episodes": episodes,
        "seed": seed,
        "scene": str(task.scene.name),
        "numerics": {m.numeric(i).name: float(m.numeric_data[i]) for i in range(m.nnumeric)},
        "success_rate": float(success.mean()),
        "stage_rates": {
            s.name: float(np.asarray(hit["stages"])[:, i].mean())
            for i, s in enumerate(task.stages())
        },
        "unstable_rate": float(np.asarray(hit["unstable"]).mean()),
        "failed_final_phase": {
            str(int(k)): int(v)
            for k, v in zip(*np.unique(failed_phase, return_counts=True), strict=True)
        },
        "sim": {
            "timestep": config.timestep or float(m.opt.timestep),
            "n_substeps": config.n_substeps,
            "solver_iterations": config.solver_iterations or int(m.opt.iterations),
            "ls_iterations": config.ls_iterations or int(m.opt.ls_iterations),
            "cone": config.cone or ("elliptic" if int(m.opt.cone) == 1 else "pyramidal"),
        },
        "wall_s": round(wall, 2),
        "control_steps_per_s": round(episodes * task.horizon / wall, 1),
        "compile_s": round(compile_s, 1),
        "device": jax.devices()[0].device_kind,
        "date": time.strftime("%Y-%m-%d"),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", required=True, choices=sorted(tasks.REGISTRY))
    p.add_argument("--variant", nargs="+", default=["D0", "D2"])
    p.add_argument("--episodes", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--substeps", type=int, help="override EnvConfig.n_substeps")
    p.add_argument("--timestep", type=float, help="override EnvConfig.timestep (s)")
    p.add_argument("--iterations", type=int, help="override the solver iterations")
    p.add_argument("--cone", choices=["elliptic", "pyramidal"], help="override the friction cone")
    p.add_argument("--ls-iterations", type=int, help="override the linesearch iterations")
    p.add_argument("--scene", help="MJCF to load instead of the task's (a contact-parameter sweep)")
    p.add_argument(
        "--numeric",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="add/override an MJX numeric of the scene, e.g. max_contact_points=24",
    )
    p.add_argument("--tag", default="", help="label stored with each row")
    p.add_argument("--lock", help="flock this file around the timed rollout (parallel jobs)")
    p.add_argument("--out", help="append one JSON line per variant")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    numerics = parse_numerics(p, args.numeric)
    overrides = {}
    if args.substeps:
        overrides["n_substeps"] = args.substeps
    if args.timestep:
        overrides["timestep"] = args.timestep
    if args.iterations:
        overrides["solver_iterations"] = args.iterations
    if args.cone:
        overrides["cone"] = args.cone
    if args.ls_iterations:
        overrides["ls_iterations"] = args.ls_iterations
    # MJX physics in float32 needs full-precision matmuls (TF32 on GPUs perturbs contacts).
    jax.config.update("jax_default_matmul_precision", "highest")
    for variant in args.variant:
        row = run(args.task, variant, args.episodes, args.seed, overrides, args.scene, args.lock,
                  numerics)  # fmt: skip
        row["tag"] = args.tag
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
