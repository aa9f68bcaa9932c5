"""Forward kinematics, Jacobians and geometry helpers against C MuJoCo and hand-computed numbers."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from rgen_jax import geometry
from rgen_jax.sim import controller as ctl


def _random_arm_configs(model, idx, n, seed=0):
    rng = np.random.default_rng(seed)
    lo = model.jnt_range[[model.joint(f"joint{i}").id for i in range(1, 8)], 0]
    hi = model.jnt_range[[model.joint(f"joint{i}").id for i in range(1, 8)], 1]
    qs = []
    for _ in range(n):
        q = model.qpos0.copy()
        q[idx.arm_qpos] = rng.uniform(lo, hi)
        q[idx.finger_qpos] = rng.uniform([0.0, -0.04], [0.04, 0.0])
        qs.append(q)
    return np.array(qs)


def test_fk_at_init_qpos_matches_robosuite(env):
    """tasks.md 1.3/1.6: grip_site ~(-0.103, 0, 1.011), right_hand ~(-0.115, 0, 1.107), eef quat."""
    model = env.mj_model
    d = mujoco.MjData(model)
    d.qpos[env.robot.arm_qpos] = ctl.INIT_QPOS
    mujoco.mj_forward(model, d)
    np.testing.assert_allclose(d.site("grip_site").xpos, [-0.103, 0.0, 1.011], atol=1.5e-3)
    np.testing.assert_allclose(d.body("right_hand").xpos, [-0.115, 0.0, 1.107], atol=1.5e-3)
    quat_xyzw = np.asarray(geometry.wxyz_to_xyzw(jnp.asarray(d.body("right_hand").xquat)))
    np.testing.assert_allclose(quat_xyzw, [0.998, 0.0002, 0.064, 0.0], atol=2e-3)
    np.testing.assert_allclose(d.cam("robot0_eye_in_hand").xpos, [-0.066, 0.0, 1.114], atol=2e-3)


def test_fk_matches_mj_forward_on_random_configs(env):
    model, idx = env.mj_model, env.robot
    qs = _random_arm_configs(model, idx, 16)

    @jax.jit
    @jax.vmap
    def fk(q):
        d = env._data0.replace(qpos=jnp.asarray(q, jnp.float32))
        d = mjx.kinematics(env.mjx_model, d)
        d = mjx.com_pos(env.mjx_model, d)
        d = mjx.camlight(env.mjx_model, d)
        jacp, jacr = ctl.eef_jacobian(idx, d)
        return d.site_xpos, d.site_xmat, d.xquat, d.cam_xpos, d.cam_xmat, jacp, jacr

    site_pos, site_mat, xquat, cam_pos, cam_mat, jacp, jacr = jax.device_get(fk(qs))
    d = mujoco.MjData(model)
    for k, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_forward(model, d)
        np.testing.assert_allclose(site_pos[k], d.site_xpos, atol=2e-5)
        np.testing.assert_allclose(site_mat[k].reshape(-1, 9), d.site_xmat, atol=2e-5)
        # Quaternions: equal up to sign.
        sign = np.sign(np.sum(xquat[k] * d.xquat, axis=-1, keepdims=True))
        np.testing.assert_allclose(xquat[k] * sign, d.xquat, atol=2e-5)
        np.testing.assert_allclose(cam_pos[k], d.cam_xpos, atol=2e-5)
        np.testing.assert_allclose(cam_mat[k].reshape(-1, 9), d.cam_xmat, atol=2e-5)
        jp = np.zeros((3, model.nv))
        jr = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, d, jp, jr, idx.eef_site)
        np.testing.assert_allclose(jacp[k], jp[:, idx.arm_dof], atol=5e-5)
        np.testing.assert_allclose(jacr[k], jr[:, idx.arm_dof], atol=5e-5)


def test_quaternion_matrix_round_trip_and_conventions():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q *= np.sign(q[0])
        mat = np.asarray(geometry.quat_to_mat(jnp.asarray(q)))
        ref = np.zeros(9)
        mujoco.mju_quat2Mat(ref, q)
        np.testing.assert_allclose(mat, ref.reshape(3, 3), atol=1e-5)
        np.testing.assert_allclose(np.asarray(geometry.mat_to_quat(jnp.asarray(mat))), q, atol=1e-5)
    np.testing.assert_allclose(
        np.asarray(geometry.wxyz_to_xyzw(jnp.array([1.0, 2.0, 3.0, 4.0]))), [2, 3, 4, 1]
    )
    np.testing.assert_allclose(
        np.asarray(geometry.xyzw_to_wxyz(jnp.array([2.0, 3.0, 4.0, 1.0]))), [1, 2, 3, 4]
    )


def test_axis_angle_and_orientation_error_hand_computed():
    # 90 degrees about z maps x to y.
    rot = np.asarray(geometry.axis_angle_to_mat(jnp.array([0.0, 0.0, np.pi / 2])))
    np.testing.assert_allclose(rot @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(geometry.mat_to_axis_angle(jnp.asarray(rot))), [0, 0, np.pi / 2], atol=1e-5
    )
    np.testing.assert_allclose(np.asarray(geometry.axis_angle_to_mat(jnp.zeros(3))), np.eye(3))
    # robosuite orientation_error is the rotation vector for small angles (sin for finite ones):
    # for 0.1 rad about x the columns give 0.5 * (0 + 2 sin 0.1) = sin(0.1) about x.
    small = geometry.axis_angle_to_mat(jnp.array([0.1, 0.0, 0.0]))
    err = np.asarray(geometry.orientation_error(small, jnp.eye(3)))
    np.testing.assert_allclose(err, [np.sin(0.1), 0.0, 0.0], atol=1e-6)
    assert float(geometry.rotation_angle(small, jnp.eye(3))) == pytest.approx(0.1, abs=1e-5)
