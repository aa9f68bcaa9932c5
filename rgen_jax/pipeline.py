"""The train.py pipeline: source demos -> skill-mode generation -> HSP training -> pose
distillation -> skill fine-tuning -> termination fine-tuning (-> skill fine-tuning again with
the new terminations) -> evaluation.

A run directory holds every artifact; each step is skipped when its artifact exists, and every
artifact is written under a temporary name and renamed, so a killed run resumes where it
stopped (generation also resumes inside the step, from its per-batch parts):

  runs/<task>/config.json            the resolved configuration
  runs/<task>/source.hdf5            scripted source demos (or a copy of --source)
  runs/<task>/generated.hdf5         skill-mode dataset (+ generated.stats.json)
  runs/<task>/models/<kind>/         orbax checkpoints: K stage models of each kind
  runs/<task>/models/history.json    BC loss curves (+ losses.png)
  runs/<task>/models/pose_distilled/ the distilled pose predictors (+ distill/report.json)
  runs/<task>/finetune/<stage>/      residual RL of one stage's skill: start states, training
                                     checkpoint, history.json, curves.png (`rl.finetune`)
  runs/<task>/models/residual/       the fine-tuned stages' residuals, for evaluation
  runs/<task>/models/success/        success predictors of the fine-tuned terminations, and
  runs/<task>/models/term_finetuned/ the termination classifiers trained on fine-tuned
                                     rollouts (+ terms/report.json)
  runs/<task>/refine/<stage>/        skill fine-tuning again with the new terminations, and
  runs/<task>/models/residual_refined/  its residuals (only where a fine-tuned skill's
                                     termination is fine-tuned, e.g. Three Piece Assembly)
  runs/<task>/eval/results.{md,csv,json}, eval/videos/*.gif
"""

import dataclasses
import json
import pathlib
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from rgen_jax import parallel
from rgen_jax.demos import hdf5
from rgen_jax.demos import source as src_lib
from rgen_jax.policy import bc, checkpoint, evaluation
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import distill, drq, finetune, skill, terms
from rgen_jax.rl import loop as rl_loop

STATE_LOWDIM, IMAGE_LOWDIM = nets.STATE_LOWDIM, nets.IMAGE_LOWDIM


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """Attributes (defaults: the paper's setting, for a GPU):
    task: registered task name.
    n_source: scripted source demos (paper: 10).
    source_variant: reset range of the source demos.
    variant: reset range of generation and evaluation (paper: D2).
    num_generate: skill-mode demos to generate (paper: 1000).
    gen_batch: generation attempts per jitted batch (paper preset: 2304, one batch yields about
      1000 Threading demos and fits an 80 GB H100; a task-scene step is latency-bound below
      about 4096 environments, so larger batches cost little more time per batch).
    max_attempts: generation gives up after this many attempts.
    action_noise: std of the noise generation adds to the normalised arm actions of each skill
      replay (MimicGen: 0.05). The recorded actions carry it, so with a handful of demos the
      skill models learn the noise instead of the motion.
    obs: "image" (84x84 cameras + proprioception, the paper) or "state" (privileged object
      state + proprioception; fast, for CPUs).
    hidden: trunk MLP widths of every model.
    bc_steps, bc_batch, bc_lr: behaviour-cloning schedule of every model.
    bc_obs_noise: Gaussian noise on the low-dimensional inputs while training, in units of each
      input's standard deviation (`bc.BCConfig.obs_noise`); 0 for none.
    bc_val_fraction: share of the generated demos held out for validation metrics (0: none,
      every demo trains).
    rl_stages: stages whose skill residual RL fine-tunes, by name; empty: the task's
      `finetune_skills` (the paper's Table 6); "all": every stage.
    rl_starts: the variant whose rollouts collect the skills' start states: "hsp_replan"
      (learned predictor with replanning, ReinforceGen) or "hsp_priv" (the privileged teacher,
      ReinforceGen-Priv).
    rl_steps: environment steps of fine-tuning per stage (paper: 2M).
    rl_envs: environments stepped together.
    rl_batch: samples per gradient update (paper: 256).
    rl_updates: gradient updates per iteration of `rl_envs` environment steps.
    rl_capacity: replay slots per environment (total transitions: rl_capacity * rl_envs; with
      image observations each holds two observations, 2 x 21 KB per 84x84 camera, so 200 slots
      of 1024 environments with Threading's three cameras take 26 GB).
    rl_seed_frames: environment steps before the first update (paper: 4000).
    rl_pool: start states collected per stage.
    rl_budget: step budget of a skill episode (0: twice the stage's longest generated skill).
    rl_hidden: actor and critic width (paper: 1024).
    rl_lr, rl_alpha: learning rate (paper: 1e-4) and residual penalty (paper: 5).
    rl_actor_delay: critic-only updates before the actor learns (`drq.DrQConfig.actor_delay`).
    rl_std_init, rl_std_final, rl_std_steps: exploration std schedule (environment steps).
    rl_chunk: iterations per jitted training call.
    rl_eval_every, rl_eval_envs: evaluation period (environment steps) and size.
    rl_refine_steps: environment steps of the second skill fine-tuning, with the fine-tuned
      terminations (0: rl_steps).
    record_slots: connect and skill steps each rollout episode records (reservoir samples,
      `HSP.rollout(record=...)`), the distillation's and the classifier's data.
    distill_episodes: rollout episodes per distillation iteration.
    distill_steps: gradient steps of each distillation iteration per stage.
    distill_stages: stages that get the second (DAgger) iteration; empty: the task's
      `distill_stages` (the paper's Table 6); "all": every stage; "none": no stage.
    distill_rollout: the student's rollout variant ("hsp_replan", the paper's, or "hsp").
    term_episodes: rollout episodes of the fine-tuned policy that train the success
      predictors and the termination classifiers.
    term_steps: gradient steps of each success predictor and classifier.
    term_stages: stages whose terminations are fine-tuned; empty: the task's
      `finetune_terms` (Table 6); "all"; "none".
    variants: HSP variants evaluated.
    eval_episodes, eval_seeds: evaluation size (episodes per variant and seed).
    eval_batch: environments per jitted evaluation batch, pooled over variants and seeds.
    horizon: evaluation horizon in control steps (0: the task's, e.g. 400 for Threading and
      Coffee, 500 for Nut Assembly).
    videos: rollout GIFs written per variant.
    seed: seed of every step.
    """

    task: str = "threading"
    n_source: int = 10
    source_variant: str = "D0"
    variant: str = "D2"
    num_generate: int = 1000
    gen_batch: int = 2304
    max_attempts: int = 200_000
    action_noise: float = 0.05
    obs: str = "image"
    hidden: tuple[int, ...] = (512, 512)
    bc_steps: int = 20_000
    bc_batch: int = 256
    bc_lr: float = 1e-4
    bc_obs_noise: float = 0.0
    bc_val_fraction: float = 0.1
    rl_stages: tuple[str, ...] = ()
    rl_starts: str = "hsp_replan"
    rl_steps: int = 2_000_000
    rl_envs: int = 1024
    rl_batch: int = 256
    rl_updates: int = 8
    rl_capacity: int = 200
    rl_seed_frames: int = 4000
    rl_pool: int = 2048
    rl_budget: int = 0
    rl_hidden: int = 1024
    rl_lr: float = 1e-4
    rl_alpha: float = 5.0
    rl_actor_delay: int = 1000
    rl_std_init: float = 0.2
    rl_std_final: float = 0.05
    rl_std_steps: int = 500_000
    rl_chunk: int = 50
    rl_eval_every: int = 100_000
    rl_eval_envs: int = 256
    rl_refine_steps: int = 0
    record_slots: int = 8
    distill_episodes: int = 1000
    distill_steps: int = 5000
    distill_stages: tuple[str, ...] = ()
    distill_rollout: str = "hsp_replan"
    term_episodes: int = 1000
    term_steps: int = 5000
    term_stages: tuple[str, ...] = ()
    variants: tuple[str, ...] = ("hsp_priv", "hsp", "hsp_replan", "reinforcegen_priv",
                                 "reinforcegen")  # fmt: skip
    eval_episodes: int = 500
    eval_seeds: tuple[int, ...] = (0, 1, 2)
    eval_batch: int = 1500
    horizon: int = 0
    videos: int = 2
    seed: int = 0


PRESETS = {
    "paper": {},
    # Tiny sizes: the whole pipeline on a 2-core CPU (state observations, D0 resets).
    "smoke": dict(
        n_source=2,
        variant="D0",
        # One batch of four attempts (at D0 they all succeed).
        num_generate=4,
        gen_batch=4,
        max_attempts=64,
        obs="state",
        hidden=(64, 64),
        bc_steps=2000,
        bc_batch=64,
        bc_lr=1e-3,
        # Four demos: every one trains, and input noise keeps the skill models from memorising
        # the generation's action noise, which is larger than the motion of the slow phases.
        bc_obs_noise=0.5,
        bc_val_fraction=0.0,
        # One episode per variant: on a CPU a planner call costs seconds, and HSP + Replan with a
        # model trained this briefly replans often (two episodes each took over 20 minutes).
        # Residual RL of the thread skill: 100 steps of 4 environments show every part running
        # (start states, training, checkpoints, the fine-tuned variants); a Threading step of 4
        # environments takes about 0.4 s on 2 cores, so learning needs a GPU.
        rl_steps=100,
        rl_envs=4,
        rl_batch=32,
        rl_updates=1,
        rl_capacity=50,
        rl_seed_frames=40,
        rl_pool=4,
        # The teacher plans the connect (one plan per stage): the learned predictor of so few
        # demos replans at most steps, seconds each on a CPU.
        rl_starts="hsp_priv",
        rl_budget=30,
        rl_hidden=64,
        rl_actor_delay=10,
        rl_std_steps=100,
        rl_chunk=25,
        rl_eval_every=100,
        rl_eval_envs=4,
        # One rollout batch per distillation iteration and for the terminations; the student
        # plans once per stage (replanning costs seconds per plan on a CPU).
        record_slots=8,
        distill_episodes=5,
        distill_steps=200,
        distill_rollout="hsp",
        term_episodes=5,
        term_steps=200,
        eval_episodes=1,
        eval_seeds=(0,),
        eval_batch=5,
        horizon=300,  # generated Threading D0 demos take about 270 steps
        videos=1,
    ),
}


def resolve(preset: str, overrides: dict) -> PipelineConfig:
    """The preset's config with `overrides` (field -> value, strings parsed to field types)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    fields = {f.name: f for f in dataclasses.fields(PipelineConfig)}
    values = dict(PRESETS[preset])
    base = PipelineConfig()
    for key, raw in overrides.items():
        if key not in fields:
            raise ValueError(f"unknown setting {key!r}; settings: {sorted(fields)}")
        default = getattr(base, key)
        try:
            if isinstance(default, tuple):
                items = [x for x in str(raw).split(",") if x]
                kind = type(default[0]) if default else str
                values[key] = tuple(kind(x) for x in items)
            elif isinstance(raw, str):
                values[key] = type(default)(raw)
            else:
                values[key] = raw
        except ValueError as err:
            raise ValueError(f"setting {key}={raw!r}: {err}") from err
    cfg = dataclasses.replace(base, **values)
    if cfg.obs not in ("image", "state"):
        raise ValueError(f"obs must be 'image' or 'state', got {cfg.obs!r}")
    bad = [v for v in cfg.variants if v not in hsp_lib.VARIANTS]
    if bad:
        raise ValueError(f"unknown variants {bad}; choose from {sorted(hsp_lib.VARIANTS)}")
    positive = ("n_source", "num_generate", "gen_batch", "max_attempts", "bc_steps", "bc_batch",
                "eval_episodes", "eval_batch", "rl_steps", "rl_envs", "rl_batch", "rl_capacity",
                "rl_pool", "rl_hidden", "rl_chunk", "rl_eval_every", "rl_eval_envs",
                "record_slots", "distill_episodes", "distill_steps", "term_episodes",
                "term_steps")  # fmt: skip
    for key in positive:
        if getattr(cfg, key) < 1:
            raise ValueError(f"{key} must be >= 1, got {getattr(cfg, key)}")
    if not cfg.action_noise >= 0:
        raise ValueError(f"action_noise must be >= 0, got {cfg.action_noise}")
    if not cfg.bc_obs_noise >= 0:
        raise ValueError(f"bc_obs_noise must be >= 0, got {cfg.bc_obs_noise}")
    if not 0 <= cfg.bc_val_fraction < 1:
        raise ValueError(f"bc_val_fraction must be in [0, 1), got {cfg.bc_val_fraction}")
    if not cfg.bc_lr > 0:
        raise ValueError(f"bc_lr must be > 0, got {cfg.bc_lr}")
    if not cfg.hidden or min(cfg.hidden) < 1:
        raise ValueError(f"hidden must be one or more widths >= 1, got {cfg.hidden}")
    if not cfg.variants or not cfg.eval_seeds:
        raise ValueError("variants and eval_seeds must each name at least one")
    if cfg.distill_rollout not in ("hsp_replan", "hsp"):
        raise ValueError(f"distill_rollout must be 'hsp_replan' or 'hsp', "
                         f"got {cfg.distill_rollout!r}")  # fmt: skip
    for key in ("rl_updates", "rl_seed_frames", "rl_budget", "rl_std_steps", "rl_actor_delay",
                "rl_refine_steps"):  # fmt: skip
        if getattr(cfg, key) < 0:
            raise ValueError(f"{key} must be >= 0, got {getattr(cfg, key)}")
    for key in ("rl_alpha", "rl_std_init", "rl_std_final"):
        if not getattr(cfg, key) >= 0:
            raise ValueError(f"{key} must be >= 0, got {getattr(cfg, key)}")
    if not cfg.rl_lr > 0:
        raise ValueError(f"rl_lr must be > 0, got {cfg.rl_lr}")
    if cfg.rl_starts not in ("hsp_replan", "hsp_priv"):
        raise ValueError(f"rl_starts must be 'hsp_replan' or 'hsp_priv', got {cfg.rl_starts!r}")
    if cfg.horizon < 0 or cfg.videos < 0:
        raise ValueError("horizon and videos must be >= 0 (horizon 0: the task's horizon)")
    return cfg


class Run:
    """The run directory of one pipeline configuration."""

    def __init__(self, root: str | pathlib.Path, cfg: PipelineConfig):
        self.root, self.cfg = pathlib.Path(root), cfg
        self.source = self.root / "source.hdf5"
        self.generated = self.root / "generated.hdf5"
        self.models = self.root / "models"
        self.eval = self.root / "eval"

    def write_config(self) -> None:
        """Store the resolved config; refuse a run directory made with another one."""
        path = self.root / "config.json"
        mine = dataclasses.asdict(self.cfg)
        if path.exists():
            # A setting the stored config lacks (added since) counts as its default.
            theirs = {**dataclasses.asdict(PipelineConfig()), **json.loads(path.read_text())}
            diff = sorted(k for k in mine if json.dumps(mine[k]) != json.dumps(theirs.get(k)))
            if diff:
                raise ValueError(
                    f"{self.root} was made with other settings ({', '.join(diff)}); "
                    "use another --run or delete it"
                )
            return
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name("config.json.tmp")
        tmp.write_text(json.dumps(mine, indent=2))
        tmp.replace(path)


def load_config(root: str | pathlib.Path) -> PipelineConfig:
    path = pathlib.Path(root) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"{root} is not a run directory (no config.json)")
    raw = json.loads(path.read_text())
    fields = {f.name for f in dataclasses.fields(PipelineConfig)}
    return PipelineConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in fields}
    )


# -- Steps ----------------------------------------------------------------------------------------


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


def net_config(cfg: PipelineConfig, task) -> nets.NetConfig:
    if cfg.obs == "state":
        return nets.NetConfig(cameras=(), lowdim=STATE_LOWDIM, hidden=cfg.hidden)
    cams = tuple(f"{c}_image" for c in task.cameras)
    return nets.NetConfig(cameras=cams, lowdim=IMAGE_LOWDIM, hidden=cfg.hidden)


def render_images(env, demos: list[dict], batch: int = 1024) -> None:
    """Fill each demo's obs with camera images rendered from its stored states (in place)."""
    nq = env.mj_model.nq
    render = jax.jit(jax.vmap(lambda q: env.renderer.render(env.posed(q))))
    for d in demos:
        qpos = np.asarray(d["states"])[:, :nq]
        imgs = {c: [] for c in env.renderer.cameras}
        for i in range(0, len(qpos), batch):
            out = jax.device_get(render(qpos[i : i + batch]))
            for c, parts in imgs.items():
                parts.append(np.asarray(out[c].rgb))
        for c, parts in imgs.items():
            d["obs"][f"{c}_image"] = np.concatenate(parts)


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
    bcfg = bc.BCConfig(steps=cfg.bc_steps, batch_size=cfg.bc_batch, lr=cfg.bc_lr, seed=cfg.seed,
                       log_every=max(1, min(500, cfg.bc_steps // 4)),
                       augment_pad=4 if ncfg.cameras else 0, obs_noise=cfg.bc_obs_noise,
                       val_fraction=cfg.bc_val_fraction)  # fmt: skip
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


def _stage_ids(task, setting: str, chosen: tuple[str, ...], default: tuple[str, ...]):
    names = [s.name for s in task.stages()]
    chosen = tuple(chosen) or default
    if chosen == ("all",):
        return list(range(len(names)))
    if chosen == ("none",):
        return []
    bad = [n for n in chosen if n not in names]
    if bad:
        raise ValueError(f"{setting} {bad} are not stages of {task.name} ({', '.join(names)}, "
                         "all or none)")  # fmt: skip
    return sorted(names.index(n) for n in chosen)


def finetune_stage_ids(cfg: PipelineConfig, task) -> list[int]:
    """Indices of the stages whose skill the finetune step trains (`rl_stages`)."""
    return _stage_ids(task, "rl_stages", cfg.rl_stages, task.finetune_skills)


def distill_stage_ids(cfg: PipelineConfig, task) -> list[int]:
    """Indices of the stages with second-iteration pose distillation (`distill_stages`)."""
    return _stage_ids(task, "distill_stages", cfg.distill_stages, task.distill_stages)


def term_stage_ids(cfg: PipelineConfig, task) -> list[int]:
    """Indices of the stages whose terminations are fine-tuned (`term_stages`)."""
    return _stage_ids(task, "term_stages", cfg.term_stages, task.finetune_terms)


def refine_stage_ids(cfg: PipelineConfig, task) -> list[int]:
    """Fine-tuned skills whose termination is fine-tuned too: trained again with it."""
    return sorted(set(finetune_stage_ids(cfg, task)) & set(term_stage_ids(cfg, task)))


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


def rl_configs(cfg: PipelineConfig, ncfg: nets.NetConfig):
    """(agent, loop, fine-tuning) configs of the finetune step."""
    agent = drq.DrQConfig(
        cameras=ncfg.cameras, lowdim=ncfg.lowdim, hidden=cfg.rl_hidden, lr=cfg.rl_lr,
        alpha=cfg.rl_alpha, augment_pad=4 if ncfg.cameras else 0, actor_delay=cfg.rl_actor_delay,
    )  # fmt: skip
    loop_cfg = rl_loop.LoopConfig(
        num_envs=cfg.rl_envs, batch_size=cfg.rl_batch, updates_per_step=cfg.rl_updates,
        capacity=cfg.rl_capacity, seed_frames=cfg.rl_seed_frames, std_init=cfg.rl_std_init,
        std_final=cfg.rl_std_final, std_steps=cfg.rl_std_steps, chunk=cfg.rl_chunk,
    )  # fmt: skip
    ft = finetune.FinetuneConfig(steps=cfg.rl_steps, eval_every=cfg.rl_eval_every,
                                 eval_envs=cfg.rl_eval_envs, seed=cfg.seed)  # fmt: skip
    return agent, loop_cfg, ft


def _skill_stats(policy: hsp_lib.HSP, models: hsp_lib.Models) -> list[tuple]:
    """Per stage, the BC skill's input statistics (the residual agent normalises with them)."""
    out = []
    for k in range(policy.n_stages):
        base = checkpoint.stage_model(policy.graphdefs[nets.SKILL], models.skill, k)
        out.append((base.in_mean[...], base.in_std[...]))
    return out


def _zero_residuals(cfg: PipelineConfig, policy: hsp_lib.HSP, models: hsp_lib.Models):
    """(agent, stacked deployed residuals): every stage's residual at initialisation, which
    is exactly zero (its actor's output layer is zero)."""
    agent_cfg = rl_configs(cfg, policy.net_config)[0]
    stats = _skill_stats(policy, models)
    residuals = []
    for k in range(policy.n_stages):
        agent, st = drq.make(agent_cfg, int(stats[k][0].shape[0]),
                             jax.random.PRNGKey(cfg.seed + k), *stats[k])  # fmt: skip
        residuals.append(drq.deployed(st))
    return agent, jax.tree.map(lambda *x: jnp.stack(x), *residuals)


def _stack_models(models: list) -> nnx.State:
    return jax.tree.map(lambda *x: jnp.stack(x), *[nnx.split(m)[1] for m in models])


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
    policy, rollout, batch = _shared_rollout(run, task, devices)[:3]
    models = load_models(run, policy)
    names = [s.name for s in task.stages()]
    agent_cfg, loop_cfg, ft_cfg = rl_configs(cfg, policy.net_config)
    if refine:
        ft_cfg = dataclasses.replace(ft_cfg, steps=cfg.rl_refine_steps or cfg.rl_steps)
    budgets = skill_budgets(run, task)
    stats = _skill_stats(policy, models)
    lowdim_size = int(stats[0][0].shape[0])
    if not refine:  # every stage starts with a zero residual
        policy.residual, zero = _zero_residuals(cfg, policy, models)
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
        _save_dir(done, lambda p, one=one: finetune.save_residuals(p, agent_cfg, lowdim_size, one))
    meta = {"stages": [names[k] for k in ids], "starts": cfg.rl_starts}
    _save_dir(out, lambda p: finetune.save_residuals(p, agent_cfg, lowdim_size, stacked(), meta))
    log(f"[{name}] wrote {out}")


def _bc_config(cfg: PipelineConfig, steps: int, seed: int, images: bool) -> bc.BCConfig:
    return bc.BCConfig(steps=steps, batch_size=cfg.bc_batch, lr=cfg.bc_lr, seed=seed,
                       log_every=max(1, min(500, steps // 4)), augment_pad=4 if images else 0,
                       obs_noise=cfg.bc_obs_noise, val_fraction=0.1)  # fmt: skip


def _write_json(path: pathlib.Path, obj) -> None:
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
    policy, rollout, batch = _shared_rollout(run, task, devices)[:3]
    models = load_models(run, policy)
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
            _bc_config(cfg, cfg.distill_steps, cfg.seed + k, images),
        )  # fmt: skip
        first.append(model)
    log(f"[distill] iteration 2: {cfg.distill_episodes} episodes with the student planning "
        f"({cfg.distill_rollout})")  # fmt: skip
    student = rollouts(hsp_lib.VARIANTS[cfg.distill_rollout], _stack_models(first),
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
                _bc_config(cfg, cfg.distill_steps, cfg.seed + 100 + k, images),
            )  # fmt: skip
            row["iteration_2"] = distill.pose_error(final[k], test)
        report[name] = row
        errs = " -> ".join(
            f"{key} {row[key]['pos_err_m']:.4f} m, {row[key]['rot_err_deg']:.2f} deg"
            for key in ("bc", "iteration_1", "iteration_2") if key in row
        )  # fmt: skip
        log(f"[distill] {name}: held-out pose error {errs}")
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    _write_json(run.root / "distill" / "report.json", report)
    meta = {"obs": cfg.obs, "task": cfg.task}
    _save_dir(out, lambda p: checkpoint.save_stage_models(p, final, meta))
    log(f"[distill] wrote {out}")


def step_terms(run: Run, task, devices: int | None = None, log=print) -> None:
    """Termination fine-tuning (`rl.terms`) from rollouts of the fine-tuned policy: success
    predictors for `term_stages`, and termination classifiers for every stage."""
    cfg = run.cfg
    out_p, out_c = run.models / "success", run.models / "term_finetuned"
    if out_p.exists() and out_c.exists():
        log(f"[terms] {out_p} and {out_c} exist, skipped")
        return
    policy, rollout, batch = _shared_rollout(run, task, devices)[:3]
    models = load_models(run, policy)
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
    template = _success_models(cfg, policy)
    predictors, classifiers, report = [], [], {}
    gd_term = policy.graphdefs[nets.TERM]
    images = bool(policy.net_config.cameras)
    for k, name in enumerate(names):
        row = {"fine_tuned": k in ids, "skill_samples": len(skills[k]["demo"])}
        model = template[k]
        labels = ends[k]["label"]
        if k in ids and 0 < labels.sum() < len(labels):
            model, _ = terms.train_success(
                ends[k], cfg.hidden, _bc_config(cfg, cfg.term_steps, cfg.seed + k, False)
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
                clf, skills[k], _bc_config(cfg, cfg.term_steps, cfg.seed + 200 + k, images)
            )
            row["classifier_val"] = hist[-1]
        classifiers.append(clf)
        report[name] = row
    on = [bool(report[n]["success_predictor"]) for n in names]
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    _write_json(run.root / "terms" / "report.json", report)
    meta = {"obs": cfg.obs, "task": cfg.task}
    _save_dir(out_c, lambda p: checkpoint.save_stage_models(p, classifiers, meta))
    _save_dir(out_p, lambda p: checkpoint.save_stage_models(p, predictors, {**meta, "on": on}))
    log(f"[terms] wrote {out_p}, {out_c}")


def _save_dir(path: pathlib.Path, save) -> None:
    """Write a checkpoint directory under a temporary name, then rename it."""
    tmp = path.with_name(f".{path.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    save(tmp)
    tmp.rename(path)


def _success_models(cfg: PipelineConfig, policy: hsp_lib.HSP) -> list[nets.HSPNet]:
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
        policy.residual, zero = _zero_residuals(run.cfg, policy, models)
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
        template = _success_models(run.cfg, policy)
        gd, success = nnx.split(template[0])[0], _stack_models(template)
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


def _shared_rollout(run: Run, task, devices, variants=None, episodes=None, seeds=None,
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
    if need and not fine_tuned_parts(run)["residual"]:
        raise RuntimeError(f"variants {', '.join(need)} need fine-tuned skills: run the finetune "
                           f"step first (no {run.models / 'residual'})")  # fmt: skip
    shared = _shared_rollout(run, task, devices, variants, episodes, seeds, batch)
    policy, rollout, batch, videos, mesh = shared
    models = load_models(run, policy)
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
