"""Contact census of a task's scripted demonstrator: which pairs touch, how often, how many points.

  python bench/contact_census.py --task threading --episodes 64 --out runs/census
  python bench/contact_census.py --task coffee --uncapped   # lift max_contact_points

Runs `--episodes` scripted episodes (default D2, the whole horizon, no cameras) with a probe in
every physics substep (`rgen_jax.sim.census`) and writes OUT/<task>_<variant>.json (every
figure) and .md (the table): per explicit pair and per other geom pair that touched, the share
of substeps with an active point (distance <= 0) and within margin, the share of episodes
that touched, the most points in one substep and the mean while touching; per condim, the most
active slots in one substep against the slots `max_contact_points` lets through. `--uncapped`
raises the cap so that every candidate point is counted (the points a pair really needs).
"""

import argparse
import dataclasses
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import tasks  # noqa: E402
from rgen_jax.sim import census  # noqa: E402


def run(task_name, variant, episodes, seed, uncapped, steps=None, log=print) -> dict:
    task = tasks.make(task_name, variant)
    task.env_config = dataclasses.replace(task.env_config, cameras=(), terminate_on_success=False)
    if uncapped:
        census.set_numeric(task.model, "max_contact_points", 10**6)
    env = task.make_env()
    init_script, script_step = task.demonstrator()
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    t0 = time.perf_counter()
    counts = census.run(
        env, init_script, lambda s, state: script_step(env, s, state), keys, steps or task.horizon
    )
    wall = time.perf_counter() - t0
    rows = census.pair_rows(env.mj_model, counts)
    groups = [
        {"condim": int(d), "slots": int(n), "max_active": int(a), "full_frac": float(f) / float(
            counts["substeps"])}
        for d, n, a, f in zip(counts["dims"], counts["group_slots"], counts["group_max_active"],
                              counts["group_full_substeps"], strict=True)
    ]  # fmt: skip
    out = {
        "task": task_name, "variant": variant, "episodes": episodes, "seed": seed,
        "uncapped": uncapped, "steps": steps or task.horizon,
        "substeps": int(counts["substeps"]), "success": float(np.mean(counts["success"])),
        "unstable": int(np.sum(counts["unstable"])), "wall_s_with_compile": wall,
        "device": jax.devices()[0].device_kind, "groups": groups, "pairs": rows,
        "never_near": census.never_near(rows),
    }  # fmt: skip
    log(f"{task_name} {variant}: {episodes} episodes, success {out['success']:.1%}, "
        f"{len(out['never_near'])} of {task.model.npair} explicit pairs never within margin "
        f"({wall:.0f} s)")  # fmt: skip
    return out


def markdown(r: dict) -> str:
    lines = [
        f"# Contact census: {r['task']} {r['variant']}",
        "",
        f"{r['episodes']} scripted episodes of {r['steps']} control steps (seed {r['seed']}, "
        f"{'uncapped' if r['uncapped'] else 'the scene cap'}), success {r['success']:.1%}, "
        f"{r['unstable']} unstable; shares are of all {r['substeps']} substeps.",
        "",
        "| condim | slots | most active in one substep | substeps with every slot in margin |",
        "|---|---|---|---|",
        *(f"| {g['condim']} | {g['slots']} | {g['max_active']} | {g['full_frac']:.2%} |"
          for g in r["groups"]),
        "",
        "| geom 1 | geom 2 | pair | condim | touching | within margin | episodes | max points "
        "| mean points |",
        "|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for p in r["pairs"]:
        lines.append(
            f"| {p['geom1']} | {p['geom2']} | {'yes' if p['explicit'] else 'no'} | "
            f"{p['condim'] or '-'} | {p['touch_frac']:.3%} | {p['near_frac']:.3%} | "
            f"{p['episodes_frac']:.0%} | {p['max_points']} | {p['mean_points']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="contact_census.py", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    names = sorted(tasks.REGISTRY)
    p.add_argument("--task", nargs="+", default=names, choices=names)
    p.add_argument("--variant", default="D2")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--steps", type=int, help="control steps per episode (default: the horizon)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--uncapped", action="store_true", help="count every candidate contact point")
    p.add_argument("--out", required=True, help="directory for <task>_<variant>.json and .md")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.steps is not None and args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.task:
        r = run(name, args.variant, args.episodes, args.seed, args.uncapped, args.steps)
        stem = out / f"{name}_{args.variant}{'_uncapped' if args.uncapped else ''}"
        stem.with_suffix(".json").write_text(json.dumps(r, indent=1) + "\n")
        stem.with_suffix(".md").write_text(markdown(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
