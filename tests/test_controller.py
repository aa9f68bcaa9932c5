"""OSC_POSE tracking, joint-position mode and the gripper ramp on the box scene."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgen_jax import geometry
from rgen_jax.sim import controller as ctl
from rgen_jax.sim import wrappers

# Start postures: offsets (rad) added to robosuite's init_qpos.
_STARTS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.3, 0.2, -0.2, 0.3, 0.1, -0.2, 0.4],
        [-0.2, 0.15, 0.1, 0.2, -0.15, -0.1, -0.3],
        [0.2, -0.15, 0.4, -0.1, 0.3, 0.2, 0.0],
    ],
    np.float32,
)
# Commanded deltas: position (m) and rotation vector (rad), one per start.
# A few cm and up to ~9 degrees, the scale of one MimicGen segment step-to-step target change.
# (robosuite's OSC is a critically damped kp=150 spring re-goaled every 50 ms: a full 5 cm action
# moves the hand only ~6 mm in the first step, so large jumps take longer than 15 steps.)
_DPOS = np.array(
    [[0.03, 0.0, 0.0], [0.0, -0.02, 0.02], [-0.02, 0.015, -0.015], [0.01, 0.01, 0.025]]
)
_DROT = np.array([[0.0, 0.0, 0.15], [0.12, 0.0, 0.0], [0.0, -0.1, 0.1], [0.08, 0.08, -0.08]])


def _start_state(env, rng, offset):
    state = env.reset(rng)
    idx = env.robot
    qpos = state.data.qpos.at[idx.arm_qpos].set(jnp.asarray(ctl.INIT_QPOS) + offset)
    data = env.refresh(state.data.replace(qpos=qpos))
    return state.replace(data=data, ctrl=ctl.init_controller(idx, data))


def _eef(env, state):
    d = state.data
    return d.site_xpos[env.robot.eef_site], d.site_xmat[env.robot.eef_site].reshape(3, 3)


@pytest.mark.slow
@pytest.mark.fast_compile
def test_osc_reaches_commanded_delta_poses(env):
    """Delta poses are reached within 5 mm and 3 degrees within 15 control steps."""
    cfg = env.config.controller

    def start(rng, offset, dpos, drot):
        state = _start_state(env, rng, offset)
        pos0, rot0 = _eef(env, state)
        return state, pos0 + dpos, geometry.axis_angle_to_mat(drot) @ rot0

    def body(carry, _):
        state, target_pos, target_rot = carry
        pos, rot = _eef(env, state)
        arm = ctl.target_pose_to_action(cfg, pos, rot, target_pos, target_rot)
        state = env.step(state, jnp.concatenate([arm, jnp.array([-1.0])]))
        pos, rot = _eef(env, state)
        err = (jnp.linalg.norm(pos - target_pos), geometry.rotation_angle(rot, target_rot))
        return (state, target_pos, target_rot), err

    @jax.jit
    def track(rngs, offsets, dpos, drot):
        carry = jax.vmap(start)(rngs, offsets, dpos, drot)
        return wrappers.batched_scan(body, carry, length=15)[1]

    rngs = jax.random.split(jax.random.PRNGKey(0), len(_STARTS))
    pos_err, rot_err = jax.device_get(
        track(
            rngs,
            jnp.asarray(_STARTS),
            jnp.asarray(_DPOS, jnp.float32),
            jnp.asarray(_DROT, jnp.float32),
        )
    )
    # Each start actually had to move: after one step most of the command is still ahead.
    assert np.all(pos_err[:, 0] > 0.01)
    assert np.all(np.rad2deg(rot_err[:, 0]) > 4.0)
    reached = (pos_err < 0.005) & (np.rad2deg(rot_err) < 3.0)
    assert reached.any(axis=1).all(), (pos_err, np.rad2deg(rot_err))


@pytest.mark.slow
@pytest.mark.fast_compile
def test_joint_mode_reaches_targets_and_gripper_ramps(env):
    @jax.jit
    def run(rng):
        state = env.reset(rng)
        q0 = state.data.qpos[env.robot.arm_qpos]
        goal = q0 + jnp.array([0.3, -0.2, 0.25, 0.3, -0.3, 0.2, -0.4])

        def body(state, grip):
            state = env.step(state, jnp.concatenate([goal, grip[None]]), mode="joint")
            return state, (state.data.qpos[env.robot.finger_qpos], state.ctrl.gripper_target)

        grips = jnp.concatenate([jnp.ones(12), -jnp.ones(12)])
        state, (fingers, targets) = jax.lax.scan(body, state, grips)
        return state.data.qpos[env.robot.arm_qpos] - goal, fingers, targets

    err, fingers, targets = jax.device_get(run(jax.random.PRNGKey(3)))
    # robosuite's air drags the links' inflated inertia boxes: the slowest joint is within
    # 0.015 rad after the 24 steps (0.01 without the air).
    np.testing.assert_array_less(np.abs(err), 0.02)
    # robosuite ramp: +/-0.01 per substep, 25 substeps -> 0.25 per control step, from 0.
    np.testing.assert_allclose(targets[0], [-0.25, 0.25], atol=1e-6)
    np.testing.assert_allclose(targets[11], [-1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(targets[12], [-0.75, 0.75], atol=1e-6)
    # Closed on nothing: both fingers at their closed limit; then fully open again.
    np.testing.assert_array_less(np.abs(fingers[11]), 2e-3)
    # Finger servo: kp 1000 against damping 100 (0.1 s time constant), so open is approached.
    np.testing.assert_allclose(np.abs(fingers[-1]), [0.04, 0.04], atol=5e-3)


def test_target_pose_to_action_hand_computed():
    cfg = ctl.ControllerConfig()
    pos = jnp.zeros(3)
    rot = jnp.eye(3)
    # 2 cm in x -> 0.4; 0.1 rad about z -> 0.2; 10 cm in y clips to 1.
    target_rot = geometry.axis_angle_to_mat(jnp.array([0.0, 0.0, 0.1]))
    a = ctl.target_pose_to_action(cfg, pos, rot, jnp.array([0.02, 0.1, 0.0]), target_rot)
    np.testing.assert_allclose(np.asarray(a), [0.4, 1.0, 0.0, 0.0, 0.0, 0.2], atol=1e-5)
