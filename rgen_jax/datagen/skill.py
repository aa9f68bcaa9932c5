"""Skill-mode generation (SkillMimicGen's Hybrid Skill Policy data), one jitted episode per env.

Per stage k (one environment; batch with vmap):
  1. pick a source demo and carry its stage-k *skill* segment (`build_sources(skill_only=True)`)
     along with the reference object's current pose; its first pose is the initiation pose;
  2. IK (`planning.ik`) to the initiation pose from the current arm configuration;
  3. RRT-connect (`planning.rrt`) from here to there, checking the arm (and, while the gripper is
     closed, the previous stage's object, carried rigidly) against the scene;
  4. follow the path through the joint-position mode (the env's mixed mode, so connect and skill
     steps share one scan and one compiled step) until `settle_steps` after its last target, as
     the hybrid policy does (`hsp.HSPConfig.settle_steps`), at most `planner.steps`;
  5. replay the skill segment open loop (OSC targets + action noise, the gripper copied), then
     hold its final target until the stage's `planner.steps + longest segment` steps are used.
The stages are one `lax.scan` (its body compiles once however many stages a task has). Every
step is recorded (`hdf5.record_step`) with its phase (0 connect, 1 skill, 2 holding) and stage.
Failures (IK, plan) are counted per stage and the episode is still run: the success filter
drops it. The HSP supervision per kept episode: the initiation pose of each stage, the skill
steps and the stage's termination signal.
"""

import dataclasses

import jax
import jax.numpy as jnp

from rgen_jax import geometry
from rgen_jax.demos import hdf5
from rgen_jax.demos import source as src_lib
from rgen_jax.planning import planner as planner_lib
from rgen_jax.sim import controller as ctl
from rgen_jax.sim.env import MIXED, mixed_action
from rgen_jax.sim.wrappers import batched_scan


@dataclasses.dataclass(frozen=True)
class SkillGenConfig:
    """Attributes:
    action_noise: std of the noise on the normalised arm actions of the skill replay.
    selection: source selection, "random" or "nearest".
    nearest_k: the k of "nearest".
    per_stage_selection: a new source per stage; False (MimicGen's configs) keeps the first
      stage's source for the whole episode.
    settle_steps: control steps the connect waits after its last joint target before the skill
      starts. Waiting longer is harmful: a held needle slips out of a stationary grasp within
      15-25 steps, so the skill must follow the arrival.
    planner: the connect planner (IK, RRT-connect, time parameterisation); `planner.steps` is
      the most control steps of a connect segment.
    """

    action_noise: float = 0.05
    selection: str = "random"
    nearest_k: int = 3
    per_stage_selection: bool = False
    settle_steps: int = 5
    planner: planner_lib.PlannerConfig = planner_lib.PlannerConfig()


class SkillGen:
    """Builds the per-env skill-mode episode for one task.

    Args:
      task: the task (stages, success); `task.make_env()` must give `env`.
      env: the task's environment (no cameras needed).
      sources: skill segments (`source.build_sources(..., skill_only=True)`).
      config: settings.
    """

    def __init__(self, task, env, sources: src_lib.SourceSegments, config=SkillGenConfig()):
        self.task, self.env, self.sources, self.config = task, env, sources, config
        self.stages = task.stages()
        if len(self.stages) != sources.length.shape[1]:
            raise ValueError(
                f"{len(self.stages)} stages but sources have {sources.length.shape[1]}"
            )
        m = task.model
        self.ref_bodies = [m.body(s.reference_object).id for s in self.stages]
        self.planner = planner_lib.Planner(
            m, config.planner, planner_lib.carried_candidates(self.ref_bodies)
        )
        self.connect_steps = config.planner.steps
        self.skill_steps = int(sources.length.max())  # every stage's skill scan is this long
        self.n_steps = len(self.stages) * (self.connect_steps + self.skill_steps)

    def plan_stage(self, rng: jax.Array, state, k: jax.Array, grip: jax.Array, keep=None):
        """Source selection, IK and RRT-connect for stage `k` from `state` (one env); `keep`
        (() int32, >= 0) is a source to use instead of selecting one.

        Returns the transformed skill segment (L, 4, 4), the source index, the initiation pose
        (4, 4), per-control-step joint targets (planner.steps, 7), plan_ok (IK, RRT and time
        budget all fine) and diagnostics (ik_ok, rrt_ok, steps_needed, start_free, goal_free,
        ends_ok, retreated).
        """
        cfg = self.config
        ref = jnp.asarray(self.ref_bodies, jnp.int32)
        rng_sel, rng_plan = jax.random.split(rng)
        d = state.data
        T_obj = geometry.pose_matrix(d.xpos[ref[k]], d.xmat[ref[k]].reshape(3, 3))
        held = src_lib.held_in_hand(self.sources, d, self.env.robot.eef_site, ref, k)
        s, seg = src_lib.transformed_segment(
            rng_sel, self.sources, k, T_obj, cfg.selection, cfg.nearest_k, held, keep
        )
        T_init = seg[0]
        attached = planner_lib.held_object(ref, k, grip, self.task.references_in_hand(d))
        plan = self.planner.plan(rng_plan, d.qpos, T_init, attached)
        diag = {
            "ik_ok": plan.ik_ok,
            "rrt_ok": plan.rrt_ok,
            "steps_needed": plan.needed,
            "start_free": plan.start_free,
            "goal_free": plan.goal_free,
            "ends_ok": plan.ends_ok,
            "retreated": plan.retreated,
        }
        return seg, s, T_init, plan.targets, plan.ok, diag

    def episodes(self, keys: jax.Array):
        """A batch of episodes from resets for `keys` (B, 2), the stages as one scan
        (`batched_scan`, so its body compiles once).

        Returns, each with a leading batch axis (B, ...): records (T, ...), success (T,),
        unstable (T,), phase (T,) (0 connect, 1 skill, 2 holding after the skill segment ran
        out), stage (T,), and per stage (K,) `plan`: init_pose (K, 4, 4), plan_ok (IK, RRT and
        time budget all fine), ik_ok, rrt_ok, steps_needed, start_free, goal_free, ends_ok,
        retreated; T = K * (planner.steps + longest skill segment).
        """
        cfg, env, src, robot = self.config, self.env, self.sources, self.env.robot
        site = robot.eef_site

        def start(rng):
            rng, rng_env = jax.random.split(rng)
            return env.reset(rng_env), jnp.asarray(-1.0), rng, jnp.asarray(-1, jnp.int32)

        def osc_towards(state, pos, rot):
            d = state.data
            return ctl.target_pose_to_action(
                env.config.controller, d.site_xpos[site], d.site_xmat[site].reshape(3, 3), pos, rot
            )

        def stage_body(carry, k):
            state, grip, rng, kept = carry
            rng, rng_plan, rng_noise = jax.random.split(rng, 3)
            seg, s, T_init, targets, plan_ok, diag = self.plan_stage(
                rng_plan, state, k, grip, None if cfg.per_stage_selection else kept
            )

            length = src.length[s, k]
            n_connect = self.connect_steps
            # The skill starts once the arm has settled at the path's end (or the budget is up).
            n_start = jnp.minimum(diag["steps_needed"] + cfg.settle_steps, n_connect)

            # Connect and skill steps share one scan and one (mixed-mode) physics step, so the
            # episode compiles a single env step.
            def body(carry, xs):
                state, grip = carry
                t, key = xs
                connecting = t < n_start
                u = jnp.clip(t - n_start, 0, length - 1)
                T = seg[u]
                g_skill = src.gripper[s, k, u]
                arm = osc_towards(state, T[:3, 3], T[:3, :3])
                arm = jnp.clip(arm + cfg.action_noise * jax.random.normal(key, (6,)), -1.0, 1.0)
                skill_action = jnp.concatenate([arm, g_skill[None]])
                q_target = targets[jnp.minimum(t, n_connect - 1)]
                joint = jnp.concatenate([q_target, grip[None]])
                nxt = env.step(state, mixed_action(connecting, skill_action, joint), MIXED)
                # A connect step's dataset action: the OSC delta that its motion amounts to.
                moved = osc_towards(
                    state, nxt.data.site_xpos[site], nxt.data.site_xmat[site].reshape(3, 3)
                )
                action = jnp.where(connecting, jnp.concatenate([moved, grip[None]]), skill_action)
                rec = hdf5.record_step(self.task, env, state, action)
                phase = jnp.where(connecting, 0, jnp.where(t - n_start < length, 1, 2))
                grip = jnp.where(connecting, grip, g_skill)
                return (nxt, grip), (rec, nxt.info["success"], nxt.info["unstable"], phase)

            n = n_connect + self.skill_steps
            xs = (jnp.arange(n), jax.random.split(rng_noise, n))
            (state, grip), out = jax.lax.scan(body, (state, grip), xs)
            return (state, grip, rng, s), (out, T_init, plan_ok, diag)

        k_all = jnp.arange(len(self.stages))
        _, (out, init_pose, plan_ok, diag) = batched_scan(stage_body, jax.vmap(start)(keys), k_all)
        # (B, K, steps per stage, ...) -> (B, T, ...)
        records, success, unstable, phase = jax.tree.map(
            lambda x: x.reshape(x.shape[:1] + (-1,) + x.shape[3:]), out
        )
        per_stage = self.connect_steps + self.skill_steps
        stage = jnp.broadcast_to(jnp.repeat(k_all, per_stage), success.shape)
        plan = {"init_pose": init_pose, "plan_ok": plan_ok, **diag}
        return records, success, unstable, phase, stage, plan
