"""Forward kinematics, Jacobians and geometry helpers against C MuJoCo and hand-computed numbers."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import tasks
from rgen_jax import geometry
from rgen_jax.sim import controller as ctl
from rgen_jax.sim import kinematics as kin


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


@pytest.mark.fast_compile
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


_JOINTS_MJCF = """
<mujoco>
  <worldbody>
    <body name="mocap" mocap="true" pos="0.1 0.2 0.3">
      <geom size="0.01"/>
      <body name="rider" pos="0.0 0.1 0.0" quat="0.9 0.1 0.3 0.2">
        <joint type="hinge" pos="0.02 -0.01 0.03" axis="0.3 0.4 0.5"/>
        <geom size="0.01"/>
        <site name="tip" pos="0.05 0 0"/>
      </body>
    </body>
    <body name="ball" pos="-0.2 0 0.5" euler="0.3 0.2 0.1">
      <joint type="ball" pos="0.01 0.02 0.03"/>
      <geom type="box" size="0.02 0.03 0.04" pos="0.01 0 0" euler="0.5 0 0"/>
      <body name="slider" pos="0.1 0 0">
        <joint type="slide" pos="0.03 0 0" axis="0 1 1"/>
        <geom size="0.01"/>
        <body name="elbow" pos="0 0.1 0" euler="0 0.7 0">
          <joint type="hinge" axis="1 0 0" pos="0 0.02 0"/>
          <geom type="capsule" size="0.01 0.05" pos="0 0 0.05"/>
        </body>
      </body>
    </body>
    <body name="free" pos="0.3 0 0.2">
      <freejoint/>
      <geom size="0.02" pos="0.01 0.02 0"/>
      <body name="fixed_child" pos="0 0 0.1" euler="0.1 0 0.4">
        <geom size="0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

_KINEMATICS_FIELDS = ("xanchor", "xaxis", "xpos", "xmat", "xipos", "ximat", "geom_xpos",
                      "geom_xmat", "site_xpos", "site_xmat")  # fmt: skip


@pytest.mark.parametrize("scene", ["joints", "box", "coffee"])
@pytest.mark.fast_compile
def test_scene_kinematics_matches_c_mujoco(box_model, scene):
    """`sim.kinematics` (every step's body, joint, geom and site frames) against `mj_kinematics`
    at random qpos: hinges and slides off their bodies' origins, a ball joint, free bodies with
    children, a mocap body carrying a jointed child; unnormalised free and ball quaternions come
    back normalised, as MuJoCo writes them."""
    if scene == "joints":
        model = mujoco.MjModel.from_xml_string(_JOINTS_MJCF)
    else:
        model = box_model if scene == "box" else tasks.make("coffee", "D0").model
    rng = np.random.default_rng(0)
    qpos = model.qpos0 + rng.normal(0.0, 0.4, (4, model.nq))
    mocap_pos = rng.normal(0.0, 0.2, (4, model.nmocap, 3))
    mocap_quat = rng.normal(0.0, 1.0, (4, model.nmocap, 4))
    m = mjx.put_model(model)
    d0 = mjx.make_data(m)

    @jax.jit
    @jax.vmap
    def ours(q, mp, mq):
        d = kin.kinematics(m, d0.replace(qpos=q, mocap_pos=mp, mocap_quat=mq))
        return {k: getattr(d, k) for k in (*_KINEMATICS_FIELDS, "xquat", "qpos")}

    args = (jnp.asarray(x, jnp.float32) for x in (qpos, mocap_pos, mocap_quat))
    got = jax.device_get(ours(*args))
    # MuJoCo normalises free and ball quaternions for the frames; mjx writes them back to qpos.
    free, ball = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
    quat_adr = [model.jnt_qposadr[j] + (3 if t == free else 0)
                for j, t in enumerate(model.jnt_type) if t in (free, ball)]  # fmt: skip
    assert quat_adr
    data = mujoco.MjData(model)
    for k in range(len(qpos)):
        data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = qpos[k], mocap_pos[k], mocap_quat[k]
        mujoco.mj_kinematics(model, data)
        want_qpos = qpos[k].copy()
        for a in quat_adr:
            want_qpos[a : a + 4] /= np.linalg.norm(want_qpos[a : a + 4])
        np.testing.assert_allclose(got["qpos"][k], want_qpos, atol=3e-6)
        for field in _KINEMATICS_FIELDS:
            want = getattr(data, field).reshape(got[field][k].shape)
            np.testing.assert_allclose(got[field][k], want, atol=3e-6, err_msg=f"{scene} {field}")
        sign = np.sign(np.sum(got["xquat"][k] * data.xquat, axis=-1, keepdims=True))
        np.testing.assert_allclose(got["xquat"][k] * sign, data.xquat, atol=3e-6)
    if scene == "joints":
        assert kin.supported(m) and model.nmocap == 1


def test_a_body_of_two_joints_gets_mjx_kinematics():
    xml = """<mujoco><worldbody><body name="b">
      <joint type="hinge" axis="1 0 0"/><joint type="hinge" axis="0 1 0"/>
      <geom size="0.1" pos="0.1 0 0"/></body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    m = mjx.put_model(model)
    assert not kin.supported(m)
    q = jnp.array([0.3, -0.4])
    d = kin.kinematics(m, mjx.make_data(m).replace(qpos=q))
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(d.geom_xpos, data.geom_xpos, atol=1e-6)
