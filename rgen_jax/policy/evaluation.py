"""Batched evaluation of HSP variants: rollouts -> metrics -> markdown / CSV / JSON tables.

Every (variant, seed, episode) is one environment of a pooled batch: the variants share each
jitted batch of `batch` environments (`HSP.rollout` with a per-environment `Mode`), which on a
GPU costs about what one variant alone does, since a batched MJX step is latency-bound. Episode
`i` of a seed starts from the same reset under every variant. Per variant: success rate (mean
over seeds, and a Wilson 95 % interval on all episodes pooled), per-stage success (the share of
episodes in which each stage terminated), the pose target error where each stage's skill began
(against the privileged teacher's pose), mean control steps of successful episodes, planner
calls / failures / replans per episode, unstable episodes (counted as failures and reported),
and episodes per second.
"""

import csv
import json
import math
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from rgen_jax import parallel
from rgen_jax.policy import hsp as hsp_lib


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def make_rollout(
    policy: hsp_lib.HSP,
    horizon: int,
    trace: int = 0,
    mesh=None,
    progress_every: int = 0,
    record: int = 0,
):
    """jit of `policy.rollout` for a fixed horizon, video trace count and record slots, its
    batch split over `mesh` (`parallel.make_mesh`; None: one device); `progress_every` > 0
    prints the step and the successes so far (per device) every that many steps. With several
    devices each records its first `trace` environments and the first device's are returned
    (global envs 0..trace-1), so the per-device batch must hold at least `trace` environments.
    `rollout(models, md, keys, capture=-1)` returns `HSP.rollout`'s four outputs."""

    def fn(models, md, keys, capture):
        return policy.rollout(models, md, keys, horizon, trace, progress_every, capture, record)

    out_axes = (0, 1 if trace else None, 0, 0 if record else None)
    run = parallel.data_parallel(fn, mesh, (None, 0, 0, None), out_axes)

    def rollout(models, md, keys, capture=-1):
        capture = jnp.asarray(capture, jnp.int32)
        if mesh is None or mesh.size == 1:
            # Committed inputs on one device, always: jit compiles again for an argument whose
            # placement differs from the last call's (restored checkpoints are committed,
            # freshly computed arrays are not), minutes for this program on a CPU.
            models, md, keys = jax.device_put((models, md, keys), jax.devices()[0])
            return run(models, md, keys, capture)
        if not trace:
            return run(models, md, keys, capture)
        if keys.shape[0] // mesh.size < trace:
            raise ValueError(
                f"{trace} video traces need at least {trace} episodes per device "
                f"(batch {keys.shape[0]} over {mesh.size} devices)"
            )
        h, qpos, starts, records = run(models, md, keys, capture)
        return h, qpos[:, :trace], starts, records

    return rollout


def episode_keys(seed: int, start: int, n: int) -> jax.Array:
    """PRNG keys of episodes start..start+n-1 of `seed`: each episode's key depends on its index
    alone, so the batch size and the number of devices change no episode's randomness (the
    compiled programs still differ by float round-off, which a long closed loop can amplify in
    single episodes)."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(np.arange(start, start + n))


def _target_error(reached: np.ndarray, err: np.ndarray) -> dict:
    """Mean pose target error (m, degrees) over the episodes whose stage began (`reached`, (N,);
    `err`, (N, 2) position and rotation); None where none did."""
    if not reached.any():
        return {"episodes": 0, "pos_m": None, "rot_deg": None}
    mean = err[reached].mean(axis=0)
    return {"episodes": int(reached.sum()), "pos_m": float(mean[0]),
            "rot_deg": float(np.degrees(mean[1]))}  # fmt: skip


def make_jobs(variants: list[str], seeds: list[int], episodes: int) -> list[tuple[str, int, int]]:
    """(variant, seed, episode) per environment, variants interleaved within each episode, so a
    batch's first environments hold episode 0 of every variant (the video traces)."""
    return [(v, seed, i) for seed in seeds for i in range(episodes) for v in variants]


def evaluate(
    policy: hsp_lib.HSP,
    models: hsp_lib.Models,
    variants: list[str],
    episodes: int,
    seeds: list[int],
    batch: int,
    horizon: int,
    log=print,
    rollout=None,
    videos: int = 0,
) -> tuple[dict, dict]:
    """Metrics per variant (see the module docstring) and, per variant, the qpos trace
    (T, videos, nq) of its first `videos` episodes of the first seed. `rollout` reuses a
    compiled one (`make_rollout`, whose `trace` must be `videos * len(variants)`)."""
    unknown = [v for v in variants if v not in hsp_lib.VARIANTS]
    if unknown:
        raise ValueError(f"unknown variants {unknown}; choose from {sorted(hsp_lib.VARIANTS)}")
    if videos * len(variants) > batch:
        raise ValueError(f"{videos} videos of {len(variants)} variants need a batch of at least "
                         f"{videos * len(variants)}, got {batch}")  # fmt: skip
    rollout = rollout or make_rollout(policy, horizon, trace=videos * len(variants))
    stage_names = [s.name for s in policy.stages]
    jobs = make_jobs(variants, seeds, episodes)
    flags = {v: hsp_lib.VARIANTS[v] for v in variants}
    seed_keys = {seed: np.asarray(episode_keys(seed, 0, episodes)) for seed in seeds}
    outs, traces, wall = [], {}, 0.0
    for start in range(0, len(jobs), batch):
        chunk = jobs[start : start + batch]
        padded = chunk + [chunk[-1]] * (batch - len(chunk))  # rerun; its results are dropped
        keys = jnp.asarray(np.stack([seed_keys[seed][i] for _, seed, i in padded]))
        md = hsp_lib.modes([flags[v] for v, _, _ in padded])
        t0 = time.perf_counter()
        h, qpos, _, _ = jax.device_get(rollout(models, md, keys))
        wall += time.perf_counter() - t0
        if start == 0 and qpos is not None:
            for k, v in enumerate(variants):
                traces[v] = np.asarray(qpos)[:, k :: len(variants)][:, :videos]
        outs.append(jax.tree.map(lambda x, n=len(chunk): np.asarray(x)[:n], h))
        log(f"batch {start // batch + 1}/{-(-len(jobs) // batch)}: {len(chunk)} episodes, "
            f"{wall:.0f} s so far")  # fmt: skip
    h_all = jax.tree.map(lambda *x: np.concatenate(x), *outs)
    job_variant = np.asarray([v for v, _, _ in jobs])
    job_seed = np.asarray([seed for _, seed, _ in jobs])
    results = {}
    for variant in variants:
        sel = job_variant == variant
        h = jax.tree.map(lambda x, sel=sel: x[sel], h_all)
        ok = h.success & ~h.unstable
        per_seed = [float(ok[job_seed[sel] == seed].mean()) for seed in seeds]
        for seed, rate in zip(seeds, per_seed, strict=True):
            n = int((job_seed[sel] == seed).sum())
            log(f"{variant} seed {seed}: success {rate:.1%} ({round(rate * n)}/{n})")
        lo, hi = wilson_interval(int(ok.sum()), len(ok))
        results[variant] = {
            "success": float(np.mean(per_seed)),
            "success_per_seed": per_seed,
            "ci95": [lo, hi],
            "episodes": int(len(ok)),
            "stage_success": {
                name: float(h.stage_done[:, k].mean()) for k, name in enumerate(stage_names)
            },
            # Where each stage's skill began: the connect's pose target against the teacher's.
            "pose_target_error": {
                name: _target_error(h.reached[:, k], h.target_err[:, k])
                for k, name in enumerate(stage_names)
            },
            "mean_steps_success": float(h.steps[ok].mean()) if ok.any() else None,
            "plans_per_episode": float(h.plans.mean()),
            "plan_failures_per_episode": float(h.plan_failures.mean()),
            "replans_per_episode": float(h.replans.mean()),
            "rejections_per_episode": float(h.rejections.mean()),
            "unstable": int(h.unstable.sum()),
            # Pooled: all variants' episodes over the wall time of the shared batches.
            "episodes_per_s": float(len(jobs) / max(wall, 1e-9)),
            "wall_s": wall,
        }
    return results, traces


def write_tables(results: dict, out_dir: str | pathlib.Path, meta: dict) -> dict[str, pathlib.Path]:
    """results.md, results.csv, results.json in `out_dir` (written via temporary names)."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stage_names = list(next(iter(results.values()))["stage_success"]) if results else []
    header = ["variant", "success %", "95 % CI", "episodes"]
    header += [f"{s} %" for s in stage_names]
    header += ["mean steps (success)", "plans / ep", "plan failures / ep", "rejections / ep",
               "unstable", "eps / s"]  # fmt: skip
    rows = []
    for v, r in results.items():
        steps = r["mean_steps_success"]
        rows.append(
            [
                v,
                f"{100 * r['success']:.2f}",
                f"{100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f}",
                str(r["episodes"]),
                *[f"{100 * r['stage_success'][s]:.1f}" for s in stage_names],
                "-" if steps is None else f"{steps:.1f}",
                f"{r['plans_per_episode']:.2f}",
                f"{r['plan_failures_per_episode']:.2f}",
                f"{r.get('rejections_per_episode', 0.0):.2f}",
                str(r["unstable"]),
                f"{r['episodes_per_s']:.1f}",
            ]
        )
    md = [
        f"# {meta.get('task', '')} {meta.get('variant', '')}: HSP evaluation",
        "",
        ", ".join(f"{k}: {v}" for k, v in meta.items()),
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    paths = {}
    for name, write in (
        ("results.md", lambda f: f.write("\n".join(md) + "\n")),
        ("results.csv", lambda f: csv.writer(f).writerows([header, *rows])),
        ("results.json", lambda f: json.dump({"meta": meta, "results": results}, f, indent=2)),
    ):
        tmp = out / (name + ".tmp")
        with open(tmp, "w", newline="") as f:
            write(f)
        tmp.replace(out / name)
        paths[name] = out / name
    return paths


def save_videos(env, renderer, traces: dict, out_dir, every: int = 2) -> list:
    """GIFs of traced rollouts: {prefix: qpos (T, n, nq)} -> one GIF per environment,
    `<prefix>_<i>.gif`, cameras side by side. One compiled renderer serves every trace (the
    traces share a shape), so three variants cost one compile, not three."""
    import imageio.v3 as iio  # noqa: PLC0415

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    render = jax.jit(jax.vmap(lambda q: renderer.render(env.posed(q))))
    paths = []
    for prefix, qpos in traces.items():
        for i in range(qpos.shape[1]):
            imgs = jax.device_get(render(qpos[::every, i]))
            frames = np.concatenate([np.asarray(imgs[c].rgb) for c in renderer.cameras], axis=2)
            path = out / f"{prefix}_{i}.gif"
            iio.imwrite(path, frames, duration=100, loop=0)
            paths.append(path)
    return paths
