"""Where a task scene's physics substep spends its time, component by component, on one device.

Times `jit(vmap(f))` over a batch of D2-reset states (after a few random control steps) for the
stages of one MJX substep: kinematics + inertia factorisation, forward kinematics alone (MJX's and
`rgen_jax.sim.kinematics`, which every step runs), collision (narrow phase and contact
selection), constraint assembly (`make_constraint`), the constraint solver, and the whole
`mjx.step`, plus one control step of the environment (25 substeps + controller). Each component
is compiled on its own, so the parts need not add up to the whole (XLA fuses across them).

  python bench/step_profile.py --task threading coffee --batch 4096 --out profile.jsonl
  python bench/step_profile.py --task coffee --cone pyramidal --numeric max_geom_pairs=24

One JSON line per (task, setting): {"bench": "step_profile", "ms": {"collision": ...}, ...}.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _lock import timed_section  # noqa: E402
from mujoco import mjx  # noqa: E402
from mujoco.mjx._src import collision_driver, constraint, smooth, solver  # noqa: E402
from sim_throughput import _cone_name, _emit, _scene_record, apply_numerics, parse_numerics  # noqa: E402

import tasks  # noqa: E402
from rgen_jax.sim import EnvConfig, VmapEnv  # noqa: E402
from rgen_jax.sim import kinematics as scene_kinematics  # noqa: E402


def _time(fn, arg, calls: int) -> float:
    """Mean wall time (ms) of `fn(arg)` over `calls` calls after a warm-up call."""
    jax.block_until_ready(fn(arg))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = fn(arg)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls * 1e3


def unroll_linesearch() -> None:
    """Experiment: unroll MJX's linesearch scan (`solver._while_loop_scan`) into straight-line
    code with masked updates, so XLA can fuse across its iterations (same results)."""

    def unrolled(cond_fun, body_fun, init_val, max_iter):
        val, go = init_val, cond_fun(init_val)
        for _ in range(max_iter):
            nxt = body_fun(val)
            val = jax.tree.map(lambda a, b, go=go: jnp.where(go, a, b), nxt, val)
            go = go & cond_fun(nxt)
        return val

    solver._while_loop_scan = unrolled


def profile(task_name, batch, calls, cone, iterations, solver_name, numerics, lock, out,
            ls_iterations=None, substeps=None, timestep=None):  # fmt: skip
    overrides = {k: v for k, v in (("n_substeps", substeps), ("timestep", timestep),
                                   ("ls_iterations", ls_iterations)) if v}  # fmt: skip
    cfg = EnvConfig(cone=cone, solver_iterations=iterations, cameras=(), horizon=10**9,
                    terminate_on_success=False, **overrides)  # fmt: skip
    task = tasks.make(task_name, "D2", env_config=cfg)
    apply_numerics(task, numerics)
    if solver_name is not None:
        task.model.opt.solver = {"newton": 2, "cg": 1}[solver_name]
    env = task.make_env()
    m = env.mjx_model
    venv = VmapEnv(env, batch)

    @jax.jit
    def warm(rng):
        state = venv.reset(rng)

        def body(s, key):
            return venv.step(s, jax.random.uniform(key, (batch, 7), minval=-1, maxval=1)), None

        return jax.lax.scan(body, state, jax.random.split(rng, 5))[0]

    state = warm(jax.random.PRNGKey(0))
    data = jax.jit(jax.vmap(lambda d: mjx.forward(m, d)))(state.data)
    parts = {
        "kinematics_inertia": lambda d: smooth.factor_m(
            m, smooth.crb(m, smooth.com_pos(m, smooth.kinematics(m, d)))
        ),
        # MJX's tree walk against the vectorised pass every step runs (rgen_jax.sim.kinematics).
        "kinematics_mjx": lambda d: smooth.kinematics(m, d),
        "kinematics_ours": lambda d: scene_kinematics.kinematics(m, d),
        "collision": lambda d: collision_driver.collision(m, d),
        "make_constraint": lambda d: constraint.make_constraint(m, d),
        "solver": lambda d: solver.solve(m, d),
        "mjx_step": lambda d: mjx.step(m, d),
    }
    compiled = {k: jax.jit(jax.vmap(f)).lower(data).compile() for k, f in parts.items()}
    control = jax.jit(lambda s: venv.step(s, jnp.zeros((batch, 7)))).lower(state).compile()
    with timed_section(lock):
        ms = {k: _time(f, data, calls) for k, f in compiled.items()}
        ms["control_step"] = _time(control, state, calls)
    _emit(
        {
            "bench": "step_profile",
            **_scene_record(env, task_name, numerics),
            "batch": batch,
            "solver": {1: "cg", 2: "newton"}[int(env.mj_model.opt.solver)],
            "solver_iterations": int(env.mj_model.opt.iterations),
            "ls_iterations": int(env.mj_model.opt.ls_iterations),
            "cone": _cone_name(env),
            "substeps": env.config.n_substeps,
            "timestep": float(env.mj_model.opt.timestep),
            "precision": str(jax.config.jax_default_matmul_precision),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "unrolled_linesearch": solver._while_loop_scan.__name__ == "unrolled",
            "ncon": int(data._impl.contact.dist.shape[-1]),
            "nefc": int(data._impl.efc_J.shape[-2]),
            "ms": {k: round(v, 3) for k, v in ms.items()},
            "substep_share": {
                k: round(v / ms["mjx_step"], 3)
                for k, v in ms.items()
                if k not in ("mjx_step", "control_step")
            },  # fmt: skip
            "control_steps_per_s": batch / ms["control_step"] * 1e3,
        },
        out,
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", nargs="+", default=["threading", "coffee"],
                   choices=sorted(tasks.REGISTRY))  # fmt: skip
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--calls", type=int, default=5)
    p.add_argument("--cone", choices=["elliptic", "pyramidal"])
    p.add_argument("--iterations", type=int, help="solver iterations (default: the MJCF's)")
    p.add_argument("--solver", choices=["newton", "cg"], help="default: the MJCF's (Newton)")
    p.add_argument("--ls-iterations", type=int, help="linesearch iterations (default: the MJCF's)")
    p.add_argument("--substeps", type=int, help="physics substeps per control step (default 25)")
    p.add_argument("--timestep", type=float, help="physics timestep, s (default 0.002)")
    p.add_argument("--precision", default="highest", choices=["highest", "high", "default"],
                   help="jax_default_matmul_precision")  # fmt: skip
    p.add_argument("--numeric", action="append", default=[], metavar="KEY=VALUE",
                   help="add/override an MJX numeric, e.g. max_contact_points=24")  # fmt: skip
    p.add_argument("--unroll-ls", action="store_true",
                   help="experiment: unroll MJX's linesearch loop (unroll_linesearch)")  # fmt: skip
    p.add_argument("--lock", help="flock this file around the timed calls (parallel jobs)")
    p.add_argument("--out", help="append JSON lines to this file")
    args = p.parse_args(argv)
    numerics = parse_numerics(p, args.numeric)
    if args.batch < 1 or args.calls < 1:
        p.error("--batch and --calls must be >= 1")
    if args.ls_iterations is not None and args.ls_iterations < 1:
        p.error("--ls-iterations must be >= 1")
    jax.config.update("jax_default_matmul_precision", args.precision)
    if args.unroll_ls:
        unroll_linesearch()
    for name in args.task:
        profile(name, args.batch, args.calls, args.cone, args.iterations, args.solver, numerics,
                args.lock, args.out, args.ls_iterations, args.substeps, args.timestep)  # fmt: skip


if __name__ == "__main__":
    main()
