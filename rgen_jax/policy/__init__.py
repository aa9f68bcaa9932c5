"""The learned Hybrid Skill Policy: its networks (`networks`), behaviour cloning (`bc`), the
batched runtime of Algorithm 1 (`hsp`), orbax checkpoints (`checkpoint`) and batched
evaluation of the variants (`evaluation`)."""
