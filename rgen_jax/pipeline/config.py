"""The pipeline's settings (`PipelineConfig`, presets, validation), its run directory and
the per-task choice of fine-tuned stages (the paper's Table 6 by default)."""

import dataclasses
import json
import pathlib
import shutil

from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import drq, finetune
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
    e2e_variants: hybrid variants whose successful episodes the end-to-end distillation
      (`--steps distill_e2e`) learns from, one policy each (paper, Table 3: ReinforceGen-Priv
      and HSP-Priv).
    e2e_num: successful trajectories per variant (paper: 3000).
    e2e_batch, e2e_max_attempts: episodes per jitted rollout batch, and the most episodes tried.
    e2e_noise: Gaussian noise on the executed OSC actions while collecting (paper: 0.01).
    e2e_steps: behaviour-cloning steps of each end-to-end policy (0: bc_steps).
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
    e2e_variants: tuple[str, ...] = ("reinforcegen_priv", "hsp_priv")
    e2e_num: int = 3000
    e2e_batch: int = 1024
    e2e_max_attempts: int = 20_000
    e2e_noise: float = 0.01
    e2e_steps: int = 0
    seed: int = 0


PRESETS = {
    "paper": {},
    # Tiny sizes for a 2-core CPU (state observations, D0 resets). By default the smoke preset
    # runs the behaviour-cloning chain (`PRESET_STEPS`; cold, the compiles are half of its 8.5
    # minutes) and evaluates HSP-Priv and HSP; `--steps all` adds the fine-tuning steps at the
    # sizes below (residual RL compiles programs of its own).
    "smoke": dict(
        n_source=2,
        variant="D0",
        # One batch of 16 attempts (at D0 they all succeed): with 4 demos the thread skill
        # never threaded in its rollouts, with 16 it threads in some.
        num_generate=16,
        gen_batch=16,
        max_attempts=64,
        obs="state",
        hidden=(64, 64),
        # 6000 steps: HSP-Priv threads in 4 of 16 D0 episodes (two BC seeds); at 2000 in 0
        # of 16, the thread skill reaching the ring but not within the 1.2 cm of the check.
        bc_steps=6000,
        bc_batch=64,
        bc_lr=1e-3,
        # Input noise keeps the skill models from memorising the generation's action noise,
        # which is larger than the motion of the slow phases.
        bc_obs_noise=0.5,
        bc_val_fraction=0.0,
        # The teacher's and the learned predictor's one plan per stage: on a CPU a planner call
        # costs seconds, and HSP + Replan with a model trained this briefly replans often (two
        # episodes each took over 20 minutes).
        variants=("hsp_priv", "hsp"),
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
        eval_episodes=6,  # per variant, both variants in one batch
        eval_seeds=(0,),
        eval_batch=12,
        horizon=300,  # generated Threading D0 demos take about 270 steps
        videos=1,
        e2e_variants=("hsp_priv",),
        e2e_num=2,
        e2e_batch=8,
        e2e_max_attempts=16,
        e2e_steps=500,
    ),
}

# The train.py steps a preset runs when `--steps` is not given (every step otherwise).
PRESET_STEPS = {"smoke": ("source", "generate", "train", "evaluate")}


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
                "term_steps", "e2e_num", "e2e_batch", "e2e_max_attempts")  # fmt: skip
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
    bad = [v for v in cfg.e2e_variants if v not in hsp_lib.VARIANTS]
    if bad or not cfg.e2e_variants:
        raise ValueError(f"e2e_variants must name variants of {sorted(hsp_lib.VARIANTS)}, "
                         f"got {list(cfg.e2e_variants)}")  # fmt: skip
    if not cfg.e2e_noise >= 0 or cfg.e2e_steps < 0:
        raise ValueError(f"e2e_noise and e2e_steps must be >= 0, got {cfg.e2e_noise}, "
                         f"{cfg.e2e_steps}")  # fmt: skip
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
        created = not self.root.exists()
        tmp = path.with_name("config.json.tmp")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(mine, indent=2))
            tmp.replace(path)
        except OSError:  # no space or permission: leave nothing behind
            tmp.unlink(missing_ok=True)
            if created:
                shutil.rmtree(self.root, ignore_errors=True)
            raise


def load_config(root: str | pathlib.Path) -> PipelineConfig:
    path = pathlib.Path(root) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"{root} is not a run directory (no config.json)")
    raw = json.loads(path.read_text())
    fields = {f.name for f in dataclasses.fields(PipelineConfig)}
    return PipelineConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in fields}
    )


def net_config(cfg: PipelineConfig, task) -> nets.NetConfig:
    if cfg.obs == "state":
        return nets.NetConfig(cameras=(), lowdim=STATE_LOWDIM, hidden=cfg.hidden)
    cams = tuple(f"{c}_image" for c in task.cameras)
    return nets.NetConfig(cameras=cams, lowdim=IMAGE_LOWDIM, hidden=cfg.hidden)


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
