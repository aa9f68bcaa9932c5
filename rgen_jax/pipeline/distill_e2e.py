"""train.py's `distill_e2e` step (the paper's section 4.5, App. C.6): per source variant
(`e2e_variants`: ReinforceGen-Priv and HSP-Priv, Table 3) the hybrid policy's successful
episodes, executed in the OSC action space alone with Gaussian action noise `e2e_noise`, are
written to e2e/<variant>.hdf5; one BC policy (the skill imitation's settings) is trained on each
into models/e2e_<variant> and evaluated without a motion planner into e2e/results.{md,json}.
Each artifact is skipped when it exists."""

import dataclasses
import json
import pathlib
import time

import jax
import numpy as np

from rgen_jax.demos import hdf5
from rgen_jax.pipeline import runtime
from rgen_jax.pipeline.config import Run, net_config
from rgen_jax.pipeline.steps import bc_config, render_images, write_json
from rgen_jax.policy import bc, checkpoint, e2e, evaluation
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets


def collect_variant(run: Run, task, variant: str, log=print) -> list[dict]:
    """The e2e dataset of `variant` (read back when its file exists, else collected)."""
    cfg = run.cfg
    path = run.root / "e2e" / f"{variant}.hdf5"
    if path.exists():
        log(f"[distill_e2e] {path} exists, read back")
        return hdf5.read_demos(path)[0]
    if variant in hsp_lib.FINETUNED_VARIANTS and not runtime.fine_tuned_parts(run)["residual"]:
        raise RuntimeError(f"e2e data of {variant} needs fine-tuned skills: run the finetune "
                           f"step first (no {run.models / 'residual'})")  # fmt: skip
    hcfg = dataclasses.replace(hsp_lib.HSPConfig(), connect_osc=True, action_noise=cfg.e2e_noise)
    policy, models = runtime.load_policy(run, task, hcfg)
    md = hsp_lib.mode(**hsp_lib.VARIANTS[variant])
    horizon = cfg.horizon or task.horizon

    @jax.jit
    def rollout(keys):
        return policy.rollout(models, md, keys, horizon, trajectory=True)[4]

    demos, attempts, successes, wall = e2e.collect(
        rollout, cfg.e2e_num, cfg.e2e_batch, cfg.seed, cfg.e2e_max_attempts,
        log=lambda s: log(f"[distill_e2e] {variant}: {s}"),
    )  # fmt: skip
    if not demos:
        raise RuntimeError(f"{variant} succeeded in none of {attempts} episodes: no e2e data")
    env_args = {
        "task": task.name,
        "variant": cfg.variant,
        "horizon": horizon,
        "source_policy": variant,
        "generation": {
            "mode": "e2e",
            "attempts": attempts,
            "successes": successes,
            "kept": len(demos),
            "action_noise": cfg.e2e_noise,
            "seed": cfg.seed,
            "wall_s": round(wall, 1),
        },  # fmt: skip
    }
    hdf5.write_demos(path, demos, env_args)
    log(f"[distill_e2e] wrote {path}: {len(demos)} trajectories from {attempts} episodes")
    return demos


def train_variant(run: Run, task, variant: str, demos: list[dict], log=print) -> None:
    """BC of one end-to-end policy on `demos` into models/e2e_<variant>."""
    cfg = run.cfg
    ncfg = net_config(cfg, task)
    if ncfg.cameras:
        render_images(task.make_env(), demos)
    samples = e2e.skill_samples(demos, ncfg.cameras + ncfg.lowdim)
    steps = cfg.e2e_steps or cfg.bc_steps
    bcfg = bc_config(cfg, steps, cfg.seed, bool(ncfg.cameras), cfg.bc_val_fraction)
    train_set, val_set = bc.split_by_demo(samples, bcfg.val_fraction, np.random.default_rng(0))
    model = bc.make_model(nets.SKILL, ncfg, train_set, cfg.seed)
    name = f"e2e/{variant}"
    log(f"[distill_e2e] {name}: {len(train_set['demo'])} samples ({steps} steps)")
    model, history = bc.train(
        model, bc.make_loss(nets.SKILL, ncfg), train_set, val_set, bcfg,
        log=lambda s: log(f"[distill_e2e] {name} {s}"),
    )  # fmt: skip
    out = run.models / f"e2e_{variant}"
    tmp = out.with_name(f".{out.name}.tmp")
    checkpoint.save_stage_models(tmp, [model], {"obs": cfg.obs, "task": cfg.task,
                                                "e2e_source": variant})  # fmt: skip
    tmp.rename(out)
    write_json(run.root / "e2e" / f"history_{variant}.json", history)


_ROLLOUTS: dict = {}


def evaluate_variant(run: Run, task, variant: str, episodes: int | None = None,
                     seeds: list[int] | None = None, batch: int | None = None) -> dict:  # fmt: skip
    """Success of models/e2e_<variant> alone over `episodes` per seed (default: the run's
    evaluation sizes), `batch` environments per jitted call; episode keys as the hybrid
    evaluation's (`evaluation.episode_keys`)."""
    cfg = run.cfg
    episodes, seeds = episodes or cfg.eval_episodes, list(seeds or cfg.eval_seeds)
    batch = batch or cfg.eval_batch
    graphdef, stacked, ncfg, _ = checkpoint.load_stage_models(run.models / f"e2e_{variant}")
    cams = task.cameras if ncfg.cameras else ()
    task.env_config = dataclasses.replace(task.env_config, cameras=cams, terminate_on_success=False)
    horizon = cfg.horizon or task.horizon
    # One program per task, environment settings, network and horizon in a process (train.py's
    # step and evaluate.py's e2e variants), whatever the checkpoint's values.
    key = (task.name, task.variant, str(task.scene), task.contact_deviations, task.env_config,
           graphdef, ncfg, horizon)  # fmt: skip
    if key not in _ROLLOUTS:
        _ROLLOUTS[key] = e2e.make_rollout(task.make_env(), graphdef, ncfg, horizon)
    rollout = _ROLLOUTS[key]
    state = jax.tree.map(lambda x: x[0], stacked)
    per_seed, steps, unstable, total = [], [], 0, 0
    for seed in seeds:
        ok, n_steps, bad = [], [], []
        for start in range(0, episodes, batch):
            keys = evaluation.episode_keys(seed, start, min(batch, episodes - start))
            s, t, u = jax.device_get(rollout(state, keys))
            ok.append(s), n_steps.append(t), bad.append(u)
        ok, n_steps, bad = map(np.concatenate, (ok, n_steps, bad))
        per_seed.append(float(ok.mean()))
        steps += n_steps[ok].tolist()
        unstable += int(bad.sum())
        total += int(ok.sum())
    n = episodes * len(seeds)
    lo, hi = evaluation.wilson_interval(total, n)
    return {"success": float(np.mean(per_seed)), "ci95": [lo, hi], "episodes": n,
            "per_seed": per_seed, "mean_steps_success": float(np.mean(steps)) if steps else None,
            "unstable": unstable}  # fmt: skip


def write_results(results: dict, out_dir, meta: dict) -> None:
    """e2e results as results.md (a table) and results.json ({"meta", "results"})."""
    out_dir = pathlib.Path(out_dir)
    lines = [f"# {meta['task']} {meta['variant']}: end-to-end distillation (no planner)", "",
             "| data from | success % | 95 % CI | episodes | mean steps (success) | unstable |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for v, r in results.items():
        steps = "-" if r["mean_steps_success"] is None else f"{r['mean_steps_success']:.0f}"
        lines.append(
            f"| {v} | {100 * r['success']:.2f} | {100 * r['ci95'][0]:.1f}-"
            f"{100 * r['ci95'][1]:.1f} | {r['episodes']} | {steps} | {r['unstable']} |"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.md").write_text("\n".join(lines) + "\n")
    write_json(out_dir / "results.json", {"meta": meta, "results": results})


def step_distill_e2e(run: Run, task, log=print) -> dict | None:
    """The whole step; returns the results ({variant: metrics}), None when they exist."""
    cfg = run.cfg
    out = run.root / "e2e" / "results.json"
    if out.exists():
        log(f"[distill_e2e] {out} exists, skipped")
        return None
    t0, results = time.perf_counter(), {}
    for variant in cfg.e2e_variants:
        if not (run.models / f"e2e_{variant}").exists():
            demos = collect_variant(run, task, variant, log)
            train_variant(run, task, variant, demos, log)
        results[variant] = evaluate_variant(run, task, variant)
        r = results[variant]
        log(f"[distill_e2e] e2e from {variant}: success {100 * r['success']:.1f} % "
            f"({r['episodes']} episodes)")  # fmt: skip
    write_results(results, run.root / "e2e", meta(run, time.perf_counter() - t0))
    log(json.dumps(results))
    return results


def meta(run: Run, wall_s: float) -> dict:
    """The results' header: task, reset range, observations, device, date, wall time."""
    cfg = run.cfg
    return {"task": cfg.task, "variant": cfg.variant, "obs": cfg.obs,
            "device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d"),
            "wall_s": round(wall_s, 1)}  # fmt: skip
