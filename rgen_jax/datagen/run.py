"""Dataset generation as a library: source demos -> batched attempts (MimicGen or skill mode)
-> kept batches in a parts folder -> one merged robomimic HDF5 with its statistics.

`generate_dataset` is what `python -m rgen_jax.datagen` runs; `prepare`, `make_batch_fn` and
`generate` are its steps, for benchmarks that time them apart.
"""

import dataclasses
import hashlib
import json
import os
import pathlib
import time

import h5py
import jax
import numpy as np
import tqdm

from rgen_jax import parallel
from rgen_jax.datagen import mimicgen, skill
from rgen_jax.demos import collect, hdf5
from rgen_jax.demos import source as src_lib


def read_part(path: pathlib.Path) -> tuple[list[dict], dict]:
    """(demos, env_args) of one kept batch file in a parts folder."""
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
    """jit of a batch of attempts: `keys (B, 2) -> (records, success, unstable, extra)`, the batch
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

    def run(keys):
        records, success, unstable, phase, stage, plan = gen.episodes(keys)
        return records, success, unstable, {"phase": phase, "stage": stage, **plan}

    return parallel.data_parallel(run, mesh)


def generate(
    task, sources, config, parts: pathlib.Path, *, mode: str, num: int, batch: int, seed: int,
    max_attempts: int, log=print, mesh=None, run_batch=None,
) -> dict:  # fmt: skip
    """Run batches of `batch` attempts into `parts/` until `num` kept demos (or `max_attempts`);
    returns the summed statistics. Batch k's keys are `split(fold_in(PRNGKey(seed), k), batch)`.

    `run_batch`: the batch function (default `make_batch_fn(...)`; pass a compiled one to keep
    compilation out of the first batch's wall time)."""
    if run_batch is None:
        run_batch = make_batch_fn(task, sources, mode, config, mesh)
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
        _, part_args = read_part(path)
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
    bar = tqdm.tqdm(total=num, initial=min(stats["kept"], num), desc="demos", unit="demo")
    batch_idx = len(done)
    while stats["kept"] < num and stats["attempts"] < max_attempts:
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), batch_idx), batch)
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
            long = np.asarray(extra["steps_needed"]) > config.planner.steps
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
            "attempts": int(batch),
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
        bar.update(min(stats["kept"], num) - bar.n)
        bar.set_postfix(success=f"{stats['successes'] / stats['attempts']:.1%}")
    bar.close()
    stats["stage_success"] = {
        s.name: float(stage_hits[k] / max(stats["attempts"], 1))
        for k, s in enumerate(task.stages())
    }
    stats["success_rate"] = stats["successes"] / max(stats["attempts"], 1)
    if mode == "skill":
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


def prepare(task_name: str, variant: str, source: str, mode: str, selection: str | None, seed: int,
            action_noise: float | None = None):  # fmt: skip
    """(task, source demos, per-stage sources, generation config) for one generation run;
    ValueError / hdf5.DatasetError when the source file does not fit the task. `action_noise`
    None keeps MimicGen's 0.05 (`generate_dataset` checks it)."""
    import tasks  # noqa: PLC0415 (by name: the task registry, imported where a name is resolved)

    task = tasks.make(task_name, variant)
    demos, _ = hdf5.read_demos(source, task.name)
    names = {s.name for s in task.stages()[:-1]}
    for i, d in enumerate(demos):
        missing = names - set(d["datagen_info"]["subtask_term_signals"])
        if missing:
            raise ValueError(f"{source}: demo {i} lacks subtask signals {sorted(missing)}")
    task.env_config = dataclasses.replace(task.env_config, cameras=(), terminate_on_success=False)
    sources = src_lib.task_sources(task, demos, seed, skill_only=mode == "skill")
    # Unset: the task's MimicGen configuration (Nut Assembly: nearest, k 3; the others random).
    selection = selection or task.source_selection
    noise = {} if action_noise is None else {"action_noise": float(action_noise)}
    if mode == "mimicgen":
        config = mimicgen.MimicGenConfig(selection=selection, nearest_k=task.nearest_k, **noise)
    else:
        config = skill.SkillGenConfig(selection=selection, nearest_k=task.nearest_k, **noise)
    return task, demos, sources, config


def settings(task: str, variant: str, mode: str, selection: str | None, seed: int,
             source: str | pathlib.Path, action_noise: float | None = None) -> dict:  # fmt: skip
    """What makes the kept batches of a run one dataset; a resume must match them."""
    digest = hashlib.sha256(pathlib.Path(source).read_bytes()).hexdigest()
    return {"task": task, "variant": variant, "mode": mode, "selection": selection, "seed": seed,
            "action_noise": action_noise, "source_sha256": digest}  # fmt: skip


def check_resume(parts: pathlib.Path, settings: dict) -> None:
    """Refuse to resume into `parts` where its kept batches were made with other settings."""
    if not any(parts.glob("batch_*.hdf5")):
        return
    path = parts / "settings.json"
    theirs = json.loads(path.read_text()) if path.exists() else None
    if theirs != settings:
        diff = sorted(k for k in settings if theirs is None or theirs.get(k) != settings[k])
        raise ValueError(
            f"{parts} holds batches made with other settings ({', '.join(diff)} differ, or no "
            f"settings.json); discard them (--no-resume) or write elsewhere"
        )


class GenerationIncomplete(RuntimeError):
    """Fewer than `num` demos within `max_attempts`; the kept parts stay for a resume."""


def generate_dataset(task_name: str, source: str | pathlib.Path, out: str | pathlib.Path, *,
                     num: int = 1000, variant: str = "D2", mode: str = "skill",
                     selection: str | None = None, batch: int = 256, seed: int = 0,
                     max_attempts: int = 100_000, devices: int | None = None,
                     overwrite: bool = False, resume: bool = True,
                     action_noise: float | None = None, log=print) -> dict:  # fmt: skip
    """Generate `num` demos of task `task_name` at `variant` from the source demos into `out`
    (robomimic HDF5) and `out`.stats.json; returns {out, kept, attempts, success_rate, wall_s}.

    Bad input raises ValueError (hdf5.DatasetError for a source that is no dataset of the task)
    or FileExistsError before any work and writes nothing. Batches are kept in `out`.parts/
    as they finish, so a killed run resumes where it stopped (`resume=False` discards them);
    a run that ends short raises GenerationIncomplete and keeps them."""
    out, source = pathlib.Path(out), pathlib.Path(source)
    parts = out.with_name(out.name + ".parts")
    if num < 1 or batch < 1:
        raise ValueError("--num and --batch must be >= 1")
    if action_noise is not None and not action_noise >= 0:
        raise ValueError(f"--action-noise must be >= 0, got {action_noise}")
    # Whatever the flags, the output never replaces the input.
    if out.resolve() == source.resolve():
        raise ValueError(f"--out {out} is the --source file; write the output elsewhere")
    mesh = parallel.make_mesh(devices)
    parallel.check_batch(batch, mesh)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    hdf5.validate(source)
    run_settings = settings(task_name, variant, mode, selection, seed, source, action_noise)
    if resume:
        check_resume(parts, run_settings)
    task, demos, sources, config = prepare(
        task_name, variant, str(source), mode, selection, seed, action_noise
    )
    if not resume and parts.exists():
        for f in parts.glob("*"):
            f.unlink()
    parts.mkdir(parents=True, exist_ok=True)
    (parts / "settings.json").write_text(json.dumps(run_settings, indent=2))
    stats = generate(task, sources, config, parts, mode=mode, num=num, batch=batch,
                     seed=seed, max_attempts=max_attempts, log=log, mesh=mesh)  # fmt: skip
    stats_path = out.with_suffix(".stats.json")
    if stats["kept"] < num:
        # The statistics of a short run still tell the success rates (marked incomplete).
        tmp = stats_path.with_name(stats_path.name + ".tmp")
        tmp.write_text(json.dumps({"complete": False, "mode": mode, **stats}, indent=2))
        os.replace(tmp, stats_path)
        raise GenerationIncomplete(
            f"only {stats['kept']} of {num} demos in {stats['attempts']} attempts; "
            f"parts kept in {parts} (raise --max-attempts and run again to resume)"
        )
    kept = []
    for path in sorted(parts.glob("batch_*.hdf5")):
        kept.extend(read_part(path)[0])
        if len(kept) >= num:
            break
    env_args = {
        **hdf5.scene_args(task, task.env_config),
        "generation": {
            "mode": mode,
            "source": str(source),
            "source_demos": len(demos),
            "selection": selection,
            **dataclasses.asdict(config),
            "seed": seed,
            "batch": batch,
            "devices": mesh.size,
            **stats,
        },
    }
    hdf5.write_demos(out, kept[:num], env_args, overwrite=overwrite)
    tmp = stats_path.with_name(stats_path.name + ".tmp")
    tmp.write_text(json.dumps({"complete": True, **env_args["generation"]}, indent=2))
    os.replace(tmp, stats_path)
    for f in parts.glob("*"):
        f.unlink()
    parts.rmdir()
    return {
        "out": str(out),
        "kept": stats["kept"],
        "attempts": stats["attempts"],
        "success_rate": round(stats["success_rate"], 4),
        "wall_s": round(stats["wall_s"], 1),
    }
