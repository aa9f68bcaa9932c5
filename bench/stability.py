"""Blow-up rate of the box scene under uniform random actions (one JSON line per setting).

Reports the fraction of environments flagged unstable within --steps control steps, whether by
NaN or by speed, and which degrees of freedom carried the largest speed when it happened.
"""

import argparse
import datetime
import json
import os
import sys
from collections import Counter

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from rgen_jax.sim import EnvConfig, VmapEnv  # noqa: E402
from rgen_jax.sim.env import Env  # noqa: E402
from tasks.common import box_scene  # noqa: E402


def run(batch, steps, substeps, timestep, iterations, out, cone=None):
    model = box_scene()
    cfg = EnvConfig(
        n_substeps=substeps,
        timestep=timestep,
        solver_iterations=iterations,
        cone=cone,
        cameras=(),
        horizon=10**9,
    )
    env = Env(model, cfg, objects=("box",))
    venv = VmapEnv(env, batch)

    @jax.jit
    def roll(state, rng):
        def body(s, key):
            a = jax.random.uniform(key, (batch, 7), minval=-1.0, maxval=1.0)
            s = venv.step(s, a)
            qv = jnp.abs(s.data.qvel)
            nan = ~jnp.all(jnp.isfinite(s.data.qpos), axis=1) | ~jnp.all(jnp.isfinite(qv), axis=1)
            return s, (s.info["unstable"], nan, jnp.argmax(jnp.nan_to_num(qv), axis=1))

        return jax.lax.scan(body, state, jax.random.split(rng, steps))

    state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    _, (unstable, nan, dof) = jax.device_get(roll(state, jax.random.PRNGKey(1)))
    bad = unstable.any(0)
    first = np.argmax(unstable, axis=0)
    envs = np.nonzero(bad)[0]
    dof_names = []
    for e in envs:
        j = model.dof_jntid[dof[first[e], e]]
        dof_names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j))
    rec = {
        "bench": "stability",
        "batch": batch,
        "steps": steps,
        "substeps": substeps,
        "timestep": env.mj_model.opt.timestep,
        "solver_iterations": int(env.mj_model.opt.iterations),
        "cone": "elliptic"
        if env.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
        else "pyramidal",
        "unstable_frac": float(bad.mean()),
        "nan_envs": int(nan.any(0).sum()),
        "fastest_joint_at_blowup": dict(Counter(dof_names)),
        "first_step_median": float(np.median(first[envs])) if len(envs) else None,
        "device": getattr(jax.devices()[0], "device_kind", "cpu"),
        "date": datetime.date.today().isoformat(),
    }
    line = json.dumps(rec)
    print(line, flush=True)
    if out:
        with open(out, "a") as f:
            f.write(line + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--substeps", type=int, default=25)
    p.add_argument("--timestep", type=float, default=0.002)
    p.add_argument("--cone", choices=["elliptic", "pyramidal"], default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")
    run(args.batch, args.steps, args.substeps, args.timestep, args.iterations, args.out, args.cone)


if __name__ == "__main__":
    main()
