"""Environment semantics: batching, determinism, stability, auto-reset, observations, bad input."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgen_jax.sim import AutoResetEnv, Env, EnvConfig, VmapEnv, wrappers
from tasks.common import ASSETS

_B = 4


@pytest.fixture(scope="module")
def batched(env):
    """A batch of `_B` box-scene environments: the reset and the auto-reset step, the batched
    program every test here runs (an environment that has not finished steps as `VmapEnv`
    steps it; each further program costs about half a minute to compile on a CPU)."""
    venv = AutoResetEnv(env, _B)
    return venv, jax.jit(venv.reset), jax.jit(venv.step)


def _actions(seed, n):
    return jax.random.uniform(jax.random.PRNGKey(seed), (n, 7), minval=-1.0, maxval=1.0)


def test_observation_keys_shapes_and_privileged_info(env, jit_reset):
    state = jit_reset(jax.random.PRNGKey(0))
    shapes = {k: v.shape for k, v in state.obs.items()}
    assert shapes == {
        "robot0_eef_pos": (3,),
        "robot0_eef_quat": (4,),
        "robot0_gripper_qpos": (2,),
        "robot0_gripper_qvel": (2,),
        "robot0_joint_pos": (7,),
        "robot0_joint_vel": (7,),
        "object": (14,),
    }
    box_pos = state.info["object_pos"][0]
    np.testing.assert_allclose(state.obs["object"][:3], box_pos)
    # Quaternions in observations are x-y-z-w; info keeps w-x-y-z.
    np.testing.assert_allclose(
        state.obs["object"][3:7], np.asarray(state.info["object_quat"][0])[[1, 2, 3, 0]]
    )
    # Box relative to the eef, in the eef frame: its norm is the world distance.
    dist = np.linalg.norm(np.asarray(box_pos - state.obs["robot0_eef_pos"]))
    assert np.linalg.norm(state.obs["object"][7:10]) == pytest.approx(dist, rel=1e-5)
    # Reset noise is 0.02 rad around init_qpos.
    assert 0 < np.abs(np.asarray(state.obs["robot0_joint_pos"]) - env._init_arm).max() < 0.1
    assert not bool(state.done)


@pytest.mark.slow
@pytest.mark.fast_compile
def test_batched_step_equals_one_by_one_and_is_deterministic(env, jit_reset, jit_step, batched):
    # One step from a reset finishes no environment, so the auto-reset step is the plain one.
    venv, vreset, vstep = batched
    rng = jax.random.PRNGKey(7)
    actions = _actions(1, _B)
    state_b = vstep(vreset(rng), actions)
    keys = jax.random.split(rng, _B)
    for i in range(_B):
        single = jit_step(jit_reset(keys[i]), actions[i])
        np.testing.assert_allclose(state_b.data.qpos[i], single.data.qpos, atol=1e-5)
        np.testing.assert_allclose(state_b.data.qvel[i], single.data.qvel, atol=1e-3)
        np.testing.assert_allclose(
            state_b.obs["robot0_eef_pos"][i], single.obs["robot0_eef_pos"], atol=1e-5
        )
    again = vstep(vreset(rng), actions)
    for a, b in zip(jax.tree.leaves(state_b), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = vreset(jax.random.PRNGKey(8))
    assert not np.allclose(other.data.qpos, vreset(rng).data.qpos)


@pytest.mark.slow
def test_random_actions_for_100_steps_stay_finite(env, batched):
    # The compiled batched step, called 100 times (a scan would be one more program to compile);
    # within the 1000-step horizon an environment finishes only by blowing up, which sets
    # `unstable` on that step.
    venv, vreset, vstep = batched
    actions = jax.random.uniform(jax.random.PRNGKey(2), (100, _B, 7), minval=-1, maxval=1)
    state = vreset(jax.random.PRNGKey(3))
    unstable, eef = [], []
    for a in actions:
        state = vstep(state, a)
        unstable.append(state.info["unstable"])
        eef.append(state.obs["robot0_eef_pos"])
    assert not np.any(np.asarray(unstable))
    assert np.all(np.isfinite(np.asarray(state.data.qpos)))
    assert np.all(np.isfinite(np.asarray(state.data.qvel)))
    # The arm actually moved around.
    assert np.ptp(np.asarray(eef), axis=0).max() > 0.05


@pytest.mark.slow
@pytest.mark.fast_compile
def test_auto_reset_resets_exactly_the_finished_envs(env, batched):
    venv, vreset, astep = batched
    state = vreset(jax.random.PRNGKey(11))
    actions = _actions(5, _B)
    plain = astep(state, actions)  # nothing finishes: the plain step
    assert not np.asarray(plain.done).any()
    horizon = env.config.horizon
    # Env 1 is one step from its horizon; env 2 has blown up (NaN velocity).
    state = state.replace(step=state.step.at[1].set(horizon - 1))
    state = state.replace(data=state.data.replace(qvel=state.data.qvel.at[2, 0].set(jnp.nan)))
    out = astep(state, actions)
    np.testing.assert_array_equal(np.asarray(out.done), [False, True, True, False])
    np.testing.assert_array_equal(np.asarray(out.info["truncated"]), [False, True, False, False])
    np.testing.assert_array_equal(np.asarray(out.info["unstable"]), [False, False, True, False])
    np.testing.assert_array_equal(np.asarray(out.step), [1, 0, 0, 1])
    # Unfinished envs step as they do when none of the batch finishes; finished ones are fresh
    # resets from their key.
    for i in (0, 3):
        np.testing.assert_allclose(np.asarray(out.data.qpos[i]), np.asarray(plain.data.qpos[i]),
                                   atol=1e-7)  # fmt: skip
    for i in (1, 2):
        fresh = jax.jit(env.reset_physics)(jax.random.split(state.rng[i])[1])[0]
        np.testing.assert_allclose(out.data.qpos[i], fresh.qpos, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(out.data.qvel[i]), 0.0)
        assert np.isfinite(np.asarray(out.obs["robot0_eef_pos"][i])).all()


def test_bad_input_gives_clear_errors(box_model, env):
    with pytest.raises(ValueError, match="no body 'mug'"):
        Env(box_model, EnvConfig(cameras=()), objects=("mug",))
    with pytest.raises(ValueError, match="n_substeps"):
        Env(box_model, EnvConfig(cameras=(), n_substeps=0))
    with pytest.raises(ValueError, match="no camera"):
        Env(box_model, EnvConfig(cameras=("eye",)))
    arena = mujoco.MjModel.from_xml_path(str(ASSETS / "arena.xml"))
    with pytest.raises(ValueError, match="Panda"):
        Env(arena, EnvConfig(cameras=()))
    # Shape and mode errors surface at trace time (eval_shape runs no physics).
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"osc actions are \(7,\)"):
        jax.eval_shape(env.step, state, jnp.zeros(8))
    with pytest.raises(ValueError, match="mode"):
        jax.eval_shape(lambda s, a: env.step(s, a, mode="torque"), state, jnp.zeros(7))
    with pytest.raises(ValueError, match="batch_size"):
        VmapEnv(env, 0)


@pytest.mark.fast_compile
def test_batched_scan_equals_vmap_of_the_scan():
    """`batched_scan` (a scan of the vmapped step) against `jax.vmap` of the per-environment
    scan: carries that start unbatched in the per-environment form, a nested scan and a while
    loop with a per-environment trip count, shared and per-environment step inputs."""

    def step(carry, x):
        count, total, key = carry
        shared, own = x
        key, sub = jax.random.split(key)
        inner = jax.lax.scan(lambda c, y: (c * 0.5 + y, c), total, jnp.arange(3.0))[0]
        trips = jax.lax.while_loop(lambda n: n * n < total + 1.0, lambda n: n + 1.0, 0.0)
        total = inner + shared * own + jax.random.uniform(sub) + trips
        return (count + 1, total, key), (total, trips)

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    shared = jnp.arange(5.0)
    own = jax.random.normal(jax.random.PRNGKey(1), (3, 5))

    def one(key, own_i):
        return jax.lax.scan(step, (0, jnp.asarray(1.0), key), (shared, own_i))

    want = jax.jit(jax.vmap(one))(keys, own)
    carry = (jnp.zeros(3, jnp.int32), jnp.ones(3), keys)
    xs = (jnp.broadcast_to(shared, (3, 5)), own)
    got = jax.jit(lambda c, xs: wrappers.batched_scan(step, c, xs, xs_batched=True))(carry, xs)
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        assert a.shape == b.shape, (a.shape, b.shape)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    # Shared inputs (T, ...) and a length with no inputs.
    got = wrappers.batched_scan(lambda c, s: step(c, (s, 1.0)), carry, shared)[1]
    want = jax.vmap(lambda k: jax.lax.scan(lambda c, s: step(c, (s, 1.0)), (0, 1.0, k), shared))(
        keys
    )[1]
    np.testing.assert_allclose(np.asarray(got[0]), np.asarray(want[0]), rtol=1e-6)
    count = wrappers.batched_scan(lambda c, _: ((c[0] + 1,), None), (jnp.zeros(3),), length=4)
    np.testing.assert_array_equal(np.asarray(count[0][0]), [4.0, 4.0, 4.0])
