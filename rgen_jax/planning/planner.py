"""IK + RRT-connect + time parameterisation: one connect segment to an end-effector pose.

`Planner.plan` is what both skill-mode generation and the hybrid policy call: from the arm's
current configuration to a grip_site pose, avoiding the scene (and, while one is held, the
grasped object carried rigidly), as per-control-step joint targets for the environment's
joint-position mode. One environment; batch with `jax.vmap`.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
from flax import struct

from rgen_jax.planning import collision
from rgen_jax.planning import ik as ik_lib
from rgen_jax.planning import rrt as rrt_lib
from rgen_jax.sim import controller as ctl


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Attributes:
    steps: length of the returned joint-target sequence (control steps).
    joint_step: largest joint change per control step along the path (rad; 0.08 = 1.6 rad/s).
    margin: clearance to obstacles (m).
    end_slack: how far below `margin` the clearance of a path may fall where its start or goal
      already lies that close (m). The arm is covered by conservative spheres, so a reset pose
      beside a machine, or an initiation pose over the object it is about to grasp, can sit
      inside the margin while the real geoms are apart; the path then keeps the clearance of its
      worse end (less 1 mm) instead of failing. An end deeper than this still fails the plan.
    retreat: where the start lies inside the margin, the path first backs grip_site out this
      far (m) along its own -z (out of a top-down grasp: up; out from under a lid: back),
      straight in joint space, and plans on from there when that leaves the arm clearer. A pod
      just lifted out of a drawer (its covering spheres 2 cm into the drawer's bottom), a hand
      still under a lid it lifted, or fingers beside the drawer handle they pulled start there;
      planned from the start itself, the whole path would keep only that start's clearance and
      could push the drawer shut on its way. 0 turns it off.
    check_chunk: configurations whose distances one pass computes where a plan checks many at
      once (its ends and both straight lines, 323 at the defaults): the passes run in sequence,
      so the check's memory is that of `check_chunk` configurations, not all of them (a batch
      of 2304 plans asked for 27 GB at once on a GPU). 0: all in one pass.
    ik: IK settings.
    rrt: RRT-connect settings.
    """

    steps: int = 60
    joint_step: float = 0.08
    margin: float = 0.005
    end_slack: float = 0.02
    retreat: float = 0.05
    check_chunk: int = 64
    ik: ik_lib.IKConfig = ik_lib.IKConfig()
    rrt: rrt_lib.RRTConfig = rrt_lib.RRTConfig()


@struct.dataclass
class ConnectPlan:
    """Attributes:
    targets: (steps, 7) joint targets, one per control step (the goal held once reached).
    needed: () int32 control steps the path takes at `joint_step`.
    ok: () bool IK, RRT and the time budget all succeeded.
    ik_ok, rrt_ok: () bool the parts of `ok`.
    start_free, goal_free: () bool whether the start / IK goal keep the full margin.
    retreated: () bool the path begins with the straight retreat (`PlannerConfig.retreat`).
    clearance: () the clearance (m) the path was planned with (`PlannerConfig.end_slack`).
    ends_ok: () bool both ends keep that clearance (False: an end lies deeper inside the margin
      than `end_slack` allows, and the RRT cannot succeed).
    q_goal: (7,) the IK solution.
    """

    targets: jax.Array
    needed: jax.Array
    ok: jax.Array
    ik_ok: jax.Array
    rrt_ok: jax.Array
    start_free: jax.Array
    goal_free: jax.Array
    retreated: jax.Array
    clearance: jax.Array
    ends_ok: jax.Array
    q_goal: jax.Array


def chunked_map(fn, xs: jax.Array, chunk: int) -> jax.Array:
    """`jax.vmap(fn)(xs)` over the leading axis, `chunk` rows per pass in sequence (the rows
    padded with the last to a multiple of `chunk`); `chunk` 0 or >= len(xs): one pass."""
    n = xs.shape[0]
    if chunk <= 0 or chunk >= n:
        return jax.vmap(fn)(xs)
    m = -(-n // chunk)
    padded = jnp.concatenate([xs, jnp.broadcast_to(xs[-1:], (m * chunk - n, *xs.shape[1:]))])
    out = jax.lax.map(jax.vmap(fn), padded.reshape(m, chunk, *xs.shape[1:]))
    return out.reshape(m * chunk, *out.shape[2:])[:n]


def carried_candidates(ref_bodies) -> tuple[int, ...]:
    """The bodies `held_object` can return: every stage's reference object but the last's."""
    return tuple(sorted({int(b) for b in ref_bodies[:-1]}))


def held_object(
    ref_bodies: jax.Array, k: jax.Array, grip: jax.Array, in_hand: jax.Array
) -> jax.Array:
    """Body id of the object carried into stage `k`'s connect segment, or -1.

    The previous stage's reference object travels with the hand, and the planner checks it
    along with the arm, while the gripper is closed (`grip` > 0) and both pads touch it
    (`in_hand`, (K,) bool per stage: `Task.references_in_hand`). Closed fingers that pushed
    something (a lid) carry nothing: taking the previous reference object (a whole coffee
    machine) along put it 11 cm inside the mug on its drip plate and no plan could succeed.
    """
    prev = jnp.clip(k - 1, 0, ref_bodies.shape[0] - 1)
    return jnp.where((grip > 0) & (k > 0) & in_hand[prev], ref_bodies[prev], -1)


# Largest joint change (rad) of a retreat: beyond it the IK jumped to another arm posture, and the
# straight joint move there would sweep the arm through the scene.
_RETREAT_JOINT_MAX = 0.5


class Planner:
    """Connect-segment planner for one scene (resolves names and covering spheres once);
    `carried_bodies`: the bodies `plan`'s `attached` may name (`collision.CollisionChecker`)."""

    def __init__(self, model: mujoco.MjModel, config: PlannerConfig = PlannerConfig(),
                 carried_bodies: tuple[int, ...] | None = None):  # fmt: skip
        self.config = config
        self.robot = ctl.RobotIndex.from_model(model)
        self.ik = ik_lib.IK(model, config.ik)
        self.checker = collision.CollisionChecker(model, config.margin, carried_bodies)
        # Jitted so the many collision checks of a plan (RRT, shortcuts, ends) trace it once.
        self._distance_in = jax.jit(self.checker.distance_in)

    def plan(
        self, rng: jax.Array, qpos: jax.Array, T_target: jax.Array, attached: jax.Array | int = -1
    ) -> ConnectPlan:
        """Plan from the arm configuration in `qpos` (full, places the scene) to `T_target`.

        `attached`: body id of a grasped object that moves with the hand (-1: none). Where the
        RRT fails the targets follow the straight joint-space line to the IK solution, so a
        caller that executes them anyway (the hybrid policy) still moves towards the goal;
        `ok` reports the failure.
        """
        cfg = self.config
        rng_ik, rng_back, rng_rrt = jax.random.split(rng, 3)
        q_now = qpos[self.robot.arm_qpos]
        # The goal's IK, and the IK of backing straight out of a start inside the margin (from
        # the start alone: a random restart could only give a far posture, which is refused),
        # as one solver call; the three configurations' clearances and the straight lines to the
        # goal from both candidate starts (the RRT tries the line first) as one checker call
        # (each call site is a copy in the compiled program).
        pos, rot = self.ik.eef_pose(q_now, qpos)
        sol, back = self.ik.solve_many(
            jnp.stack([rng_ik, rng_back]),
            jnp.stack([T_target[:3, 3], pos - cfg.retreat * rot[:, 2]]),
            jnp.stack([T_target[:3, :3], rot]),
            q_now,
            qpos,
            restarts=(None, 0),
        )
        scene = self.checker.scene(qpos, attached)
        distance = self._distance_in
        n_line = rrt_lib.line_points(cfg.rrt)
        d = chunked_map(lambda q: distance(scene, q), jnp.concatenate([
            jnp.stack([q_now, sol.q, back.q]),
            rrt_lib.edge_points(q_now, sol.q, n_line),
            rrt_lib.edge_points(back.q, sol.q, n_line),
        ]), cfg.check_chunk)  # fmt: skip
        d_now, d_goal, d_back = d[0], d[1], d[2]
        # A start inside the margin backs straight out first, where that is a short joint move
        # that leaves the arm clearer.
        retreat = (
            (cfg.retreat > 0)
            & (d_now <= cfg.margin)
            & back.success
            & (d_back > d_now)
            & (jnp.max(jnp.abs(back.q - q_now)) < _RETREAT_JOINT_MAX)
        )
        q_start = jnp.where(retreat, back.q, q_now)
        d_start = jnp.where(retreat, d_back, d_now)
        clearance = jnp.clip(
            jnp.minimum(d_start, d_goal) - 1e-3, cfg.margin - cfg.end_slack, cfg.margin
        )

        d_line = jnp.where(retreat, d[3 + n_line :], d[3 : 3 + n_line])

        def free(q):
            return distance(scene, q) > clearance

        plan = rrt_lib.plan(
            rng_rrt, q_start, sol.q, free, self.ik.lower, self.ik.upper, cfg.rrt,
            line_ok=d_line > clearance,
        )  # fmt: skip
        line = jnp.linspace(0.0, 1.0, cfg.rrt.waypoints)[:, None] * (sol.q - q_start) + q_start
        path = jnp.where(plan.success, plan.path, line)
        # The retreat leg (none where q_start is q_now: a zero-length first segment).
        path = jnp.concatenate([q_now[None], path])
        targets, needed = rrt_lib.to_joint_targets(path, cfg.joint_step, cfg.steps)
        return ConnectPlan(
            targets=targets,
            needed=needed,
            ok=sol.success & plan.success & (needed <= cfg.steps),
            ik_ok=sol.success,
            rrt_ok=plan.success,
            start_free=d_now > cfg.margin,
            goal_free=d_goal > cfg.margin,
            retreated=retreat,
            clearance=clearance,
            ends_ok=jnp.minimum(d_start, d_goal) > clearance,
            q_goal=sol.q,
        )
