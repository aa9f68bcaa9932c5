"""The paper's ablations, each one function of a finished run directory that writes its table
(markdown and CSV) beside the paper's figures (`python -m rgen_jax.experiments NAME --run R`).

  skill_gain   Table 2: per fine-tuned stage, the skill's success and steps to complete from
               its start states before and after residual RL (the fine-tuning's own
               evaluations), averaged over the stages as the paper reports them.
  pose_noise   section 4.1's figure: a stage's success (HSP-Priv) against noise on the pose
               it starts from (App. E.1), by default Nut Assembly's second stage.
  replan       App. F.1: per-stage success with and without real-time replanning.
  learned_term App. F.2, Table 7: ReinforceGen with hand-crafted and learned terminations.
  distill_iterations  held-out initiation-pose error of BC and of each distillation iteration.
"""

from rgen_jax.experiments.compare import PAPER_LEARNED_TERM, learned_term, replan
from rgen_jax.experiments.distill_iterations import distill_iterations
from rgen_jax.experiments.pose_noise import pose_noise
from rgen_jax.experiments.skill_gain import PAPER_SKILL_GAIN, skill_gain

EXPERIMENTS = {"skill_gain": skill_gain, "pose_noise": pose_noise, "replan": replan,
               "learned_term": learned_term,
               "distill_iterations": distill_iterations}  # fmt: skip

__all__ = ["EXPERIMENTS", "PAPER_LEARNED_TERM", "PAPER_SKILL_GAIN", "distill_iterations",
           "learned_term",
           "pose_noise", "replan", "skill_gain"]  # fmt: skip
