"""Test session setup: MJX-friendly XLA flags on CPU, persistent compile cache, shared envs."""

import os

# Must be set before JAX initialises its backends (rgen_jax/platform.py says why).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pathlib  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

from rgen_jax.sim import Env, EnvConfig  # noqa: E402
from tasks.common import box_scene  # noqa: E402

_CACHE = pathlib.Path(
    os.environ.get("RGEN_JAX_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture(scope="session")
def box_model():
    return box_scene()


@pytest.fixture(scope="session")
def env(box_model):
    """The box scene without cameras (physics tests)."""
    return Env(box_model, EnvConfig(cameras=(), horizon=1000), objects=("box",))


@pytest.fixture(scope="session")
def jit_step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="session")
def jit_reset(env):
    return jax.jit(env.reset)


def scripted_signals(task, signals, keys, length=None):
    """Run the task's scripted demonstrator from resets for `keys` (B, 2) over `length` steps
    (default: its horizon), as one `jit(vmap(scan))`; returns `signals(task, state)` per step
    (B, T, ...) and the unstable flags (B, T). The task's env_config should have no cameras and
    terminate_on_success off."""
    env = task.make_env()
    init_script, script_step = task.demonstrator()

    def episode(rng):
        rng_env, rng_script = jax.random.split(rng)
        state, script = env.reset(rng_env), init_script(rng_script)

        def body(carry, _):
            state, script = carry
            action, script = script_step(env, script, state)
            state = env.step(state, action)
            return (state, script), (signals(task, state), state.info["unstable"])

        return jax.lax.scan(body, (state, script), None, length=length or task.horizon)[1]

    return jax.device_get(jax.jit(jax.vmap(episode))(keys))


# The file that takes longest on a 2-core CI machine is collected first: `--dist loadfile` hands
# files out in collection order, so the smoke pipeline (test_train.py, most of the run) starts
# among the first instead of last, after every other file. pytest-xdist 3.5+ reorders files by
# their number of tests unless given `--no-loadscope-reorder` (3.8+; pyproject.toml's addopts):
# without it the smoke pipeline, five tests, started 11 minutes into a 32-minute run.
_FIRST = ("test_train.py",)


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: item.path.name not in _FIRST)  # stable: keeps the rest in order
