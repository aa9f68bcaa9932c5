"""Learning: behaviour cloning of the hybrid skill policy (more to come: RL fine-tuning)."""
