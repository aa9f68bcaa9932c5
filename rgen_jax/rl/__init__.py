"""Residual RL fine-tuning of skill policies (the paper's section 4.2): the replay buffer
(`replay`), the residual DrQ-v2 agent (`drq`), the parallel training loop (`loop`), a stage's
skill as an environment with its start states (`skill`) and the resumable per-stage run
(`finetune`)."""
