"""Threading: success check on constructed states, reset samplers, stages, registry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import tasks
from rgen_jax import geometry
from rgen_jax.sim import EnvConfig
from tasks.threading import demo
from tasks.threading import task as threading_task


@pytest.fixture(scope="module")
def task():
    return tasks.make("threading", "D2", env_config=EnvConfig(cameras=()))


def _solved_qpos(task, offset_tripod_frame, tripod_yaw=0.4):
    """qpos with the needle along the ring's hole axis, shaft centre at ring centre + offset.

    `offset_tripod_frame` is expressed in the tripod frame (x = hole axis).
    """
    m = task.model
    qpos = np.array(m.qpos0)
    tri = task.free_joint_qpos("tripod_obj")
    ndl = task.free_joint_qpos("needle_obj")
    tri_pos = np.array([0.05, 0.15, 0.8959])
    tri_quat = np.array([np.cos(tripod_yaw / 2), 0, 0, np.sin(tripod_yaw / 2)])
    rot_tri = np.asarray(geometry.quat_to_mat(jnp.asarray(tri_quat)))
    ring = tri_pos + rot_tri @ np.array([0.0, 0.0, 0.088])
    # Needle local -y (towards the tip) along the tripod's +x (the hole axis).
    rot_needle = rot_tri @ np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    shaft = ring + rot_tri @ np.asarray(offset_tripod_frame)
    needle_pos = shaft - rot_needle @ np.array([0.0, -0.02, 0.0])
    qpos[tri : tri + 3] = tri_pos
    qpos[tri + 3 : tri + 7] = tri_quat
    qpos[ndl : ndl + 3] = needle_pos
    qpos[ndl + 3 : ndl + 7] = np.asarray(geometry.mat_to_quat(jnp.asarray(rot_needle)))
    return qpos


@pytest.mark.fast_compile
def test_success_on_constructed_states(task):
    env = task.make_env()

    @jax.jit
    @jax.vmap
    def check(qpos):
        d = mjx.kinematics(env.mjx_model, env._data0.replace(qpos=qpos))
        return task.success(d), jnp.linalg.norm(task.shaft_to_ring(d))

    cases = {
        "threaded": ([0.0, 0.0, 0.0], True),
        "threaded, off-centre inside the opening": ([0.004, 0.005, -0.005], True),
        # The tip 1 cm short of the ring face: shaft centre 0.06 + 0.005 + 0.01 from the centre.
        "tip 1 cm short of the ring": ([-0.075, 0.0, 0.0], False),
        "pushed 1.3 cm past": ([0.013, 0.0, 0.0], False),
    }
    for axis in range(3):
        for sign in (-1.0, 1.0):
            near = np.zeros(3)
            near[axis] = sign * 0.011
            far = np.zeros(3)
            far[axis] = sign * 0.013
            cases[f"1.1 cm along {sign:+.0f}{'xyz'[axis]}"] = (near, True)
            cases[f"1.3 cm along {sign:+.0f}{'xyz'[axis]}"] = (far, False)
    qpos = np.stack([_solved_qpos(task, off) for off, _ in cases.values()])
    ok, dist = jax.device_get(check(jnp.asarray(qpos, jnp.float32)))
    for (name, (off, want)), got, dd in zip(cases.items(), ok, dist, strict=True):
        assert bool(got) == want, f"{name}: success={got}, distance {dd:.4f}"
        np.testing.assert_allclose(dd, np.linalg.norm(off), atol=1e-5)


@pytest.mark.parametrize("variant", ["D0", "D1", "D2"])
@pytest.mark.fast_compile
def test_samplers_stay_in_range_and_never_overlap(variant):
    task = tasks.make("threading", variant, env_config=EnvConfig(cameras=()))
    (nx, ny, nyaw), (tx, ty, tyaw) = threading_task._RANGES[variant]
    sample = jax.jit(jax.vmap(task.sample_objects, in_axes=(0, None)))
    qpos = jax.device_get(
        sample(jax.random.split(jax.random.PRNGKey(0), 512), jnp.asarray(task.model.qpos0))
    )
    ndl = task.free_joint_qpos("needle_obj")
    tri = task.free_joint_qpos("tripod_obj")
    eps = 1e-6
    for adr, (xr, yr, yawr), z in ((ndl, (nx, ny, nyaw), 0.82), (tri, (tx, ty, tyaw), 0.901)):
        pos = qpos[:, adr : adr + 3]
        quat = qpos[:, adr + 3 : adr + 7]
        assert np.all((pos[:, 0] >= xr[0] - eps) & (pos[:, 0] <= xr[1] + eps))
        assert np.all((pos[:, 1] >= yr[0] - eps) & (pos[:, 1] <= yr[1] + eps))
        np.testing.assert_allclose(pos[:, 2], z, atol=1e-6)
        yaw = 2 * np.arctan2(quat[:, 3], quat[:, 0])
        # Compare modulo 2 pi against the sampled range.
        lo = yawr[0]
        rel = np.mod(yaw - lo + 1e-4, 2 * np.pi) - 1e-4
        assert np.all((rel >= -1e-4) & (rel <= (yawr[1] - lo) + 1e-4))
        np.testing.assert_allclose(quat[:, 1:3], 0.0, atol=1e-7)
        if xr[0] < xr[1]:
            assert np.ptp(pos[:, 0]) > 0.5 * (xr[1] - xr[0])  # actually spread
    sep = np.linalg.norm(qpos[:, ndl : ndl + 2] - qpos[:, tri : tri + 2], axis=-1)
    assert np.all(sep > threading_task._NEEDLE_RADIUS + threading_task._TRIPOD_RADIUS)


def test_stages_registry_and_bad_input():
    task = tasks.make("threading", "D0", env_config=EnvConfig(cameras=()))
    stages = task.stages()
    assert [s.reference_object for s in stages] == ["needle_obj", "tripod_obj"]
    assert stages[0].termination is not None and stages[-1].termination is None
    assert task.horizon == 400 and "sideview" in task.cameras
    with pytest.raises(ValueError, match="unknown task 'sewing'"):
        tasks.make("sewing")
    with pytest.raises(ValueError, match="unknown variant 'D3'"):
        tasks.make("threading", "D3")


@pytest.mark.slow
def test_scripted_demo_succeeds_on_a_fixed_seed():
    """One D2 episode of the scripted demonstrator: grasp signal first, then task success."""
    task = tasks.make(
        "threading", "D2", env_config=EnvConfig(cameras=(), terminate_on_success=False)
    )
    env = task.make_env()

    @jax.jit
    def episode(rng):
        rng_env, rng_script = jax.random.split(rng)
        state, script = env.reset(rng_env), demo.init_script(rng_script)

        def body(carry, _):
            state, script = carry
            action, script = demo.script_step(task, env, script, state)
            state = env.step(state, action)
            info = (state.info["success"], task.needle_grasped(state.data), state.info["unstable"])
            return (state, script), info

        return jax.lax.scan(body, (state, script), None, length=task.horizon)[1]

    success, grasp, unstable = jax.device_get(episode(jax.random.PRNGKey(5)))
    assert success.any(), "the scripted demo did not thread the needle"
    assert grasp.any() and np.argmax(grasp) < np.argmax(success)
    assert not unstable.any()
