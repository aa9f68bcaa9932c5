"""rgen-jax: ReinforceGen as a JAX/MJX vectorised trainer."""
