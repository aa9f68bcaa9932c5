"""Test session setup: MJX-friendly XLA flags on CPU, persistent compile cache, shared envs."""

import os

# Must be set before JAX initialises its backends (rgen_jax/platform.py says why).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import fcntl  # noqa: E402
import pathlib  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

from rgen_jax.demos import collect  # noqa: E402
from rgen_jax.sim import Env, EnvConfig  # noqa: E402
from rgen_jax.sim.wrappers import batched_scan  # noqa: E402
from tasks.common import box_scene  # noqa: E402

_CACHE = pathlib.Path(
    os.environ.get("RGEN_JAX_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
# Every command (train.py, evaluate.py, `python -m rgen_jax.datagen`, ...) sets full-precision
# matmuls before it compiles; the tests compile under the same setting from the start, so that
# a command a test runs in this process leaves the setting as it was and the two workers'
# programs stay identical for the persistent cache to share.
jax.config.update("jax_default_matmul_precision", "highest")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Tests marked `fast_compile` spend far longer compiling their programs than running them
    (a few steps of a scene): they compile with `jax_disable_most_optimizations` (XLA's LLVM
    backend at -O0: about half the compile time, a physics step 2-4x slower to run). The others
    compile as users' programs do. Set here, before the test's fixtures, since a fixture compiles
    under the first test that asks for it; the environment variable carries the setting to the
    commands a test starts. JAX's in-memory cache ignores the setting (a program compiled earlier
    in the process stays as it was compiled); the persistent cache keys on it."""
    fast = item.get_closest_marker("fast_compile") is not None
    jax.config.update("jax_disable_most_optimizations", fast)
    os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = str(int(fast))


@pytest.fixture(scope="session")
def box_model():
    return box_scene()


@pytest.fixture(scope="session")
def env(box_model):
    """The box scene without cameras (physics tests)."""
    return Env(box_model, EnvConfig(cameras=(), horizon=1000), objects=("box",))


@pytest.fixture(scope="session")
def threading_d0_source(tmp_path_factory, request):
    """Two scripted Threading D0 source demos (no cameras, seed 0), collected once per test run
    by `collect_dataset`: the first xdist worker to ask collects them under a file lock, the
    others wait and read the same file (the collection compiles for about two minutes)."""
    base = tmp_path_factory.getbasetemp()
    # An xdist worker's base directory lies in one directory per run, shared by its workers.
    root = base.parent if hasattr(request.config, "workerinput") else base
    path = root / "threading_d0_source.hdf5"
    with open(root / "threading_d0_source.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            collect.collect_dataset(
                "threading", path, num=2, variant="D0", batch=2, seed=0, cameras=False,
                log=lambda s: None,
            )  # fmt: skip
    return path


@pytest.fixture(scope="session")
def jit_step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="session")
def jit_reset(env):
    return jax.jit(env.reset)


def scripted_signals(task, signals, keys, length=None):
    """Run the task's scripted demonstrator from resets for `keys` (B, 2) over `length` steps
    (default: its horizon), as one jitted `batched_scan`; returns `signals(task, state)` per
    step (B, T, ...) and the unstable flags (B, T). The task's env_config should have no cameras
    and terminate_on_success off."""
    env = task.make_env()
    init_script, script_step = task.demonstrator()

    def start(rng):
        rng_env, rng_script = jax.random.split(rng)
        return env.reset(rng_env), init_script(rng_script)

    def body(carry, _):
        state, script = carry
        action, script = script_step(env, script, state)
        state = env.step(state, action)
        return (state, script), (signals(task, state), state.info["unstable"])

    def episodes(keys):
        return batched_scan(body, jax.vmap(start)(keys), length=length or task.horizon)[1]

    return jax.device_get(jax.jit(episodes)(keys))


# Files run longest first: `--dist loadfile` hands files to the two workers in collection order
# as they fall idle, so the longest-first order (cold CPU seconds, measured on 2 cores) keeps
# one long file from starting last while the other worker idles. pytest-xdist 3.5+ reorders
# files by their number of tests unless given `--no-loadscope-reorder` (pyproject's addopts).
# Files not named here run after these, in name order.
_ORDER = (
    "test_train.py",  # the smoke pipeline
    "test_env.py",
    "test_datagen.py",
    "test_fidelity.py",
    "test_three_piece_assembly.py",
    "test_coffee_preparation.py",
    "test_nut_assembly.py",
    "test_coffee.py",
    "test_cli_errors.py",  # 27 commands in subprocesses, about 2 minutes
    "test_controller.py",
    "test_rl.py",
    "test_export.py",
    "test_threading.py",
    "test_parallel.py",
    "test_rrt.py",
    "test_hsp.py",
    "test_render.py",
    "test_distill.py",
    "test_budget.py",
)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_ORDER)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable within a file
