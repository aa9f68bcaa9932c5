"""rgen-jax: ReinforceGen as a JAX/MJX vectorised trainer."""

from rgen_jax import platform as _platform

# MJX's CPU XLA flag, before JAX starts its backend (rgen_jax/platform.py).
_platform.configure_on_import()
