"""Batched JAX IK against mink on reachable targets; joint limits; an unreachable target fails."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgen_jax import geometry
from rgen_jax.planning import ik as ik_lib
from rgen_jax.sim import controller as ctl


@pytest.fixture(scope="module")
def solver(box_model):
    return ik_lib.IK(box_model)


@pytest.fixture(scope="module")
def targets(solver):
    """Grip_site poses of random configurations near the robot's working posture."""
    rng = np.random.default_rng(0)
    q = np.asarray(ctl.INIT_QPOS) + rng.uniform(-0.5, 0.5, (8, 7))
    q = np.clip(q, np.asarray(solver.lower) + 0.05, np.asarray(solver.upper) - 0.05)
    pos, rot = jax.vmap(solver.eef_pose)(jnp.asarray(q, jnp.float32))
    return q, np.asarray(pos), np.asarray(rot)


@pytest.mark.fast_compile
def test_jax_ik_agrees_with_mink(solver, targets, box_model):
    q_true, pos, rot = targets
    q_init = jnp.broadcast_to(jnp.asarray(ctl.INIT_QPOS, jnp.float32), (len(pos), 7))
    keys = jax.random.split(jax.random.PRNGKey(0), len(pos))
    res = jax.jit(jax.vmap(solver.solve))(keys, jnp.asarray(pos), jnp.asarray(rot), q_init)
    assert np.asarray(res.success).mean() >= 0.85
    lo, hi = np.asarray(solver.lower), np.asarray(solver.upper)
    assert np.all(np.asarray(res.q) >= lo - 1e-6) and np.all(np.asarray(res.q) <= hi + 1e-6)
    both = 0
    for i in range(len(pos)):
        q_mink, ok = ik_lib.mink_ik(box_model, pos[i], rot[i], np.asarray(ctl.INIT_QPOS))
        if not (ok and bool(res.success[i])):
            continue
        both += 1
        # Both reach the same pose within 1 mm / 1 degree (the arm is redundant: joints differ).
        p_j, r_j = solver.eef_pose(res.q[i])
        p_m, r_m = solver.eef_pose(jnp.asarray(q_mink, jnp.float32))
        assert np.linalg.norm(np.asarray(p_j) - np.asarray(p_m)) < 1e-3
        assert float(geometry.rotation_angle(r_j, r_m)) < np.deg2rad(1.0)
        assert np.linalg.norm(np.asarray(p_j) - pos[i]) < 1e-3
    assert both >= 6


def test_unreachable_target_is_reported(solver):
    far = jnp.array([1.5, 0.0, 1.0])  # 2 m from the base: beyond the Panda's reach
    res = jax.jit(solver.solve)(
        jax.random.PRNGKey(1), far, jnp.eye(3), jnp.asarray(ctl.INIT_QPOS, jnp.float32)
    )
    assert not bool(res.success)
    assert float(res.pos_err) > 0.3
