"""Coffee: success check on constructed states, reset samplers, observation layout."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import tasks
from rgen_jax.sim import EnvConfig
from tasks.coffee import task as coffee_task

_SEATED_Z = -0.016 + coffee_task.POD_HALF_HEIGHT  # pod bottom on the holder floor


@pytest.fixture(scope="module")
def task():
    return tasks.make("coffee", "D2", env_config=EnvConfig(cameras=()))


@pytest.mark.fast_compile
def test_success_on_constructed_states(task):
    env = task.make_env()
    machine = task.free_joint_qpos("coffee_machine_root")
    pod = task.free_joint_qpos("coffee_pod")
    hinge = task.hinge_qpos
    qpos0 = np.array(task.model.qpos0)
    yaw = 2.5
    qpos0[machine : machine + 7] = [0.02, 0.15, 0.9105, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]

    @jax.jit
    @jax.vmap
    def check(hinge_angle, pod_offset):
        qpos = jnp.asarray(qpos0, jnp.float32).at[hinge].set(hinge_angle)
        d = mjx.kinematics(env.mjx_model, env._data0.replace(qpos=qpos))
        holder = d.xpos[task.holder_body]
        qpos = qpos.at[pod : pod + 3].set(holder + pod_offset)
        d = mjx.kinematics(env.mjx_model, env._data0.replace(qpos=qpos))
        return task.success(d), task.lid_closed(d), task.pod_seated(d)

    deg = math.radians
    cases = {
        "seated, lid closed": (0.0, [0, 0, _SEATED_Z], True),
        "seated, lid at 14 deg": (deg(14), [0, 0, _SEATED_Z], True),
        "seated, lid at 16 deg": (deg(16), [0, 0, _SEATED_Z], False),
        "seated but lid open": (coffee_task.LID_OPEN, [0, 0, _SEATED_Z], False),
        "lid closed but pod on the rim": (0.0, [0, 0, 0.028 + 0.005], False),
        "lid closed, pod 5 mm off-centre": (0.0, [0.005, 0, _SEATED_Z], True),
        "lid closed, pod 6 mm off-centre": (0.0, [0.0, -0.006, _SEATED_Z], False),
        "lid closed, pod below the holder": (0.0, [0, 0, -0.028 + 0.023103 - 0.002], False),
    }
    angles = jnp.array([c[0] for c in cases.values()], jnp.float32)
    offsets = jnp.array([c[1] for c in cases.values()], jnp.float32)
    ok, lid, seated = jax.device_get(check(angles, offsets))
    for (name, (_, _, want)), got in zip(cases.items(), ok, strict=True):
        assert bool(got) == want, name
    assert lid.tolist() == [True, True, False, False, True, True, True, True]
    assert seated.tolist() == [True, True, True, True, False, True, False, False]


@pytest.mark.parametrize("variant", ["D0", "D1", "D2"])
@pytest.mark.fast_compile
def test_samplers_stay_in_range_never_overlap_and_open_the_lid(variant):
    task = tasks.make("coffee", variant, env_config=EnvConfig(cameras=()))
    (mx, my, myaw), (px, py) = coffee_task._RANGES[variant]
    sample = jax.jit(jax.vmap(task.sample_objects, in_axes=(0, None)))
    qpos = jax.device_get(
        sample(jax.random.split(jax.random.PRNGKey(1), 512), jnp.asarray(task.model.qpos0))
    )
    m = task.free_joint_qpos("coffee_machine_root")
    p = task.free_joint_qpos("coffee_pod")
    eps = 1e-6
    for adr, (xr, yr), z in ((m, (mx, my), 0.9105), (p, (px, py), 0.8 + 0.023103)):
        assert np.all((qpos[:, adr] >= xr[0] - eps) & (qpos[:, adr] <= xr[1] + eps))
        assert np.all((qpos[:, adr + 1] >= yr[0] - eps) & (qpos[:, adr + 1] <= yr[1] + eps))
        np.testing.assert_allclose(qpos[:, adr + 2], z, atol=1e-6)
    yaw = 2 * np.arctan2(qpos[:, m + 6], qpos[:, m + 3])
    rel = np.mod(yaw - myaw[0] + 1e-4, 2 * np.pi) - 1e-4
    assert np.all((rel >= -1e-4) & (rel <= myaw[1] - myaw[0] + 1e-4))
    np.testing.assert_allclose(qpos[:, p + 3 : p + 7], [[1, 0, 0, 0]] * 512, atol=1e-7)
    np.testing.assert_allclose(qpos[:, task.hinge_qpos], coffee_task.LID_OPEN, atol=1e-6)
    sep = np.linalg.norm(qpos[:, m : m + 2] - qpos[:, p : p + 2], axis=-1)
    assert np.all(sep > coffee_task.MACHINE_RADIUS + coffee_task.POD_RADIUS)


@pytest.mark.fast_compile
def test_object_observation_is_robosuites_57(task):
    env = task.make_env()
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    obs = state.obs["object"]
    assert obs.shape == (57,)  # 4 objects x 14 + hinge angle
    assert float(obs[-1]) == pytest.approx(coffee_task.LID_OPEN, abs=0.05)
    stages = task.stages()
    assert [s.reference_object for s in stages] == ["coffee_pod", "coffee_machine_root"]


@pytest.mark.slow
def test_scripted_demo_succeeds_on_a_fixed_seed():
    """One D2 episode of the scripted demonstrator: pod grasp first, then task success."""
    task = tasks.make("coffee", "D2", env_config=EnvConfig(cameras=(), terminate_on_success=False))
    env = task.make_env()
    init_script, script_step = task.demonstrator()

    @jax.jit
    def episode(rng):
        rng_env, rng_script = jax.random.split(rng)
        state, script = env.reset(rng_env), init_script(rng_script)

        def body(carry, _):
            state, script = carry
            action, script = script_step(env, script, state)
            state = env.step(state, action)
            info = (state.info["success"], task.pod_grasped(state.data), state.info["unstable"])
            return (state, script), info

        return jax.lax.scan(body, (state, script), None, length=300)[1]

    key = jax.random.split(jax.random.PRNGKey(1), 4)[0]  # seen to succeed at step ~190
    success, grasp, unstable = jax.device_get(episode(key))
    assert success.any(), "the scripted demo did not seat the pod and close the lid"
    assert grasp.any() and np.argmax(grasp) < np.argmax(success)
    assert not unstable.any()
