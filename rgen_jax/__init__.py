"""rgen-jax: ReinforceGen as a JAX/MJX vectorised trainer."""

import contextlib as _contextlib
import io as _io

from rgen_jax import platform as _platform

# MJX's CPU XLA flag, before JAX starts its backend (rgen_jax/platform.py).
_platform.configure_on_import()

# mujoco-mjx prints "Failed to import warp" (and mujoco_warp) on import where the optional Warp
# backend is not installed; rgen_jax runs MJX's JAX implementation only, so the lines say
# nothing to its users. Importing it here, once, keeps them out of every command's output.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401
