"""Control steps/s of a scene, with and without two 84x84 cameras, on one accelerator.

The box scene by default; `--task NAME` steps a task scene at its D2 reset instead, and
`--numeric KEY=VALUE` adds or overrides an MJX collision numeric of the scene (`max_geom_pairs`,
`max_contact_points`) to measure its effect.

Prints one JSON line per measurement (and appends it to --out when given):
  {"bench": "sim", "batch": 4096, "substeps": 25, "timestep": 0.002, "render": false,
   "steps_per_s": ..., "compile_s": ..., "call_mem_gb": ..., "device": "NVIDIA H100 ..."}
call_mem_gb is what one jitted call needs on the device (XLA's memory analysis: arguments,
outputs, temporaries); process_peak_mem_gb is the allocator's peak so far in this process.
plus "render" lines (environment-frames/s of the renderer alone) and, with --validate,
"fidelity" lines comparing a cheaper physics setting with the robosuite default.

Example:
  python bench/sim_throughput.py --batch 1024 4096 16384 --render both --out docs/bench.jsonl
"""

import argparse
import datetime
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _lock import timed_section  # noqa: E402

import tasks  # noqa: E402
from rgen_jax import geometry  # noqa: E402
from rgen_jax.sim import EnvConfig, VmapEnv  # noqa: E402
from rgen_jax.sim import controller as ctl
from rgen_jax.sim import scene as scene_lib
from rgen_jax.sim.env import Env  # noqa: E402
from tasks.common import BOX_SCENE  # noqa: E402

_CAMERAS = ("agentview", "robot0_eye_in_hand")


def _device_name() -> str:
    d = jax.devices()[0]
    return getattr(d, "device_kind", d.platform)


def _peak_gb() -> float | None:
    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**30


def _compiled_gb(compiled) -> float | None:
    """Device memory one call of a compiled function needs: arguments + outputs + temporaries."""
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
        return (total - m.alias_size_in_bytes) / 2**30
    except (AttributeError, NotImplementedError):
        return None


def _cone_name(env: Env) -> str:
    return "elliptic" if env.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else "pyramidal"


TAG = {"tag": ""}  # main's --tag, stored with every row


def _emit(record: dict, out: str | None) -> None:
    record = {**record, **TAG, "device": _device_name(), "date": datetime.date.today().isoformat()}
    line = json.dumps(record)
    print(line, flush=True)
    if out:
        with open(out, "a") as f:
            f.write(line + "\n")


def with_numerics(path, numerics: dict) -> mujoco.MjModel:
    """The MJCF at `path` compiled with its `<numeric>`s added to or overridden by `numerics`."""
    spec = mujoco.MjSpec.from_file(str(path))
    for key, value in numerics.items():
        found = [n for n in spec.numerics if n.name == key]
        n = found[0] if found else spec.add_numeric()
        n.name, n.data = key, [float(value)]
    return spec.compile()


def parse_numerics(parser: argparse.ArgumentParser, items: list[str]) -> dict[str, float]:
    """`--numeric KEY=NUMBER` items as a dict; a malformed item is a parser error."""
    numerics = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            numerics[key] = float(value)
        except ValueError:
            parser.error(f"--numeric takes KEY=NUMBER, got {item!r}")
        if not key:
            parser.error(f"--numeric takes KEY=NUMBER, got {item!r}")
    return numerics


def _make_env(substeps, timestep, iterations, render, cone=None, task=None, numerics=None,
              scene=None, ls_iterations=None) -> Env:  # fmt: skip
    cfg = EnvConfig(
        n_substeps=substeps,
        timestep=timestep,
        solver_iterations=iterations,
        ls_iterations=ls_iterations,
        cone=cone,
        cameras=_CAMERAS if render else (),
        horizon=10**9,
        terminate_on_success=False,
    )
    if task is None:
        model = with_numerics(BOX_SCENE, numerics or {})
        return Env(model, cfg, objects=("box",))
    t = tasks.make(task, "D2", env_config=cfg, scene=scene)
    apply_numerics(t, numerics)
    return t.make_env()


def apply_numerics(task, numerics: dict) -> None:
    """Recompile `task.model` with `numerics` added or overridden, its pairs mixed and its
    cameras posed as the task loads its scene; nothing to do without numerics."""
    if numerics:
        task.model = with_numerics(task.scene, numerics)
        scene_lib.mix_pairs(task.model, task.contact_deviations)
        if task.full_table_agentview:
            scene_lib.swap_camera_poses(task.model, "agentview", "agentview_full")


def _scene_record(env: Env, task, numerics, scene=None) -> dict:
    m = env.mj_model
    return {
        "scene": task or "box",
        "scene_file": scene,
        "numerics": {m.numeric(i).name: float(m.numeric_data[i]) for i in range(m.nnumeric)},
        "npair": int(m.npair),
        "override": dict(numerics or {}),
    }


def bench_sim(
    batch,
    substeps,
    timestep,
    iterations,
    render,
    unroll,
    calls,
    out,
    cone=None,
    task=None,
    numerics=None,
    lock=None,
    scene=None,
    ls_iterations=None,
):
    env = _make_env(substeps, timestep, iterations, render, cone, task, numerics, scene,
                    ls_iterations)  # fmt: skip
    venv = VmapEnv(env, batch)

    def rollout(state, rng):
        def body(s, key):
            a = jax.random.uniform(key, (batch, 7), minval=-1.0, maxval=1.0)
            return venv.step(s, a), None

        state, _ = jax.lax.scan(body, state, jax.random.split(rng, unroll))
        return state

    state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    fn = jax.jit(rollout, donate_argnums=0).lower(state, jax.random.PRNGKey(1)).compile()
    compile_s = time.perf_counter() - t0
    with timed_section(lock):
        state = fn(state, jax.random.PRNGKey(1))  # warm-up
        jax.block_until_ready(state)
        t0 = time.perf_counter()
        for i in range(calls):
            state = fn(state, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(state)
        wall = time.perf_counter() - t0
    unstable = int(np.asarray(state.info["unstable"]).sum())
    _emit(
        {
            "bench": "sim",
            **_scene_record(env, task, numerics, scene),
            "ncon": int(state.data._impl.contact.geom.shape[1]),
            "nefc": int(state.data._impl.efc_J.shape[1]),
            "batch": batch,
            "substeps": substeps,
            "timestep": env.mj_model.opt.timestep,
            "solver_iterations": int(env.mj_model.opt.iterations),
            "ls_iterations": int(env.mj_model.opt.ls_iterations),
            "cone": _cone_name(env),
            "render": render,
            "steps_per_s": batch * unroll * calls / wall,
            "compile_s": compile_s,
            "call_mem_gb": _compiled_gb(fn),
            "process_peak_mem_gb": _peak_gb(),
            "unstable_envs": unstable,
        },
        out,
    )


def bench_render(batch, calls, out):
    env = _make_env(25, 0.002, None, render=True)
    state = jax.jit(VmapEnv(env, batch).reset)(jax.random.PRNGKey(0))
    render = jax.jit(jax.vmap(env.renderer.render))
    t0 = time.perf_counter()
    fn = render.lower(state.data).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(fn(state.data))
    t0 = time.perf_counter()
    for _ in range(calls):
        images = fn(state.data)
    jax.block_until_ready(images)
    wall = time.perf_counter() - t0
    _emit(
        {
            "bench": "render",
            "batch": batch,
            "cameras": len(_CAMERAS),
            "size": 84,
            "env_frames_per_s": batch * len(_CAMERAS) * calls / wall,
            "compile_s": compile_s,
            "call_mem_gb": _compiled_gb(fn),
            "process_peak_mem_gb": _peak_gb(),
        },
        out,
    )


def validate(batch, substeps, timestep, iterations, out, cone=None):
    """Tracking and resting-contact fidelity of a setting, same targets as the default setting."""
    env = _make_env(substeps, timestep, iterations, False, cone)
    cfg = env.config.controller
    idx = env.robot

    @jax.jit
    @jax.vmap
    def track(rng):
        rng_reset, rng_pos, rng_rot = jax.random.split(rng, 3)
        state = env.reset(rng_reset)
        d = state.data
        pos0 = d.site_xpos[idx.eef_site]
        rot0 = d.site_xmat[idx.eef_site].reshape(3, 3)
        target_pos = pos0 + jax.random.uniform(rng_pos, (3,), minval=-0.03, maxval=0.03)
        drot = jax.random.uniform(rng_rot, (3,), minval=-0.1, maxval=0.1)
        target_rot = geometry.axis_angle_to_mat(drot) @ rot0
        box_z0 = state.info["object_pos"][0, 2]

        def body(s, _):
            pos = s.data.site_xpos[idx.eef_site]
            rot = s.data.site_xmat[idx.eef_site].reshape(3, 3)
            arm = ctl.target_pose_to_action(cfg, pos, rot, target_pos, target_rot)
            s = env.step(s, jnp.concatenate([arm, jnp.array([-1.0])]))
            return s, None

        s, _ = jax.lax.scan(body, state, None, length=15)
        pos = s.data.site_xpos[idx.eef_site]
        rot = s.data.site_xmat[idx.eef_site].reshape(3, 3)
        return (
            jnp.linalg.norm(pos - target_pos),
            geometry.rotation_angle(rot, target_rot),
            jnp.abs(s.info["object_pos"][0, 2] - box_z0),
            s.info["unstable"],
        )

    pos_err, rot_err, box_dz, unstable = jax.device_get(
        track(jax.random.split(jax.random.PRNGKey(0), batch))
    )
    _emit(
        {
            "bench": "fidelity",
            "batch": batch,
            "substeps": substeps,
            "timestep": env.mj_model.opt.timestep,
            "solver_iterations": int(env.mj_model.opt.iterations),
            "cone": _cone_name(env),
            "pos_err_mm_mean": float(np.mean(pos_err) * 1e3),
            "pos_err_mm_p95": float(np.percentile(pos_err, 95) * 1e3),
            "rot_err_deg_mean": float(np.rad2deg(np.mean(rot_err))),
            "rot_err_deg_p95": float(np.rad2deg(np.percentile(rot_err, 95))),
            "box_dz_mm_max": float(np.max(box_dz) * 1e3),
            "unstable": int(np.sum(unstable)),
        },
        out,
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--render", choices=["off", "on", "both"], default="both")
    p.add_argument("--substeps", type=int, default=25)
    p.add_argument("--timestep", type=float, default=0.002)
    p.add_argument("--cone", choices=["elliptic", "pyramidal"], default=None)
    p.add_argument("--iterations", type=int, default=None, help="solver iterations (MJCF: 4)")
    p.add_argument("--ls-iterations", type=int, default=None, help="linesearch iterations")
    p.add_argument("--unroll", type=int, default=20, help="control steps per jitted call")
    p.add_argument("--calls", type=int, default=3)
    p.add_argument("--render-only", action="store_true", help="time the renderer alone")
    p.add_argument("--validate", action="store_true", help="tracking/contact fidelity only")
    p.add_argument("--task", choices=sorted(tasks.REGISTRY), help="a task scene (D2 resets)")
    p.add_argument(
        "--numeric",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="add/override an MJX numeric of the scene, e.g. max_geom_pairs=32 (repeatable)",
    )
    p.add_argument("--scene", help="with --task: an MJCF to load instead of the task's own")
    p.add_argument("--tag", default="", help="label stored with each row")
    p.add_argument("--lock", help="flock this file around the timed calls (parallel jobs)")
    p.add_argument("--out", default=None, help="append JSON lines to this file")
    args = p.parse_args(argv)
    if args.scene and not args.task:
        p.error("--scene needs --task")
    TAG["tag"] = args.tag
    numerics = parse_numerics(p, args.numeric)
    if args.substeps < 1 or args.timestep <= 0 or min(args.batch) < 1:
        p.error("substeps, timestep and batch must be positive")
    jax.config.update("jax_default_matmul_precision", "highest")
    for batch in args.batch:
        if args.validate:
            validate(batch, args.substeps, args.timestep, args.iterations, args.out, args.cone)
            continue
        if args.render_only:
            bench_render(batch, args.calls, args.out)
            continue
        modes = {"off": [False], "on": [True], "both": [False, True]}[args.render]
        for render in modes:
            try:
                bench_sim(
                    batch,
                    args.substeps,
                    args.timestep,
                    args.iterations,
                    render,
                    args.unroll,
                    args.calls,
                    args.out,
                    args.cone,
                    args.task,
                    numerics,
                    args.lock,
                    args.scene,
                    args.ls_iterations,
                )
            except Exception as err:  # report OOM and carry on with the next size
                _emit(
                    {
                        "bench": "sim",
                        "batch": batch,
                        "render": render,
                        "error": f"{type(err).__name__}: {str(err)[:300]}",
                    },
                    args.out,
                )


if __name__ == "__main__":
    main()
