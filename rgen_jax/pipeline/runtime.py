"""The policy of a run directory rebuilt from its checkpoints, and the one compiled rollout
that every step shares within a process."""

import dataclasses
import pathlib
import shutil

import jax
import jax.numpy as jnp
from flax import nnx

from rgen_jax import parallel
from rgen_jax.demos import hdf5
from rgen_jax.demos import source as src_lib
from rgen_jax.pipeline.config import PipelineConfig, Run, rl_configs
from rgen_jax.policy import checkpoint, evaluation
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import drq, finetune, terms


def skill_stats(policy: hsp_lib.HSP, models: hsp_lib.Models) -> list[tuple]:
    """Per stage, the BC skill's input statistics (the residual agent normalises with them)."""
    out = []
    for k in range(policy.n_stages):
        base = checkpoint.stage_model(policy.graphdefs[nets.SKILL], models.skill, k)
        out.append((base.in_mean[...], base.in_std[...]))
    return out


def zero_residuals(cfg: PipelineConfig, policy: hsp_lib.HSP, models: hsp_lib.Models):
    """(agent, stacked deployed residuals): every stage's residual at initialisation, which
    is exactly zero (its actor's output layer is zero)."""
    agent_cfg = rl_configs(cfg, policy.net_config)[0]
    stats = skill_stats(policy, models)
    residuals = []
    for k in range(policy.n_stages):
        agent, st = drq.make(agent_cfg, int(stats[k][0].shape[0]),
                             jax.random.PRNGKey(cfg.seed + k), *stats[k])  # fmt: skip
        residuals.append(drq.deployed(st))
    return agent, jax.tree.map(lambda *x: jnp.stack(x), *residuals)


def stack_models(models: list) -> nnx.State:
    return jax.tree.map(lambda *x: jnp.stack(x), *[nnx.split(m)[1] for m in models])


def save_dir(path: pathlib.Path, save) -> None:
    """Write a checkpoint directory under a temporary name, then rename it."""
    tmp = path.with_name(f".{path.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    save(tmp)
    tmp.rename(path)


def success_models(cfg: PipelineConfig, policy: hsp_lib.HSP) -> list[nets.HSPNet]:
    """Untrained success predictors, one per stage (their architecture and input size)."""
    size = jax.eval_shape(lambda k: policy.env.reset(k).obs, jax.random.PRNGKey(0))
    size = hsp_lib.state_size(size)
    scfg = terms.success_config(cfg.hidden)
    return [nets.HSPNet(nets.TERM, scfg, size, nnx.Rngs(cfg.seed + k))
            for k in range(policy.n_stages)]  # fmt: skip


def load_models(run: Run, policy: hsp_lib.HSP) -> hsp_lib.Models:
    """The run's checkpointed models for `policy` (from `load_policy`), every part present:
    the steps not run yet stand in with neutral parts (zero residuals, the BC pose predictor
    and termination classifier, success predictors switched off), so that every step and the
    evaluation run one compiled rollout. The residuals are the refined ones where the refine
    step wrote them."""
    states = {k: checkpoint.load_stage_models(run.models / k)[1] for k in (nets.POSE, nets.SKILL,
                                                                          nets.TERM)}  # fmt: skip
    models = hsp_lib.Models(pose=states["pose"], skill=states["skill"], term=states["term"])
    for name in ("residual_refined", "residual"):
        if (run.models / name).exists():
            agent, stacked, _ = finetune.load_residuals(run.models / name)
            policy.residual = agent
            models = models.replace(residual=stacked)
            break
    else:
        policy.residual, zero = zero_residuals(run.cfg, policy, models)
        models = models.replace(residual=zero)
    pose_ft, term_ft = models.pose, models.term
    if (run.models / "pose_distilled").exists():
        pose_ft = checkpoint.load_stage_models(run.models / "pose_distilled")[1]
    if (run.models / "term_finetuned").exists():
        term_ft = checkpoint.load_stage_models(run.models / "term_finetuned")[1]
    if (run.models / "success").exists():
        gd, success, _, meta = checkpoint.load_stage_models(run.models / "success")
        on = meta["on"]
    else:
        template = success_models(run.cfg, policy)
        gd, success = nnx.split(template[0])[0], stack_models(template)
        on = [False] * policy.n_stages
    policy.graphdefs[nets.SUCCESS] = gd
    return models.replace(pose_ft=pose_ft, term_ft=term_ft, success=success,
                          success_on=jnp.asarray(on, bool))  # fmt: skip


def fine_tuned_parts(run: Run) -> dict[str, bool]:
    """Which fine-tuning steps have written their models."""
    return {"residual": (run.models / "residual").exists(),
            "pose_distilled": (run.models / "pose_distilled").exists(),
            "success": (run.models / "success").exists()}  # fmt: skip


# Per process, the policy and compiled rollout of a run directory: every step that rolls the
# policy out (distillation, start states, terminations) runs the program that the evaluation
# step then runs.
_ROLLOUTS: dict[tuple, tuple] = {}


def shared_rollout(run: Run, task, devices, variants=None, episodes=None, seeds=None,
                    batch=None):  # fmt: skip
    """(policy, rollout, batch, videos, mesh) of an evaluation of `variants` x `seeds` x
    `episodes` (default: the run's), the same objects for the same run and shape within a
    process."""
    cfg = run.cfg
    variants = list(variants or cfg.variants)
    episodes = episodes or cfg.eval_episodes
    seeds = list(seeds or cfg.eval_seeds)
    mesh = parallel.make_mesh(devices)
    jobs = len(variants) * len(seeds) * episodes
    batch = -(-min(batch or cfg.eval_batch, jobs) // mesh.size) * mesh.size
    videos = min(cfg.videos, episodes, batch // mesh.size // len(variants))
    trace = videos * len(variants)
    horizon = cfg.horizon or task.horizon
    key = (str(run.root.resolve()), horizon, trace, mesh.size, cfg.record_slots)
    if key not in _ROLLOUTS:
        policy, _ = load_policy(run, task)
        rollout = evaluation.make_rollout(
            policy, horizon, trace=trace, mesh=mesh, progress_every=max(1, horizon // 8),
            record=cfg.record_slots,
        )  # fmt: skip
        _ROLLOUTS[key] = (policy, rollout)
    return (*_ROLLOUTS[key], batch, videos, mesh)


def load_policy(run: Run, task, hsp_config=hsp_lib.HSPConfig()):
    """(HSP, Models) rebuilt from the run directory alone (checkpoints + source demos), with
    every fine-tuned part the run has (`load_models`)."""
    cfg = run.cfg
    graphdefs, ncfg = {}, None
    for kind in (nets.POSE, nets.SKILL, nets.TERM):
        graphdefs[kind], _, ncfg, meta = checkpoint.load_stage_models(run.models / kind)
        if meta["n_stages"] != len(task.stages()):
            raise ValueError(f"{run.models / kind} has {meta['n_stages']} stages, task has "
                             f"{len(task.stages())}")  # fmt: skip
    demos, _ = hdf5.read_demos(run.source)
    cams = task.cameras if ncfg.cameras else ()
    task.env_config = dataclasses.replace(task.env_config, cameras=cams, terminate_on_success=False)
    sources = src_lib.task_sources(task, demos, cfg.seed, skill_only=True)
    policy = hsp_lib.HSP(task, task.make_env(), sources, graphdefs, ncfg, hsp_config)
    return policy, load_models(run, policy)
