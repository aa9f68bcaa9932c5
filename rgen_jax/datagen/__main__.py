"""Generate a large dataset from a few source demos, batched on one accelerator.

  python -m rgen_jax.datagen --task threading --source S.hdf5 --num 1000 --variant D2 \\
      --mode skill|mimicgen --out G.hdf5

`--mode mimicgen`: transformed source segments joined by interpolation, replayed open loop
(`datagen.mimicgen`). `--mode skill`: per stage a motion-planned connect segment to the
transformed initiation pose, then the transformed skill segment (`datagen.skill`); the demos
also carry `skill_info` (phase and stage of every step, initiation poses) for the HSP.

Attempts run `--batch` at a time as one jitted `vmap(scan)`; the successful episodes (cut at
their first successful step) of each batch are written at once to `G.hdf5.parts/`, so a killed
run started again with the same command resumes where it stopped (`--no-resume` discards the
parts instead) and never leaves a broken file. When `--num` demos exist they are merged into
`G.hdf5` (written under a temporary name, then renamed) and the statistics are written to
`G.stats.json`.

Generated demos store states, actions, low-dimensional observations and datagen_info; camera
images are not stored (render them from the states with `rgen_jax.sim.render` when needed).
"""

import argparse
import dataclasses
import hashlib
import json
import os
import pathlib
import sys
import time

import h5py
import jax
import numpy as np
import tqdm

from rgen_jax import parallel, platform
from rgen_jax.datagen import mimicgen, skill
from rgen_jax.datagen import source as src_lib
from rgen_jax.demos import collect, hdf5


def _read_part(path: pathlib.Path) -> tuple[list[dict], dict]:
    with h5py.File(path, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        has_demos = any(k.startswith("demo_") for k in f["data"])
    return (hdf5.read_demos(path)[0] if has_demos else []), env_args


def _stage_hits(task, records, success) -> np.ndarray:
    """(B, K) whether each stage's termination (the last: task success) was reached."""
    signals = records["datagen_info"]["subtask_term_signals"]
    hits = [np.asarray(signals[s.name]).any(axis=1) for s in task.stages()[:-1]]
    hits.append(np.asarray(success).any(axis=1))
    return np.stack(hits, axis=1)


def make_batch_fn(task, sources, mode: str, config, mesh=None):
    """jit(vmap) of one attempt: `keys (B, 2) -> (records, success, unstable, extra)`, the batch
    split over `mesh` (`parallel.make_mesh`; None: one device)."""
    env = task.make_env()
    if mode == "mimicgen":
        ref_bodies = tuple(task.model.body(s.reference_object).id for s in task.stages())
        replay = mimicgen.MimicGenReplay(env, ref_bodies, sources, config)
        episode = collect.make_episode_fn(task, env, (replay.init, replay.step), mesh)

        def run(keys):  # not jitted here: with several devices `episode` places its inputs
            return (*episode(keys), {})

        return run
    gen = skill.SkillGen(task, env, sources, config)

    def one(key):
        records, success, unstable, phase, stage, plan = gen.episode(key)
        return records, success, unstable, {"phase": phase, "stage": stage, **plan}

    return parallel.data_parallel(jax.vmap(one), mesh)


def generate(task, sources, config, args, parts: pathlib.Path, log=print, mesh=None,
             run_batch=None) -> dict:  # fmt: skip
    """Run batches into `parts/` until `args.num` kept demos; returns the summed statistics.

    `run_batch`: the batch function (default `make_batch_fn(...)`; pass a compiled one to keep
    compilation out of the first batch's wall time)."""
    if run_batch is None:
        run_batch = make_batch_fn(task, sources, args.mode, config, mesh)
    parts.mkdir(parents=True, exist_ok=True)
    stats = {"attempts": 0, "successes": 0, "unstable": 0, "kept": 0, "wall_s": 0.0}
    stage_hits = np.zeros(len(task.stages()), np.int64)
    plan_hits = np.zeros(len(task.stages()), np.int64)
    retreat_hits = np.zeros(len(task.stages()), np.int64)  # connects that began by backing out
    # Why plans fail, per stage: IK, RRT (rrt_end: an end too deep inside the margin), or a path
    # longer than the connect budget.
    reasons = ("ik", "rrt", "rrt_end", "budget")
    fail_hits = {k: np.zeros(len(task.stages()), np.int64) for k in reasons}
    unstable_at: dict[str, int] = {}  # "stage <k> phase <p>" of the first unstable step
    done = sorted(parts.glob("batch_*.hdf5"))
    for path in done:
        _, part_args = _read_part(path)
        b = part_args["batch_stats"]
        for key in ("attempts", "successes", "unstable", "kept", "wall_s"):
            stats[key] += b[key]
        stage_hits += np.asarray(b["stage_hits"], np.int64)
        plan_hits += np.asarray(b.get("plan_hits", [0] * len(plan_hits)), np.int64)
        retreat_hits += np.asarray(b.get("plan_retreats", [0] * len(plan_hits)), np.int64)
        for k in fail_hits:
            fail_hits[k] += np.asarray(b.get("plan_failures", {}).get(k, [0] * len(plan_hits)))
        for where, n in b.get("unstable_at", {}).items():
            unstable_at[where] = unstable_at.get(where, 0) + n
    if done:
        log(f"resuming: {len(done)} batches, {stats['kept']} demos kept so far")
    bar = tqdm.tqdm(total=args.num, initial=min(stats["kept"], args.num), desc="demos", unit="demo")
    batch_idx = len(done)
    while stats["kept"] < args.num and stats["attempts"] < args.max_attempts:
        keys = jax.random.split(
            jax.random.fold_in(jax.random.PRNGKey(args.seed), batch_idx), args.batch
        )
        t0 = time.perf_counter()
        records, success, unstable, extra = jax.device_get(run_batch(keys))
        wall = time.perf_counter() - t0
        success, unstable = np.asarray(success), np.asarray(unstable)
        ok = success.any(axis=1) & ~unstable.any(axis=1)
        demos = []
        for i in np.flatnonzero(ok):
            end = int(np.argmax(success[i])) + 1
            demo = jax.tree.map(lambda x, i=i, end=end: np.asarray(x[i, :end]), records)
            if extra:
                demo["skill_info"] = {
                    "phase": np.asarray(extra["phase"][i, :end]),
                    "stage": np.asarray(extra["stage"][i, :end]),
                    "init_pose": np.asarray(extra["init_pose"][i]),
                }
            demos.append(demo)
        hits = _stage_hits(task, records, success).sum(axis=0)
        plans = np.asarray(extra["plan_ok"]).sum(axis=0) if extra else np.zeros_like(hits)
        retreats = np.asarray(extra["retreated"]).sum(axis=0) if extra else np.zeros_like(hits)
        fails = {k: np.zeros_like(hits) for k in fail_hits}
        if extra:
            ik, rrt = np.asarray(extra["ik_ok"]), np.asarray(extra["rrt_ok"])
            long = np.asarray(extra["steps_needed"]) > config.connect_steps
            ends = np.asarray(extra["ends_ok"])
            fails = {"ik": (~ik).sum(0), "rrt": (ik & ~rrt).sum(0),
                     "rrt_end": (ik & ~rrt & ~ends).sum(0),
                     "budget": (ik & rrt & long).sum(0)}  # fmt: skip
        where = {}
        if extra:
            for i in np.flatnonzero(unstable.any(axis=1)):
                t = int(np.argmax(unstable[i]))
                key = f"stage {int(extra['stage'][i, t])} phase {int(extra['phase'][i, t])}"
                where[key] = where.get(key, 0) + 1
        batch_stats = {
            "attempts": int(args.batch),
            "successes": int(success.any(axis=1).sum()),
            "unstable": int(unstable.any(axis=1).sum()),
            "kept": len(demos),
            "wall_s": wall,
            "stage_hits": hits.tolist(),
            "plan_hits": plans.tolist(),
            "plan_retreats": retreats.tolist(),
            "plan_failures": {k: np.asarray(v).tolist() for k, v in fails.items()},
            "unstable_at": where,
        }
        part_args = {"task": task.name, "variant": task.variant, "batch_stats": batch_stats}
        hdf5.write_demos(parts / f"batch_{batch_idx:05d}.hdf5", demos, part_args, overwrite=True)
        for key in ("attempts", "successes", "unstable", "kept", "wall_s"):
            stats[key] += batch_stats[key]
        stage_hits += hits
        plan_hits += plans
        retreat_hits += retreats
        for k in fail_hits:
            fail_hits[k] += np.asarray(fails[k], np.int64)
        for key, n in where.items():
            unstable_at[key] = unstable_at.get(key, 0) + n
        batch_idx += 1
        bar.update(min(stats["kept"], args.num) - bar.n)
        bar.set_postfix(success=f"{stats['successes'] / stats['attempts']:.1%}")
    bar.close()
    stats["stage_success"] = {
        s.name: float(stage_hits[k] / max(stats["attempts"], 1))
        for k, s in enumerate(task.stages())
    }
    stats["success_rate"] = stats["successes"] / max(stats["attempts"], 1)
    if args.mode == "skill":
        # Where blow-ups start (phase 0 connect, 1 skill, 2 holding), to tell planner from skill.
        stats["unstable_at"] = dict(sorted(unstable_at.items()))
        stats["plan_success"] = {
            s.name: float(plan_hits[k] / max(stats["attempts"], 1))
            for k, s in enumerate(task.stages())
        }
        # Share of attempts whose stage-k connect began with the planner's retreat (its start
        # too deep inside the margin).
        stats["plan_retreat"] = {
            s.name: float(retreat_hits[k] / max(stats["attempts"], 1))
            for k, s in enumerate(task.stages())
        }
        # Share of attempts whose stage-k plan failed at IK, at RRT (IK fine; rrt_end: of those,
        # the ones with an end deeper inside the margin than the planner's end_slack), or ran
        # over the connect budget (both fine).
        stats["plan_failure"] = {
            why: {s.name: float(v[k] / max(stats["attempts"], 1))
                  for k, s in enumerate(task.stages())}
            for why, v in fail_hits.items()
        }  # fmt: skip
    return stats


def prepare(task_name: str, variant: str, source: str, mode: str, selection: str | None, seed: int):
    """(task, source demos, per-stage sources, generation config) for one generation run;
    ValueError / hdf5.DatasetError when the source file does not fit the task."""
    import tasks  # noqa: PLC0415 (the CLI is the composition root)

    task = tasks.make(task_name, variant)
    demos, src_args = hdf5.read_demos(source)
    if src_args["task"] != task.name:
        raise ValueError(f"{source} holds {src_args['task']!r} demos, not {task.name!r} ones")
    names = {s.name for s in task.stages()[:-1]}
    for i, d in enumerate(demos):
        missing = names - set(d["datagen_info"]["subtask_term_signals"])
        if missing:
            raise ValueError(f"{source}: demo {i} lacks subtask signals {sorted(missing)}")
    task.env_config = dataclasses.replace(task.env_config, cameras=(), terminate_on_success=False)
    sources = src_lib.task_sources(task, demos, seed, skill_only=mode == "skill")
    # Unset: the task's MimicGen configuration (Nut Assembly: nearest, k 3; the others random).
    selection = selection or task.source_selection
    if mode == "mimicgen":
        config = mimicgen.MimicGenConfig(selection=selection, nearest_k=task.nearest_k)
    else:
        config = skill.SkillGenConfig(selection=selection, nearest_k=task.nearest_k)
    return task, demos, sources, config


def _settings(args) -> dict:
    """What makes the kept batches of a run one dataset; a resume must match them."""
    digest = hashlib.sha256(pathlib.Path(args.source).read_bytes()).hexdigest()
    keys = ("task", "variant", "mode", "selection", "seed")
    return {**{k: getattr(args, k) for k in keys}, "source_sha256": digest}


def _check_resume(parts: pathlib.Path, settings: dict) -> None:
    """Refuse to resume into `parts` where its kept batches were made with other settings."""
    if not any(parts.glob("batch_*.hdf5")):
        return
    path = parts / "settings.json"
    theirs = json.loads(path.read_text()) if path.exists() else None
    if theirs != settings:
        diff = sorted(k for k in settings if theirs is None or theirs.get(k) != settings[k])
        raise ValueError(
            f"{parts} holds batches made with other settings ({', '.join(diff)} differ, or no "
            f"settings.json); pass --no-resume to discard them, or choose another --out"
        )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rgen_jax.datagen",
        description=__doc__,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    p.add_argument("--task", required=True)
    p.add_argument("--source", required=True, help="source demos (robomimic HDF5)")
    p.add_argument("--num", type=int, default=1000, help="successful demos to generate")
    p.add_argument("--variant", default="D2", help="reset range of the generated scenes")
    p.add_argument("--mode", choices=["skill", "mimicgen"], default="skill")
    p.add_argument(
        "--selection",
        choices=["random", "nearest"],
        help="source selection (default: the task's MimicGen setting)",
    )
    p.add_argument("--batch", type=int, default=256, help="attempts per jitted batch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-attempts", type=int, default=100_000)
    p.add_argument("--devices", type=int, help="split each batch over this many devices (all)")
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--no-resume", action="store_true", help="discard earlier parts and restart")
    args = p.parse_args(argv)
    platform.configure_cpu_flags()  # before the backend starts (read when it does)
    jax.config.update("jax_default_matmul_precision", "highest")
    out = pathlib.Path(args.out)
    parts = out.with_name(out.name + ".parts")
    try:
        if args.num < 1 or args.batch < 1:
            raise ValueError("--num and --batch must be >= 1")
        # Whatever the flags, the output never replaces the input.
        if out.resolve() == pathlib.Path(args.source).resolve():
            raise ValueError(f"--out {out} is the --source file; write the output elsewhere")
        mesh = parallel.make_mesh(args.devices)
        parallel.check_batch(args.batch, mesh)
        if out.exists() and not args.overwrite:
            raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
        hdf5.validate(args.source)
        settings = _settings(args)
        if not args.no_resume:
            _check_resume(parts, settings)
        task, demos, sources, config = prepare(
            args.task, args.variant, args.source, args.mode, args.selection, args.seed
        )
    except (ValueError, FileExistsError, hdf5.DatasetError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.no_resume and parts.exists():
        for f in parts.glob("*"):
            f.unlink()
    parts.mkdir(parents=True, exist_ok=True)
    (parts / "settings.json").write_text(json.dumps(settings, indent=2))
    stats = generate(task, sources, config, args, parts, mesh=mesh)
    stats_path = out.with_suffix(".stats.json")
    if stats["kept"] < args.num:
        # The statistics of a short run still tell the success rates (marked incomplete).
        tmp = stats_path.with_name(stats_path.name + ".tmp")
        tmp.write_text(json.dumps({"complete": False, "mode": args.mode, **stats}, indent=2))
        os.replace(tmp, stats_path)
        print(
            f"error: only {stats['kept']} of {args.num} demos in {stats['attempts']} attempts; "
            f"parts kept in {parts} (raise --max-attempts and run again to resume)",
            file=sys.stderr,
        )
        return 1
    kept = []
    for path in sorted(parts.glob("batch_*.hdf5")):
        kept.extend(_read_part(path)[0])
        if len(kept) >= args.num:
            break
    m = task.model
    env_args = {
        "task": task.name,
        "variant": task.variant,
        "horizon": task.horizon,
        "cameras": [],
        "objects": list(task.objects),
        "stages": [
            {"name": s.name, "reference_object": s.reference_object, "offset": list(s.offset)}
            for s in task.stages()
        ],
        "sim": {
            "timestep": float(m.opt.timestep),
            "n_substeps": task.env_config.n_substeps,
            "solver_iterations": int(m.opt.iterations),
            "impratio": float(m.opt.impratio),
        },
        "generation": {
            "mode": args.mode,
            "source": str(args.source),
            "source_demos": len(demos),
            "selection": args.selection,
            **dataclasses.asdict(config),
            "seed": args.seed,
            "batch": args.batch,
            "devices": mesh.size,
            **stats,
        },
    }
    hdf5.write_demos(out, kept[: args.num], env_args, overwrite=args.overwrite)
    tmp = stats_path.with_name(stats_path.name + ".tmp")
    tmp.write_text(json.dumps({"complete": True, **env_args["generation"]}, indent=2))
    os.replace(tmp, stats_path)
    for f in parts.glob("*"):
        f.unlink()
    parts.rmdir()
    print(
        json.dumps(
            {
                "out": str(out),
                **{k: stats[k] for k in ("kept", "attempts")},
                "success_rate": round(stats["success_rate"], 4),
                "wall_s": round(stats["wall_s"], 1),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
