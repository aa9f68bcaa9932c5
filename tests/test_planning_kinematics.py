"""The planner's robot-only forward kinematics (`planning.kinematics`) against C MuJoCo's."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import tasks
from rgen_jax.planning import kinematics
from rgen_jax.sim import controller as ctl


@pytest.mark.parametrize("scene", ["box", "coffee"])
def test_robot_bodies_site_and_jacobian_match_c_mujoco(box_model, scene):
    """Random arm and finger positions (objects moved too, which must not matter): every robot
    body's pose, grip_site's pose and its Jacobian w.r.t. the arm joints as `mj_kinematics` and
    `mj_jacSite` give them."""
    model = box_model if scene == "box" else tasks.make("coffee", "D0").model
    robot = ctl.RobotIndex.from_model(model)
    fk = kinematics.ArmKinematics(model, model.body("link0").id)
    assert model.body("right_hand").id in fk.index and len(fk.bodies) >= 10
    rng = np.random.default_rng(0)
    arm_j = model.dof_jntid[robot.arm_dof]
    data = mujoco.MjData(model)

    @jax.jit
    def ours(qpos):
        pos, rot, _ = fk.body_poses(qpos)
        return pos, rot, fk.site_pose_jacobian(qpos, robot.eef_site, robot.arm_qpos)

    for _ in range(4):
        qpos = model.qpos0.copy()
        qpos[robot.arm_qpos] = rng.uniform(model.jnt_range[arm_j, 0], model.jnt_range[arm_j, 1])
        qpos[robot.finger_qpos] = rng.uniform(0.0, 0.04) * np.array([1.0, -1.0])
        free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        for j in free:  # objects elsewhere: not part of the robot's kinematics
            qpos[model.jnt_qposadr[j] : model.jnt_qposadr[j] + 3] += rng.uniform(-0.2, 0.2, 3)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacp, jacr, robot.eef_site)

        pos, rot, (s_pos, s_rot, s_jacp, s_jacr) = ours(jnp.asarray(qpos, jnp.float32))
        np.testing.assert_allclose(pos, data.xpos[fk.bodies], atol=2e-5)
        np.testing.assert_allclose(rot, data.xmat[fk.bodies].reshape(-1, 3, 3), atol=2e-5)
        np.testing.assert_allclose(s_pos, data.site_xpos[robot.eef_site], atol=2e-5)
        np.testing.assert_allclose(s_rot, data.site_xmat[robot.eef_site].reshape(3, 3), atol=2e-5)
        np.testing.assert_allclose(s_jacp, jacp[:, robot.arm_dof], atol=2e-5)
        np.testing.assert_allclose(s_jacr, jacr[:, robot.arm_dof], atol=2e-5)


def test_a_subtree_that_moves_or_a_joint_off_the_chain_is_refused(box_model):
    m = box_model
    robot = ctl.RobotIndex.from_model(m)
    with pytest.raises(ValueError, match="no fixed base"):
        kinematics.ArmKinematics(m, m.body("box").id)  # a free body
    fk = kinematics.ArmKinematics(m, m.body("link0").id)
    with pytest.raises(ValueError, match="no hinge joints between the site and the world"):
        fk.site_pose_jacobian(jnp.asarray(m.qpos0), robot.eef_site, robot.finger_qpos)
