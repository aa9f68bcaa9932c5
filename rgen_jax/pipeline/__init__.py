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
  runs/<task>/e2e/<variant>.hdf5     end-to-end distillation (`--steps distill_e2e`): the
  runs/<task>/models/e2e_<variant>/  variant's OSC trajectories, the policy learnt from them,
  runs/<task>/e2e/results.{md,json}  and its planner-free evaluation
"""

from rgen_jax.pipeline.config import (
    IMAGE_LOWDIM,
    PRESET_STEPS,
    PRESETS,
    STATE_LOWDIM,
    PipelineConfig,
    Run,
    distill_stage_ids,
    finetune_stage_ids,
    load_config,
    net_config,
    refine_stage_ids,
    resolve,
    rl_configs,
    term_stage_ids,
)
from rgen_jax.pipeline.distill_e2e import step_distill_e2e
from rgen_jax.pipeline.runtime import fine_tuned_parts, load_models, load_policy, shared_rollout
from rgen_jax.pipeline.steps import (
    render_images,
    skill_budgets,
    step_distill,
    step_evaluate,
    step_finetune,
    step_generate,
    step_source,
    step_terms,
    step_train,
)

__all__ = [
    "IMAGE_LOWDIM", "PRESET_STEPS", "PRESETS", "STATE_LOWDIM", "PipelineConfig", "Run",
    "distill_stage_ids",
    "fine_tuned_parts", "finetune_stage_ids", "load_config", "load_models", "load_policy",
    "net_config", "refine_stage_ids", "render_images", "resolve", "rl_configs", "shared_rollout",
    "skill_budgets", "step_distill", "step_distill_e2e", "step_evaluate", "step_finetune",
    "step_generate", "step_source", "step_terms", "step_train", "term_stage_ids",
]  # fmt: skip
