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


@pytest.fixture(scope="module")
def threading_model():
    import tasks  # noqa: PLC0415

    return tasks.make("threading", "D0").model


def test_carried_object_checked_alone_as_against_every_body(threading_model):
    """Only the attached body's covering spheres ride with the hand (padded to the largest
    carried body): the same distances as a checker that may carry every obstacle body, within
    the spheres' cover of C MuJoCo's geom distances, and the carried needle is what is closest
    (so a check that dropped it would fail here)."""
    m = threading_model
    needle = m.body("needle_obj").id
    culled = collision.CollisionChecker(m, carried_bodies=(needle,))
    every = collision.CollisionChecker(m, carried_bodies=tuple(sorted({
        int(b) for b in m.geom_bodyid[culled.obstacles]})))  # fmt: skip
    default = collision.CollisionChecker(m)  # the free bodies: needle and tripod
    assert culled._att_center.shape[1] < every._att_center.shape[1]
    rng = np.random.default_rng(0)
    qpos0 = np.asarray(m.qpos0, np.float64)
    qpos0[np.asarray(culled.robot.arm_qpos)] = ctl.INIT_QPOS  # the hand where q puts it
    jnt = m.joint("needle_joint")
    adr = int(m.jnt_qposadr[jnt.id])
    tripod_pos = np.asarray(qpos0[int(m.jnt_qposadr[m.joint("tripod_joint").id]) :][:3])
    robot_bodies = {int(b) for b in np.asarray(culled.spheres.body)}
    robot = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in robot_bodies
             and m.geom_group[g] < 3]  # fmt: skip
    needle_geoms = [int(g) for g in culled.obstacles if m.geom_bodyid[g] == needle]
    others = [int(g) for g in culled.obstacles if m.geom_bodyid[g] != needle]
    dist = jax.jit(lambda c, q, qp: c.distance(q, qp, needle), static_argnums=0)
    q_arm = jnp.asarray(ctl.INIT_QPOS, jnp.float32)
    needle_closest = 0
    for _ in range(4):
        qpos = qpos0.copy()
        qpos[adr : adr + 3] = tripod_pos + rng.uniform([-0.08, -0.08, -0.02], [0.08, 0.08, 0.06])
        qpos[adr + 3 : adr + 7] = rng.normal(size=4) / np.linalg.norm(rng.normal(size=4))
        qp = jnp.asarray(qpos, jnp.float32)
        d_culled, d_every, d_default = (float(dist(c, q_arm, qp)) for c in (culled, every,
                                                                              default))  # fmt: skip
        assert d_culled == pytest.approx(d_every, abs=1e-6)
        assert d_culled == pytest.approx(d_default, abs=1e-6)
        c_needle = _c_distance(m, qpos, others, needle_geoms)
        c_robot = _c_distance(m, qpos, others, robot)
        # Covering spheres are conservative: never farther than the geoms themselves, and a
        # penetration is one (its depth is the spheres', not C MuJoCo's).
        ref = min(c_needle, c_robot)
        assert d_culled <= max(ref, 0.0) + 1e-4
        assert ref >= 0 or d_culled < culled.margin
        if c_needle < c_robot - 0.03:  # the needle is the closest: it was checked
            needle_closest += 1
            assert d_culled < c_robot - 0.01
    assert needle_closest >= 2
