"""RRT-connect and the planner: routes around obstacles, fails cleanly, paths free under C MuJoCo,
ends inside the margin."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgen_jax import geometry
from rgen_jax.planning import collision, rrt
from rgen_jax.planning import planner as planner_lib
from rgen_jax.sim import controller as ctl

LOWER, UPPER = -jnp.ones(7) * 3.0, jnp.ones(7) * 3.0
CENTRE = jnp.zeros(7)


def _ball_free(q):
    return jnp.linalg.norm(q - CENTRE) > 1.0  # a 7-D ball of radius 1 in the middle


def test_edges_checked_together_equal_each_edge_alone():
    """`edges_free` (one checker call for the RRT loop's three edges) gives `edge_free` of each:
    a blocked edge, a free one, and one whose only collision is its last point."""
    out = -1.5 * jnp.ones(7) / jnp.sqrt(7.0)  # 1.5 from the centre
    end = out * 0.99 / 1.5  # radially in, just inside the ball; the 7th of 8 points is outside
    edges = [(out, -out, 50), (out, out + 0.1, 3), (out, end, 8)]
    together = rrt.edges_free(_ball_free, edges)
    alone = [bool(rrt.edge_free(_ball_free, a, b, n)) for a, b, n in edges]
    assert [bool(x) for x in together] == alone == [False, True, False]
    assert bool(rrt.edge_free(_ball_free, out, out + (end - out) * 7 / 8, 7))


@pytest.fixture(scope="module")
def plan_toy():
    cfg = rrt.RRTConfig(capacity=256, max_iters=400)
    return jax.jit(lambda key, a, b: rrt.plan(key, a, b, _ball_free, LOWER, UPPER, cfg))


def test_rrt_routes_around_an_obstacle(plan_toy):
    start, goal = -1.5 * jnp.ones(7) / jnp.sqrt(7.0), 1.5 * jnp.ones(7) / jnp.sqrt(7.0)
    assert not bool(rrt.edge_free(_ball_free, start, goal, 50))  # the straight line is blocked
    res = plan_toy(jax.random.PRNGKey(0), start, goal)
    assert bool(res.success)
    path = np.asarray(res.path)
    np.testing.assert_allclose(path[0], start, atol=1e-6)
    np.testing.assert_allclose(path[-1], goal, atol=1e-6)
    dense = np.concatenate(
        [
            a + np.linspace(0, 1, 50)[:, None] * (b - a)
            for a, b in zip(path[:-1], path[1:], strict=True)
        ]
    )
    assert np.all(np.linalg.norm(dense, axis=-1) > 1.0 - 1e-3)


def test_rrt_reports_an_impossible_goal(plan_toy):
    res = plan_toy(jax.random.PRNGKey(1), -2.0 * jnp.ones(7) / jnp.sqrt(7.0), CENTRE + 0.1)
    assert not bool(res.success)


def test_rrt_takes_the_callers_straight_line_check():
    """`plan(line_ok=...)` (the planner checks the line with its own configurations, one checker
    call) plans as `plan` checking the line itself; the flags given are the ones used."""
    cfg = rrt.RRTConfig(capacity=64, max_iters=200)
    start, goal = -1.5 * jnp.ones(7) / jnp.sqrt(7.0), 1.5 * jnp.ones(7) / jnp.sqrt(7.0)
    line_ok = jax.vmap(_ball_free)(rrt.edge_points(start, goal, rrt.line_points(cfg)))
    assert not bool(jnp.all(line_ok)) and bool(line_ok[-1])  # blocked in the middle only

    @jax.jit
    def plans(key, given):
        def one(flags):
            return rrt.plan(key, start, goal, _ball_free, LOWER, UPPER, cfg, line_ok=flags)

        return rrt.plan(key, start, goal, _ball_free, LOWER, UPPER, cfg), one(line_ok), one(given)

    itself, given, all_free = plans(jax.random.PRNGKey(0), jnp.ones_like(line_ok))
    assert bool(itself.success) and int(itself.iterations) > 0
    for a, b in zip(jax.tree.leaves(itself), jax.tree.leaves(given), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # A line reported free is taken as it is: no RRT iteration, the straight path.
    assert int(all_free.iterations) == 0 and bool(all_free.success)
    straight = jnp.linspace(0.0, 1.0, cfg.waypoints)[:, None] * (goal - start) + start
    np.testing.assert_allclose(np.asarray(all_free.path), np.asarray(straight), atol=1e-6)


def test_joint_targets_respect_the_speed_limit():
    path = jnp.array([[0.0] * 7, [0.5] + [0.0] * 6, [0.5, 0.3] + [0.0] * 5])
    targets, needed = rrt.to_joint_targets(path, 0.1, 12)
    t = np.asarray(targets)
    assert int(needed) == 8
    assert np.all(np.abs(np.diff(t, axis=0)) <= 0.1 + 1e-6)
    np.testing.assert_allclose(t[-1], path[-1], atol=1e-6)
    np.testing.assert_allclose(t[4], [0.5] + [0.0] * 6, atol=1e-6)


@pytest.mark.slow
def test_planned_arm_path_is_free_under_c_mujoco(box_model):
    m = box_model
    checker = collision.CollisionChecker(m, margin=0.01)
    qpos = jnp.asarray(m.qpos0, jnp.float32)
    q0 = jnp.asarray(ctl.INIT_QPOS, jnp.float32)
    goal = q0.at[0].set(0.9).at[1].set(0.75).at[3].set(-1.6)  # hand low, to the robot's left
    lower = jnp.asarray(m.jnt_range[:7, 0], jnp.float32)
    upper = jnp.asarray(m.jnt_range[:7, 1], jnp.float32)
    res = jax.jit(
        lambda key: rrt.plan(key, q0, goal, lambda q: checker.free(q, qpos), lower, upper)
    )(jax.random.PRNGKey(0))
    assert bool(res.success)
    d = mujoco.MjData(m)
    robot = [
        g
        for g in range(m.ngeom)
        if int(m.geom_bodyid[g]) in set(np.asarray(checker.spheres.body).tolist())
    ]
    path = np.asarray(res.path)
    for a, b in zip(path[:-1], path[1:], strict=True):
        for t in np.linspace(0, 1, 10):
            d.qpos[:] = m.qpos0
            d.qpos[:7] = a + t * (b - a)
            mujoco.mj_kinematics(m, d)
            for g1 in robot:
                for g2 in checker.obstacles:
                    assert mujoco.mj_geomDistance(m, d, g1, int(g2), 0.05, None) > 0.0


@pytest.mark.slow
@pytest.mark.fast_compile
def test_planner_relaxes_to_an_end_inside_the_margin_but_not_to_a_deep_goal(box_model):
    """A grasp's initiation pose may sit inside the margin of the object (conservative spheres):
    the plan then keeps that end's clearance (less 1 mm) all along; a goal deeper than
    `end_slack` inside still fails; a start inside the margin first backs out (`retreat`)."""
    m = box_model
    planner = planner_lib.Planner(m)
    cfg = planner.config
    qpos = jnp.asarray(m.qpos0, jnp.float32).at[planner.robot.arm_qpos].set(ctl.INIT_QPOS)
    box = m.body("box").pos
    down = jnp.asarray(np.diag([1.0, -1.0, -1.0]), jnp.float32)
    plan = jax.jit(planner.plan)
    dist = jax.jit(jax.vmap(lambda q: planner.checker.distance(q, qpos)))
    # Grip site 4 cm above the box's centre: the finger spheres 1-2 mm from its top face.
    near = plan(
        jax.random.PRNGKey(0), qpos, geometry.pose_matrix(box + jnp.array([0, 0, 0.04]), down)
    )
    d_goal = float(dist(near.q_goal[None])[0])
    assert 0.0 < d_goal < cfg.margin and not bool(near.goal_free)
    assert bool(near.ok) and bool(near.ends_ok)
    np.testing.assert_allclose(float(near.clearance), d_goal - 1e-3, atol=1e-5)
    assert float(dist(near.targets).min()) > float(near.clearance)
    # Grip site at the box's centre: the fingers deep inside it.
    deep = plan(jax.random.PRNGKey(0), qpos, geometry.pose_matrix(box, down))
    assert float(dist(deep.q_goal[None])[0]) < cfg.margin - cfg.end_slack
    assert bool(deep.ik_ok) and not bool(deep.rrt_ok) and not bool(deep.ok)
    assert not bool(deep.ends_ok)
    # From there (a start as deep: a hand still in what it just let go of) to 8 cm over the box:
    # the path first backs the hand 5 cm out along its own -z (up), then plans on.
    inside = qpos.at[planner.robot.arm_qpos].set(deep.q_goal)
    out = plan(jax.random.PRNGKey(0), inside,
               geometry.pose_matrix(box + jnp.array([0, 0, 0.08]), down))  # fmt: skip
    assert not bool(out.start_free) and bool(out.retreated)
    assert bool(out.ok) and bool(out.ends_ok)
    lift = jax.vmap(lambda q: planner.ik.eef_pose(q, qpos)[0])(out.targets[:3])
    assert np.all(np.diff(np.asarray(lift[:, 2])) > 0.005), lift  # straight up
    np.testing.assert_allclose(np.asarray(lift[:, :2]), np.broadcast_to(box[:2], (3, 2)), atol=0.01)
    # A start only just inside the margin (fingers 1-2 mm over the box) backs out too, and the
    # rest of the path keeps the full margin instead of that start's relaxed clearance.
    shallow = qpos.at[planner.robot.arm_qpos].set(near.q_goal)
    up = plan(jax.random.PRNGKey(0), shallow,
              geometry.pose_matrix(box + jnp.array([0, 0, 0.08]), down))  # fmt: skip
    assert not bool(up.start_free) and bool(up.retreated) and bool(up.ok)
    np.testing.assert_allclose(float(up.clearance), cfg.margin, atol=1e-6)
