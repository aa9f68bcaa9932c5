"""train.py's steps: each skipped when its artifact exists, each writing under temporary
names and renaming, so that a killed run resumes."""

import dataclasses
import json
import pathlib
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np

from rgen_jax.demos import hdf5
from rgen_jax.pipeline import runtime
from rgen_jax.pipeline.config import (
    PipelineConfig,
    Run,
    distill_stage_ids,
    finetune_stage_ids,
    net_config,
    refine_stage_ids,
    rl_configs,
    term_stage_ids,
)
from rgen_jax.policy import bc, checkpoint, evaluation
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import distill, drq, finetune, skill, terms
from rgen_jax.sim import render as render_lib


def step_source(run: Run, source: str | None, log=print) -> None:
    cfg = run.cfg
    if run.source.exists():
        log(f"[source] {run.source} exists, skipped")
        return
    if source is not None:
        hdf5.validate(source)
        tmp = run.source.with_name("source.hdf5.tmp")
        shutil.copyfile(source, tmp)
        tmp.replace(run.source)
        log(f"[source] copied {source}")
        return
    from rgen_jax.demos import collect  # noqa: PLC0415

    try:
        collect.collect_dataset(
            cfg.task, run.source, num=cfg.n_source, variant=cfg.source_variant,
            batch=min(16, max(cfg.n_source, 2)), seed=cfg.seed, cameras=False, log=log,
        )  # fmt: skip
    except (ValueError, FileExistsError, collect.CollectionIncomplete) as err:
        raise RuntimeError(f"source demo collection failed: {err}") from err


def step_generate(run: Run, devices: int | None = None, log=print) -> None:
    cfg = run.cfg
    if run.generated.exists():
        log(f"[generate] {run.generated} exists, skipped")
        return
    from rgen_jax.datagen import run as gen  # noqa: PLC0415

    try:
        gen.generate_dataset(
            cfg.task, run.source, run.generated, num=cfg.num_generate, variant=cfg.variant,
            mode="skill", batch=cfg.gen_batch, seed=cfg.seed, max_attempts=cfg.max_attempts,
            action_noise=cfg.action_noise, devices=devices, log=log,
        )  # fmt: skip
    except (ValueError, FileExistsError, gen.GenerationIncomplete) as err:
        raise RuntimeError(f"skill-mode generation failed: {err}") from err


def render_images(env, demos: list[dict], chunk: int = 1024) -> None:
    """Fill each demo's obs with camera images rendered from its stored states (in place)."""
    render = render_lib.StateRenderer(env, chunk=chunk)
    for d in demos:
        for c, rgb in render(d["states"]).items():
            d["obs"][f"{c}_image"] = rgb


def bc_config(cfg: PipelineConfig, steps: int, seed: int, images: bool,
               val_fraction: float = 0.1) -> bc.BCConfig:  # fmt: skip
    """The run's supervised-learning settings for `steps` steps (BC, distillation, the
    termination models): DrQ's random shift with images, the run's input noise."""
    return bc.BCConfig(steps=steps, batch_size=cfg.bc_batch, lr=cfg.bc_lr, seed=seed,
                       log_every=max(1, min(500, steps // 4)), augment_pad=4 if images else 0,
                       obs_noise=cfg.bc_obs_noise, val_fraction=val_fraction)  # fmt: skip


def step_train(run: Run, task, log=print) -> None:
    cfg = run.cfg
    kinds = (nets.POSE, nets.SKILL, nets.TERM)
    if all((run.models / k).exists() for k in kinds):
        log(f"[train] {run.models} exists, skipped")
        return
    demos, _ = hdf5.read_demos(run.generated)
    ncfg = net_config(cfg, task)
    if ncfg.cameras:
        env = task.make_env()
        log(f"[train] rendering {sum(len(d['actions']) for d in demos)} frames of {ncfg.cameras}")
        render_images(env, demos)
    per_stage = bc.stage_samples(demos, task.stages(), ncfg.cameras + ncfg.lowdim)
    hist_path = run.models / "history.json"
    histories = json.loads(hist_path.read_text()) if hist_path.exists() else {}
    bcfg = bc_config(cfg, cfg.bc_steps, cfg.seed, bool(ncfg.cameras), cfg.bc_val_fraction)
    run.models.mkdir(parents=True, exist_ok=True)
    for kind in kinds:
        if (run.models / kind).exists():
            log(f"[train] {kind} models exist, skipped")
            continue
        models = []
        for k, stage in enumerate(task.stages()):
            samples = per_stage[k][kind]
            rng = np.random.default_rng(cfg.seed + k)
            train_set, val_set = bc.split_by_demo(samples, bcfg.val_fraction, rng)
            pos_weight = 1.0
            if kind == nets.TERM:
                n_pos = max(int(train_set["label"].sum()), 1)
                pos_weight = float((len(train_set["label"]) - n_pos) / n_pos)
            model = bc.make_model(kind, ncfg, train_set, cfg.seed + k)
            name = f"{kind}/{stage.name}"
            log(f"[train] {name}: {len(train_set['demo'])} samples ({cfg.bc_steps} steps)")
            t0 = time.perf_counter()
            model, history = bc.train(
                model, bc.make_loss(kind, ncfg, pos_weight), train_set, val_set, bcfg,
                log=lambda s, name=name: log(f"[train] {name} {s}"),
            )  # fmt: skip
            histories[name] = history
            log(f"[train] {name}: {time.perf_counter() - t0:.1f} s")
            models.append(model)
        tmp = run.models / f".{kind}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        checkpoint.save_stage_models(tmp, models, {"obs": cfg.obs, "task": cfg.task})
        tmp.rename(run.models / kind)
        hist_tmp = hist_path.with_name("history.json.tmp")
        hist_tmp.write_text(json.dumps(histories, indent=2))
        hist_tmp.replace(hist_path)
    bc.plot_history(run.models / "losses.png", histories)


def skill_budgets(run: Run, task) -> list[int]:
    """Per stage, the RL episode budget: `rl_budget`, or twice the stage's longest skill
    segment in the generated data."""
    if run.cfg.rl_budget:
        return [run.cfg.rl_budget] * len(task.stages())
    demos, _ = hdf5.read_demos(run.generated)
    longest = [1] * len(task.stages())
    for d in demos:
        st, ph = np.asarray(d["skill_info"]["stage"]), np.asarray(d["skill_info"]["phase"])
        for k in range(len(longest)):
            longest[k] = max(longest[k], int(np.sum((st == k) & (ph == 1))))
    return [2 * n for n in longest]


def step_finetune(run: Run, task, devices: int | None = None, log=print, refine=False) -> None:
    """Residual RL of the chosen stages' skills, in stage order: each stage's start states
    come from HSP rollouts (`rl_starts`) that use the stages fine-tuned before it. With
    `refine`, the skills whose terminations were fine-tuned train again, from their
    fine-tuned residuals, with the new terminations (their reward and their episode ends)."""
    cfg = run.cfg
    name = "refine" if refine else "finetune"
    out = run.models / ("residual_refined" if refine else "residual")
    if out.exists():
        log(f"[{name}] {out} exists, skipped")
        return
    ids = refine_stage_ids(cfg, task) if refine else finetune_stage_ids(cfg, task)
    if refine and not ids:
        log(f"[{name}] no fine-tuned skill has a fine-tuned termination, skipped")
        return
    policy, rollout, batch = runtime.shared_rollout(run, task, devices)[:3]
    models = runtime.load_models(run, policy)
    names = [s.name for s in task.stages()]
    agent_cfg, loop_cfg, ft_cfg = rl_configs(cfg, policy.net_config)
    if refine:
        ft_cfg = dataclasses.replace(ft_cfg, steps=cfg.rl_refine_steps or cfg.rl_steps)
    budgets = skill_budgets(run, task)
    stats = runtime.skill_stats(policy, models)
    lowdim_size = int(stats[0][0].shape[0])
    if not refine:  # every stage starts with a zero residual
        policy.residual, zero = runtime.zero_residuals(cfg, policy, models)
        models = models.replace(residual=zero)
    residuals = [jax.tree.map(lambda x, k=k: x[k], models.residual) for k in range(len(names))]
    md = hsp_lib.mode(**{**hsp_lib.VARIANTS[cfg.rl_starts], "finetuned": True, "term_ft": refine})

    def stacked():
        return jax.tree.map(lambda *x: jnp.stack(x), *residuals)

    for k in ids:
        d = run.root / name / names[k]
        done = d / "residual"
        if done.exists():
            residuals[k] = jax.tree.map(lambda x: x[0], finetune.load_residuals(done)[1])
            log(f"[{name}] {names[k]}: {done} exists, skipped")
            continue
        d.mkdir(parents=True, exist_ok=True)
        if (d / "starts.npz").exists():
            starts = skill.load_starts(d / "starts.npz", policy)
        else:
            starts = skill.collect_starts(
                rollout, models.replace(residual=stacked()), md, k, cfg.rl_pool, batch,
                seed=cfg.seed, log=lambda s: log(f"[{name}] {s}"),
            )  # fmt: skip
            skill.save_starts(d / "starts.npz", starts)
        log(f"[{name}] {names[k]}: {len(starts)} start states, budget {budgets[k]} steps, "
            f"{ft_cfg.steps} environment steps in {cfg.rl_envs} environments")  # fmt: skip
        env = skill.skill_env(policy, models, k, starts, budgets[k], term_ft=refine)
        init_agent = None
        if refine:  # from the first fine-tuning's final agent (actor, critic, optimiser)
            init_agent = finetune.final_agent(run.root / "finetune" / names[k], env, agent_cfg,
                                              loop_cfg, lowdim_size, *stats[k])  # fmt: skip
        t0 = time.perf_counter()
        _, st, history = finetune.finetune_stage(
            env, agent_cfg, loop_cfg, dataclasses.replace(ft_cfg, seed=cfg.seed + k), d,
            lowdim_size, *stats[k], log=lambda s, n=names[k]: log(f"[{name}] {n} {s}"),
            init_agent=init_agent,
        )  # fmt: skip
        residuals[k] = drq.deployed(st)
        first, last = history[0], history[-1]
        log(f"[{name}] {names[k]}: success {first['success']:.1%} -> {last['success']:.1%} "
            f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
        one = jax.tree.map(lambda x: x[None], residuals[k])
        save = finetune.save_residuals
        runtime.save_dir(done, lambda p, one=one: save(p, agent_cfg, lowdim_size, one))
    meta = {"stages": [names[k] for k in ids], "starts": cfg.rl_starts}
    save = finetune.save_residuals
    runtime.save_dir(out, lambda p: save(p, agent_cfg, lowdim_size, stacked(), meta))
    log(f"[{name}] wrote {out}")


def write_json(path: pathlib.Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)


def step_distill(run: Run, task, devices: int | None = None, log=print) -> None:
    """Pose distillation (`rl.distill`): the first iteration on teacher rollouts for every
    stage, the second on the student's own rollouts for `distill_stages`; the pose error of
    the BC, first- and second-iteration predictors on held-out student rollouts goes to
    distill/report.json."""
    cfg = run.cfg
    out = run.models / "pose_distilled"
    if out.exists():
        log(f"[distill] {out} exists, skipped")
        return
    policy, rollout, batch = runtime.shared_rollout(run, task, devices)[:3]
    models = runtime.load_models(run, policy)
    names = [s.name for s in task.stages()]
    gd = policy.graphdefs[nets.POSE]
    images = bool(policy.net_config.cameras)
    bc_models = [checkpoint.stage_model(gd, models.pose, k) for k in range(len(names))]

    def rollouts(flags, pose, seed):
        h, recs = distill.collect(rollout, models.replace(pose=pose), flags,
                                  cfg.distill_episodes, batch, seed,
                                  log=lambda s: log(f"[distill] {s}"))  # fmt: skip
        return distill.record_samples(recs["connect"], len(names))

    t0 = time.perf_counter()
    log(f"[distill] iteration 1: {cfg.distill_episodes} episodes with the teacher planning")
    teacher = rollouts(hsp_lib.VARIANTS["hsp_priv"], models.pose, cfg.seed + 1000)
    first = []
    for k, name in enumerate(names):
        if not len(teacher[k]["demo"]):
            log(f"[distill] {name}: no connect steps recorded, the BC predictor stays")
            first.append(bc_models[k])
            continue
        log(f"[distill] {name}: {len(teacher[k]['demo'])} teacher-labelled samples")
        model, _ = distill.train_student(
            checkpoint.stage_model(gd, models.pose, k), teacher[k],
            bc_config(cfg, cfg.distill_steps, cfg.seed + k, images),
        )  # fmt: skip
        first.append(model)
    log(f"[distill] iteration 2: {cfg.distill_episodes} episodes with the student planning "
        f"({cfg.distill_rollout})")  # fmt: skip
    student = rollouts(hsp_lib.VARIANTS[cfg.distill_rollout], runtime.stack_models(first),
                       cfg.seed + 2000)  # fmt: skip
    # A fifth of the student's episodes (at least one) is held out for the report.
    held = np.arange(cfg.distill_episodes)[::5]
    second_ids = distill_stage_ids(cfg, task)
    final, report = list(first), {}
    for k, name in enumerate(names):
        train2, test = distill.split_episodes(student[k], held)
        row = {"teacher_samples": len(teacher[k]["demo"]), "student_samples": len(train2["demo"]),
               "held_out_samples": len(test["demo"]), "second_iteration": k in second_ids,
               "bc": distill.pose_error(bc_models[k], test),
               "iteration_1": distill.pose_error(first[k], test)}  # fmt: skip
        if k in second_ids and len(train2["demo"]):
            final[k], _ = distill.train_student(
                first[k], distill.concat(teacher[k], train2),
                bc_config(cfg, cfg.distill_steps, cfg.seed + 100 + k, images),
            )  # fmt: skip
            row["iteration_2"] = distill.pose_error(final[k], test)
        report[name] = row
        if row["held_out_samples"]:
            errs = " -> ".join(
                f"{key} {row[key]['pos_err_m']:.4f} m, {row[key]['rot_err_deg']:.2f} deg"
                for key in ("bc", "iteration_1", "iteration_2") if key in row
            )  # fmt: skip
            log(f"[distill] {name}: held-out pose error {errs}")
        else:
            log(f"[distill] {name}: no held-out episode reached this stage")
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    write_json(run.root / "distill" / "report.json", report)
    meta = {"obs": cfg.obs, "task": cfg.task}
    runtime.save_dir(out, lambda p: checkpoint.save_stage_models(p, final, meta))
    log(f"[distill] wrote {out}")


def step_terms(run: Run, task, devices: int | None = None, log=print) -> None:
    """Termination fine-tuning (`rl.terms`) from rollouts of the fine-tuned policy: success
    predictors for `term_stages`, and termination classifiers for every stage."""
    cfg = run.cfg
    out_p, out_c = run.models / "success", run.models / "term_finetuned"
    if out_p.exists() and out_c.exists():
        log(f"[terms] {out_p} and {out_c} exist, skipped")
        return
    policy, rollout, batch = runtime.shared_rollout(run, task, devices)[:3]
    models = runtime.load_models(run, policy)
    names = [s.name for s in task.stages()]
    ids = term_stage_ids(cfg, task)
    flags = {**hsp_lib.VARIANTS[cfg.rl_starts], "finetuned": True}
    t0 = time.perf_counter()
    log(f"[terms] {cfg.term_episodes} episodes of the fine-tuned policy ({cfg.rl_starts})")
    h, recs = distill.collect(rollout, models, flags, cfg.term_episodes, batch, cfg.seed + 3000,
                              log=lambda s: log(f"[terms] {s}"))  # fmt: skip
    ends = terms.success_samples(h, len(names))
    skills = distill.record_samples(recs["skill"], len(names))
    threshold = policy.config.reject_threshold
    template = runtime.success_models(cfg, policy)
    predictors, classifiers, report = [], [], {}
    gd_term = policy.graphdefs[nets.TERM]
    images = bool(policy.net_config.cameras)
    for k, name in enumerate(names):
        row = {"fine_tuned": k in ids, "skill_samples": len(skills[k]["demo"])}
        model = template[k]
        labels = ends[k]["label"]
        if k in ids and 0 < labels.sum() < len(labels):
            model, _ = terms.train_success(
                ends[k], cfg.hidden, bc_config(cfg, cfg.term_steps, cfg.seed + k, False)
            )
            p = np.asarray(jax.nn.sigmoid(jax.vmap(model)(jax.tree.map(
                jnp.asarray, ends[k]["obs"]))[:, 0]))  # fmt: skip
            row["rejection"] = terms.rejection_report(p, ends[k]["label"], threshold)
            log(f"[terms] {name}: success predictor on {len(p)} terminations: "
                f"{json.dumps(row['rejection'])}")  # fmt: skip
        elif k in ids:
            # Terminations all followed by failure (or all by success) say nothing about
            # which ones to reject: rejecting all of them would stall every episode here.
            why = f"its {len(labels)} terminations were all followed by " + (
                "success" if labels.all() else "failure")  # fmt: skip
            log(f"[terms] {name}: {why if len(labels) else 'no episode terminated it'}; "
                "its termination stays hand-crafted")  # fmt: skip
            row["fine_tuned"], row["skipped"] = False, why if len(labels) else "no terminations"
        predictors.append(model)
        row["success_predictor"] = row["fine_tuned"]
        clf = checkpoint.stage_model(gd_term, models.term, k)
        if len(skills[k]["demo"]) and len(np.unique(skills[k]["demo"])) > 1:
            clf, hist = terms.train_classifier(
                clf, skills[k], bc_config(cfg, cfg.term_steps, cfg.seed + 200 + k, images)
            )
            row["classifier_val"] = hist[-1]
        classifiers.append(clf)
        report[name] = row
    on = [bool(report[n]["success_predictor"]) for n in names]
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    write_json(run.root / "terms" / "report.json", report)
    meta = {"obs": cfg.obs, "task": cfg.task}
    runtime.save_dir(out_c, lambda p: checkpoint.save_stage_models(p, classifiers, meta))
    meta_p = {**meta, "on": on}
    runtime.save_dir(out_p, lambda p: checkpoint.save_stage_models(p, predictors, meta_p))
    log(f"[terms] wrote {out_p}, {out_c}")


def step_evaluate(run: Run, task, variants=None, episodes=None, seeds=None, out_dir=None,
                  force=False, devices=None, log=print, batch=None) -> dict | None:  # fmt: skip
    """Evaluate the run's policy; `batch` (default `eval_batch`) environments per jitted call,
    pooled over variants and seeds; with several devices it is rounded up to a multiple of
    them (episode keys do not depend on the batch: `evaluation.episode_keys`)."""
    cfg = run.cfg
    out = pathlib.Path(out_dir) if out_dir else run.eval
    if (out / "results.json").exists() and not force:
        log(f"[evaluate] {out / 'results.json'} exists, skipped")
        return None
    variants = list(variants or cfg.variants)
    episodes = episodes or cfg.eval_episodes
    seeds = list(seeds or cfg.eval_seeds)
    t0 = time.perf_counter()
    need = [v for v in variants if v in hsp_lib.FINETUNED_VARIANTS]
    if need and not runtime.fine_tuned_parts(run)["residual"]:
        raise RuntimeError(f"variants {', '.join(need)} need fine-tuned skills: run the finetune "
                           f"step first (no {run.models / 'residual'})")  # fmt: skip
    shared = runtime.shared_rollout(run, task, devices, variants, episodes, seeds, batch)
    policy, rollout, batch, videos, mesh = shared
    models = runtime.load_models(run, policy)
    horizon = cfg.horizon or task.horizon
    results, traces = evaluation.evaluate(
        policy, models, variants, episodes, seeds, batch, horizon,
        log=lambda s: log(f"[evaluate] {s}"), rollout=rollout, videos=videos,
    )  # fmt: skip
    meta = {"task": cfg.task, "variant": cfg.variant, "obs": cfg.obs, "horizon": horizon,
            "device": jax.devices()[0].device_kind, "devices": mesh.size, "batch": batch,
            "date": time.strftime("%Y-%m-%d"),
            "wall_s_with_compile": round(time.perf_counter() - t0, 1)}  # fmt: skip
    paths = evaluation.write_tables(results, out, meta)
    log((out / "results.md").read_text())
    if traces:
        from rgen_jax.sim import render as render_lib  # noqa: PLC0415

        renderer = render_lib.Renderer(task.model, task.cameras)
        evaluation.save_videos(policy.env, renderer, traces, out / "videos")
    log(f"[evaluate] wrote {', '.join(str(p) for p in paths.values())}")
    return results
