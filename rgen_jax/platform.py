"""Process-level JAX settings: MJX's CPU XLA flag, set before JAX initialises its backends.

Importing `rgen_jax` calls `configure_on_import`, so library users get the flag as the entry
points do; where JAX's backend already started without it, the import warns instead.
"""

import importlib.metadata
import importlib.util
import os
import warnings

_CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _cpu_flag_needed() -> bool:
    """Whether this process needs MJX's CPU flag and lacks it.

    On jaxlib < 0.11 XLA-CPU needs `--xla_cpu_use_fusion_emitters=false` for MJX (100x or more
    slower steps without it); newer XLA builds reject the flag as unknown, and a CUDA backend
    does not need it. So it applies only for jaxlib < 0.11 when no CUDA plugin will be used.
    """
    if _CPU_FLAG.split("=", maxsplit=1)[0] in os.environ.get("XLA_FLAGS", ""):
        return False
    try:
        major, minor = (int(x) for x in importlib.metadata.version("jaxlib").split(".")[:2])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return False
    platforms = os.environ.get("JAX_PLATFORMS", "")
    cuda = any(
        importlib.util.find_spec(m) is not None for m in ("jax_cuda12_plugin", "jax_cuda13_plugin")
    )
    return not ((major, minor) >= (0, 11) or (cuda and platforms != "cpu"))


def configure_cpu_flags() -> bool:
    """Add MJX's CPU XLA flag to XLA_FLAGS where it applies; returns whether it was added. XLA
    reads the variable when JAX starts its backend, so call this before any JAX computation."""
    if not _cpu_flag_needed():
        return False
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_CPU_FLAG}".strip()
    return True


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge  # noqa: PLC0415 (private; absent in some versions)

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def configure_on_import() -> None:
    """Set the CPU flag if JAX's backend has not started; warn if it started without it."""
    if not _cpu_flag_needed():
        return
    if _backends_started():
        warnings.warn(
            f"JAX started its CPU backend before rgen_jax was imported, without {_CPU_FLAG}: MJX "
            f"steps run 100x or more slower. Import rgen_jax before running any JAX code, or "
            f"set XLA_FLAGS={_CPU_FLAG} in the environment.",
            RuntimeWarning,
            stacklevel=3,
        )
        return
    configure_cpu_flags()
