"""Process-level behaviour of `import rgen_jax`, each case in a fresh interpreter: MJX's CPU
XLA flag reaches library users (set before JAX's backend starts, or a warning where it started
without it), and mujoco-mjx's Warp import failure stays out of the output."""

import os
import subprocess
import sys

import pytest

from rgen_jax import platform


def _python(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    return subprocess.run(
        [sys.executable, "-W", "always", "-c", code], env=env, capture_output=True, text=True,
        timeout=120, check=True,
    )  # fmt: skip


def _needed() -> bool:
    return (
        _python(
            "from rgen_jax import platform; import os; os.environ.pop('XLA_FLAGS', None); "
            "print(platform._cpu_flag_needed())"
        ).stdout.strip()
        == "True"
    )


def test_importing_rgen_jax_sets_the_cpu_flag_before_jax_starts():
    out = _python(
        "import jax, rgen_jax, os; jax.numpy.zeros(1); print(os.environ.get('XLA_FLAGS'))"
    )
    if not _needed():
        pytest.skip("this jaxlib (>= 0.11) or a CUDA plugin does not take the flag")
    assert platform._CPU_FLAG in out.stdout
    assert "RuntimeWarning" not in out.stderr


def test_importing_rgen_jax_after_jax_started_warns():
    if not _needed():
        pytest.skip("this jaxlib (>= 0.11) or a CUDA plugin does not take the flag")
    out = _python("import jax; jax.numpy.zeros(1); import rgen_jax")
    assert "RuntimeWarning" in out.stderr and platform._CPU_FLAG in out.stderr


def test_commands_do_not_print_mjxs_warp_import_failure():
    """mujoco-mjx prints 'Failed to import warp' where Warp is absent; rgen_jax runs MJX's JAX
    implementation, so no command shows the line."""
    out = _python("import sys; from rgen_jax.datagen import __main__ as m; m.main(['--help'])")
    assert out.stdout.startswith("usage: python -m rgen_jax.datagen")
    assert "Failed to import" not in out.stdout + out.stderr
