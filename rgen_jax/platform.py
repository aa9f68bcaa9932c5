"""Process-level JAX settings for entry points; call before JAX initialises its backends."""

import importlib.metadata
import importlib.util
import os

_CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def configure_cpu_flags() -> bool:
    """Add MJX's CPU XLA flag where it applies; returns whether it was added.

    On jaxlib < 0.11 XLA-CPU needs `--xla_cpu_use_fusion_emitters=false` for MJX (DESIGN.md,
    "Performance and tests"); newer XLA builds reject the flag as unknown, and a CUDA backend
    does not need it. So it is added only for jaxlib < 0.11 when no CUDA plugin will be used.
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
    if (major, minor) >= (0, 11) or (cuda and platforms != "cpu"):
        return False
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_CPU_FLAG}".strip()
    return True
