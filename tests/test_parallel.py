"""Data parallelism: a batch split over two (fake CPU) devices gives the single-device results.

The two-device checks run in a subprocess, because the device count is fixed when JAX starts:
`XLA_FLAGS=--xla_force_host_platform_device_count=2`.
"""

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from rgen_jax.datagen import __main__ as datagen_cli
from rgen_jax.policy import evaluation

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run_two_devices(code: str) -> str:
    env = dict(os.environ)
    # The session's flags (tests/conftest.py) and two host devices.
    flags = os.environ.get("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count=2"
    env["JAX_PLATFORMS"] = "cpu"
    # The session's persistent compilation cache (tests/conftest.py), so a warm run reuses it.
    env["JAX_COMPILATION_CACHE_DIR"] = str(jax.config.jax_compilation_cache_dir)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    env["PYTHONPATH"] = _ROOT + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        cwd=_ROOT,
        timeout=900,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout


def test_sharded_batch_matches_one_device_and_rejects_uneven_batches():
    out = _run_two_devices(
        """
        import jax, jax.numpy as jnp, numpy as np
        from rgen_jax import parallel

        assert jax.device_count() == 2
        mesh = parallel.make_mesh()
        assert mesh.size == 2 and mesh.axis_names == ("batch",)

        # Per-row while loops with data-dependent trip counts (like the solver and RRT), a
        # replicated parameter, and an output whose batch is on axis 1.
        def f(step, x):
            def one(x):
                return jax.lax.while_loop(
                    lambda c: c[0] < x, lambda c: (c[0] + step, c[1] * 1.1), (0.0, 1.0)
                )
            count, grown = jax.vmap(one)(x)
            return count, jnp.stack([grown, -grown])

        x = jnp.arange(8.0)
        single = parallel.data_parallel(f, None, (None, 0), (0, 1))(0.5, x)
        split = parallel.data_parallel(f, mesh, (None, 0), (0, 1))(0.5, x)
        assert len(split[0].sharding.device_set) == 2, split[0].sharding
        for a, b in zip(single, split):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        try:
            parallel.data_parallel(f, mesh, (None, 0), (0, 1))(0.5, jnp.arange(7.0))
        except ValueError as err:
            assert "not a multiple of the 2 devices" in str(err), err
        else:
            raise AssertionError("an odd batch over 2 devices was accepted")
        try:
            parallel.make_mesh(3)
        except ValueError as err:
            assert "--devices 3" in str(err), err
        else:
            raise AssertionError("3 devices accepted on a 2-device host")
        print("toy ok")
        """
    )
    assert "toy ok" in out


def _episodes_one_by_one(jit_reset, jit_step, keys, steps):
    """The box-scene episodes of `test_sharded_physics_matches_one_device`, one environment at a
    time through the session's compiled reset and step (conftest.py; test_env.py compiles the
    same programs, so the persistent cache usually has them)."""
    out = []
    for key in keys:
        k_reset, k_act = jax.random.split(key)
        s, rows = jit_reset(k_reset), []
        for k in jax.random.split(k_act, steps):
            s = jit_step(s, jax.random.uniform(k, (7,), minval=-1.0, maxval=1.0))
            rows.append((s.data.qpos, s.obs["object"], s.info["unstable"]))
        out.append([np.stack([np.asarray(r[i]) for r in rows]) for i in range(3)])
    return [np.stack([o[i] for o in out]) for i in range(3)]


@pytest.mark.fast_compile
def test_sharded_physics_matches_one_device(jit_reset, jit_step, tmp_path):
    # Batched environment steps (MJX physics, controller, observations) of 4 box-scene
    # environments under random actions, split over 2 devices (a subprocess), against the same
    # episodes run one environment at a time on one device (here). The generation, collection
    # and evaluation entry points all go through `data_parallel`.
    ref = _episodes_one_by_one(jit_reset, jit_step, jax.random.split(jax.random.PRNGKey(3), 4), 4)
    out = tmp_path / "split.npz"
    _run_two_devices(
        f"""
        import jax, numpy as np
        from rgen_jax import parallel
        from rgen_jax.sim import Env, EnvConfig, wrappers
        from tasks.common import box_scene

        # The session's box-scene environment (tests/conftest.py: `env`).
        env = Env(box_scene(), EnvConfig(cameras=(), horizon=1000), objects=("box",))

        def body(s, k):
            s = env.step(s, jax.random.uniform(k, (7,), minval=-1.0, maxval=1.0))
            return s, (s.data.qpos, s.obs["object"], s.info["unstable"])

        def episodes(keys):
            k_reset, k_act = jax.vmap(jax.random.split, out_axes=1)(keys)
            start = jax.vmap(env.reset)(k_reset)
            step_keys = jax.vmap(lambda k: jax.random.split(k, 4))(k_act)
            return wrappers.batched_scan(body, start, step_keys, xs_batched=True)[1]

        keys = jax.random.split(jax.random.PRNGKey(3), 4)
        mesh = parallel.make_mesh(2)
        split = parallel.data_parallel(episodes, mesh)(keys)
        assert len(split[0].sharding.device_set) == 2, split[0].sharding
        np.savez({str(out)!r}, *jax.device_get(split))
        """
    )
    with np.load(out) as f:
        split = [f[f"arr_{i}"] for i in range(3)]
    # Equal to float32 round-off (a batched and a one-environment program compile differently;
    # test_env.py bounds the same gap after one step); flags are exact.
    for a, b in zip(ref, split, strict=True):
        assert a.shape == b.shape, (a.shape, b.shape)
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    # The environments differ from one another, so a shuffled batch would be caught.
    assert np.abs(ref[0][0] - ref[0][1]).max() > 1e-3


def test_episode_keys_do_not_depend_on_the_batch():
    a = np.asarray(evaluation.episode_keys(0, 0, 8))
    b = np.asarray(evaluation.episode_keys(0, 3, 2))
    np.testing.assert_array_equal(a[3:5], b)
    assert len({tuple(k) for k in a}) == 8
    assert not np.array_equal(a, np.asarray(evaluation.episode_keys(1, 0, 8)))


def test_datagen_rejects_more_devices_than_present(tmp_path, capsys):
    source, out = str(tmp_path / "missing.hdf5"), str(tmp_path / "g.hdf5")
    code = datagen_cli.main(
        ["--task", "threading", "--source", source, "--devices", "4", "--out", out]
    )
    assert code == 2
    assert "--devices 4" in capsys.readouterr().err
    assert not (tmp_path / "g.hdf5").exists()
