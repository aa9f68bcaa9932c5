"""Robot-vs-scene collision checking: conservative against C MuJoCo's geom distances."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgen_jax.planning import collision
from rgen_jax.sim import controller as ctl


@pytest.fixture(scope="module")
def checker(box_model):
    return collision.CollisionChecker(box_model, margin=0.005)


def _c_distance(model, qpos, obstacles, robot_geoms):
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    best = np.inf
    for g1 in robot_geoms:
        for g2 in obstacles:
            best = min(best, mujoco.mj_geomDistance(model, d, g1, g2, 1.0, None))
    return best


def test_distance_is_conservative_against_c_mujoco(checker, box_model):
    m = box_model
    robot_geoms = [
        g
        for g in range(m.ngeom)
        if m.body(int(m.geom_bodyid[g])).name not in ("world", "table", "box", "link0", "mount")
        and m.geom_group[g] < 3
        and int(m.geom_type[g]) in (3, 6, 2)
    ]
    rng = np.random.default_rng(0)
    qs = np.asarray(ctl.INIT_QPOS) + rng.uniform(-0.8, 0.8, (12, 7))
    qs[:, 1] += 0.6  # lean towards the table so that some configurations touch it
    qpos = np.array(m.qpos0)
    dist = jax.jit(jax.vmap(lambda q: checker.distance(q, jnp.asarray(qpos, jnp.float32))))(
        jnp.asarray(qs, jnp.float32)
    )
    near = 0
    for q, ours in zip(qs, np.asarray(dist), strict=True):
        full = qpos.copy()
        full[checker.robot.arm_qpos] = q
        true = _c_distance(m, full, checker.obstacles, robot_geoms)
        true = min(true, 1.0)
        if true < 0.2:
            near += 1
            # Never more clearance than there is; at most 3 cm less (the hand box as spheres).
            assert ours <= true + 1e-4, (ours, true)
            assert ours >= true - 0.03 or true < 0, (ours, true)
    assert near >= 4


@pytest.mark.fast_compile
def test_free_and_colliding_configurations(checker, box_model):
    qpos = jnp.asarray(box_model.qpos0, jnp.float32)
    q0 = jnp.asarray(ctl.INIT_QPOS, jnp.float32)
    assert bool(checker.free(q0, qpos))
    q_bad = q0.at[1].set(1.0)  # shoulder down: the hand goes 5 cm into the table edge
    assert not bool(checker.free(q_bad, qpos))
