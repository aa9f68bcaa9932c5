"""The Hybrid Skill Policy at deployment (the paper's Algorithm 1) as a batched state machine.

Every environment is in its own stage and phase:
  connect (0): at a stage's start the initiation pose is predicted (learned `I(o)` or the
      privileged teacher `I^Priv`: a source demo's initiation pose carried to the reference
      object's current pose) and a connect segment is planned (IK + RRT-connect, `Planner`) and
      followed through the joint-position mode (or, with `HSPConfig.connect_osc`, through OSC
      delta poses towards its waypoints' forward kinematics). With replanning on, `I(o)` is
      queried at every step and a new segment is planned from where the arm is whenever the
      paper's pose distance (App. D) to the current target exceeds `replan_threshold` (0.05).
      The phase ends `settle_steps` after the segment's last target (through the OSC, once the
      hand is at its pose);
  skill (1): the stage's skill policy acts (OSC) until the stage terminates: the hand-crafted
      predicate (the main results) or the learned classifier (an option); then the next stage.
      With fine-tuned skills (ReinforceGen), a fine-tuned stage's action is the BC skill's
      plus its residual (`rgen_jax.rl`), clipped to [-1, 1]; with fine-tuned terminations
      (section 4.3), a hand-crafted termination whose success predictor p_i(s) is at most
      `reject_threshold` (0.4) is rejected and the skill goes on;
  done (2): all stages ended; the arm holds.
One control step for the whole batch (`step`) runs the predictions per environment (vmap), then
the planner for just the environments that need a plan (gathered into chunks of `plan_chunk`,
none when no environment does), then one mixed-mode environment step. The variant (HSP-Priv,
HSP, HSP + Replan, learned termination) is a traced `Mode`, so one compiled rollout evaluates
every variant.
Learned models are per stage: K copies of a model with the same architecture, their states
stacked on a leading axis; every stage's model is applied and the current stage's output kept
(weights stay shared across the batch).
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from rgen_jax import geometry
from rgen_jax.demos import hdf5
from rgen_jax.demos import source as src_lib
from rgen_jax.planning import planner as planner_lib
from rgen_jax.policy import networks as nets
from rgen_jax.sim import controller as ctl
from rgen_jax.sim import env as env_lib
from rgen_jax.sim import wrappers

CONNECT, SKILL, DONE = 0, 1, 2
# The success predictors' one input: the privileged state vector (`state_vector`).
SUCCESS_INPUT = "state"


@dataclasses.dataclass(frozen=True)
class HSPConfig:
    """Attributes:
    replan_threshold: pose distance (App. D) that triggers a replan (paper: 0.05).
    settle_steps: control steps the connect phase waits after its last joint target.
    term_threshold: learned termination fires above this probability.
    reject_threshold: a fine-tuned termination is rejected where the stage's success predictor
      p_i(s) is at most this (paper: 0.4).
    selection: source selection of the privileged teacher ("random" or "nearest").
    nearest_k: the k of "nearest".
    plan_chunk: environments planned per vmapped planner call. A step plans only the
      environments that need it, `plan_chunk` at a time, so a step where a few of many
      environments start a stage or replan pays for a chunk, not the batch (0: the whole batch).
    planner: IK / RRT / time-parameterisation settings (as in skill-mode generation).
    connect_osc: follow connect segments through the OSC action space (each step the delta
      pose towards the forward kinematics of the segment's joint target, as MimicGen's
      `target_pose_to_action`) instead of the joint-position mode, so that a whole episode is
      one OSC action sequence (the end-to-end distillation's data, the paper's App. C.6).
    action_noise: standard deviation of Gaussian noise on the arm part of every OSC action
      executed (the end-to-end data's 0.01, App. C.6), clipped to [-1, 1]; 0 adds none.
    osc_arrival: with `connect_osc`, (m, rad): a segment ends when grip_site is this close to
      its last waypoint's pose (and `settle_steps` after the path), or
    osc_extra_steps: control steps after that at the latest.
    """

    replan_threshold: float = 0.05
    settle_steps: int = 5
    term_threshold: float = 0.5
    reject_threshold: float = 0.4
    selection: str = "random"
    nearest_k: int = 3
    plan_chunk: int = 128
    planner: planner_lib.PlannerConfig = planner_lib.PlannerConfig()
    connect_osc: bool = False
    action_noise: float = 0.0
    osc_arrival: tuple[float, float] = (0.01, 0.05)
    osc_extra_steps: int = 40


@struct.dataclass
class Mode:
    """Which HSP variant runs (traced, so one compiled rollout serves all).

    Attributes:
      priv_pose: () bool the privileged teacher predicts initiation poses (HSP-Priv).
      replan: () bool real-time replanning with the learned predictor (HSP + Replan).
      learned_term: () bool the learned termination classifier ends skills.
      finetuned: () bool the fine-tuned models act where they exist (ReinforceGen): skills add
        their residual, the distilled pose predictor replaces the BC one, and the learned
        termination is the classifier trained on fine-tuned rollouts.
      term_ft: () bool fine-tuned terminations: the stages with a success predictor reject
        hand-crafted terminations it scores at most `reject_threshold`.
      pose_noise: () float32 sigma of the paper's initiation-pose noise (App. E.1: position in
        m and axis-angle in rad, each plus N(0, sigma^2)) on the pose a stage starts with (the
        ablation of section 4.1; 0: none), at
      noise_stage: () int32 that stage (-1: every stage).
    Every variant carries the noise fields, so the noise sweep runs the evaluation's program.
    """

    priv_pose: jax.Array
    replan: jax.Array
    learned_term: jax.Array
    finetuned: jax.Array
    term_ft: jax.Array
    pose_noise: jax.Array
    noise_stage: jax.Array


MODE_FLAGS = ("priv_pose", "replan", "learned_term", "finetuned", "term_ft")


def mode(priv_pose=False, replan=False, learned_term=False, finetuned=False, term_ft=False,
         pose_noise=0.0, noise_stage=-1) -> Mode:  # fmt: skip
    flags = (priv_pose, replan, learned_term, finetuned, term_ft)
    return Mode(*(jnp.asarray(x, bool) for x in flags),
                pose_noise=jnp.asarray(pose_noise, jnp.float32),
                noise_stage=jnp.asarray(noise_stage, jnp.int32))  # fmt: skip


def modes(per_env: list[dict]) -> Mode:
    """One Mode per environment, stacked (B,): each dict holds `mode`'s keyword arguments (a
    `VARIANTS` entry, optionally with pose_noise and noise_stage)."""
    return jax.tree.map(lambda *x: jnp.stack(x), *(mode(**kw) for kw in per_env))


# The paper's Table 1 rows, then its ablations: termination fine-tuning alone on HSP-Priv
# (section 5.3) and learned terminations (App. F: BC-trained for HSP, trained on ReinforceGen
# rollouts for ReinforceGen).
VARIANTS = {
    "hsp_priv": dict(priv_pose=True),
    "hsp": dict(),
    "hsp_replan": dict(replan=True),
    "reinforcegen_priv": dict(priv_pose=True, finetuned=True, term_ft=True),
    "reinforcegen": dict(replan=True, finetuned=True, term_ft=True),
    "hsp_priv_term_ft": dict(priv_pose=True, term_ft=True),
    "hsp_replan_learned_term": dict(replan=True, learned_term=True),
    "reinforcegen_learned_term": dict(replan=True, finetuned=True, learned_term=True),
}
# Variants that need fine-tuned skills (`Models.residual`).
FINETUNED_VARIANTS = tuple(k for k, v in VARIANTS.items() if v.get("finetuned"))


@struct.dataclass
class HSPState:
    """The hybrid policy's state in one environment.

    Attributes:
      stage: () int32 current stage (K once all are done).
      phase: () int32 CONNECT, SKILL or DONE.
      need_pose: () bool predict the initiation pose at this step (a stage just began).
      need_plan: () bool plan a connect segment at this step.
      target: (4, 4) current initiation-pose target (world frame).
      targets: (P, 7) joint targets of the current connect segment.
      needed: () int32 steps the current segment takes.
      t: () int32 steps into the current segment.
      grip: () float32 gripper command held during connect (last skill command).
      src: () int32 source demo the privileged teacher carries (per stage).
      stage_done: (K,) bool stages that terminated.
      end_state: (K, D) the privileged state (`nets.STATE_LOWDIM`) at the step each stage
        terminated (zeros where it did not): the success predictors' inputs.
      target_err: (K, 2) per stage, where its skill began (`reached`), how far the pose target
        the connect went to was from the privileged teacher's pose at that step (its source
        kept): position (m), rotation (rad); the replanning study's pose target error.
      reached: (K,) bool stages whose skill phase began.
      success: () bool the task succeeded at some step.
      unstable: () bool the simulation blew up at some step.
      steps: () int32 control steps until success (or so far).
      plans, plan_failures, replans, rejections: () int32 counters (rejections: hand-crafted
        terminations the success predictor turned down).
      rng: PRNG key.
    """

    stage: jax.Array
    phase: jax.Array
    need_pose: jax.Array
    need_plan: jax.Array
    target: jax.Array
    targets: jax.Array
    needed: jax.Array
    t: jax.Array
    grip: jax.Array
    src: jax.Array
    stage_done: jax.Array
    end_state: jax.Array
    target_err: jax.Array
    reached: jax.Array
    success: jax.Array
    unstable: jax.Array
    steps: jax.Array
    plans: jax.Array
    plan_failures: jax.Array
    replans: jax.Array
    rejections: jax.Array
    rng: jax.Array


@struct.dataclass
class Records:
    """Observations sampled along rollouts (`HSP.rollout(record=R)`), R slots per environment.

    Attributes:
      obs: the models' inputs, key -> (R, ...).
      pose: (R, 4, 4) the privileged teacher's initiation pose of the step's stage (with the
        source the teacher chose at the stage's start): the pose distillation's label.
      label: (R,) bool the stage's hand-crafted termination holds (the termination classifier's
        label).
      stage: (R,) int32 the stage.
      valid: (R,) bool the slot holds a sample.
    """

    obs: dict
    pose: jax.Array
    label: jax.Array
    stage: jax.Array
    valid: jax.Array


@struct.dataclass
class Models:
    """Learned models, each kind's K stage states stacked on axis 0 (`nnx.split(model)[1]`).

    Attributes:
      pose, skill, term: stacked `nnx.State`s of the initiation, skill and termination models.
      residual: None, or the fine-tuned skills' residual actors stacked over the K stages
        (`rgen_jax.rl.drq.deployed`); a stage that was not fine-tuned has a zero residual.
      pose_ft: None, or the distilled pose predictors (`rgen_jax.rl.distill`).
      term_ft: None, or the termination classifiers trained on fine-tuned rollouts.
      success: None, or the success predictors p_i(s) (graphdef `nets.SUCCESS`), with
      success_on: (K,) bool the stages whose terminations they fine-tune.
    The fine-tuned models act only under `Mode.finetuned` (`Mode.term_ft` for `success`).
    """

    pose: nnx.State
    skill: nnx.State
    term: nnx.State
    residual: Any = None
    pose_ft: Any = None
    term_ft: Any = None
    success: Any = None
    success_on: Any = None


class HSP:
    """Batched hybrid skill policy for one task.

    Args:
      task: stages, success check, model.
      env: the task's environment (`env.config.terminate_on_success` is ignored: the rollout
        tracks success itself); observations must carry the models' input keys.
      sources: skill segments of the source demos (`build_sources(..., skill_only=True)`),
        for the privileged teacher.
      graphdefs: {"pose", "skill", "term"} -> the models' `nnx.GraphDef` (+ "success", the
        success predictors', with fine-tuned terminations).
      net_config: the models' architecture (GMM sizes).
      config: runtime settings.
      residual: the residual agent (`rgen_jax.rl.drq.DrQ`) whose actors `Models.residual`
        holds, for the fine-tuned variants; None without fine-tuned skills.
    """

    def __init__(self, task, env, sources, graphdefs, net_config, config=HSPConfig(),
                 residual=None):  # fmt: skip
        self.task, self.env, self.sources, self.config = task, env, sources, config
        self.graphdefs, self.net_config = graphdefs, net_config
        self.residual = residual
        self.stages = task.stages()
        self.n_stages = len(self.stages)
        m = task.model
        self.ref_bodies = jnp.asarray([m.body(s.reference_object).id for s in self.stages])
        self.planner = planner_lib.Planner(
            m, config.planner, planner_lib.carried_candidates(np.asarray(self.ref_bodies))
        )
        terms = [s.termination for s in self.stages]
        self._terms = [(lambda d, f=f: f(d)) if f is not None else task.success for f in terms]

    # -- Per-environment pieces -------------------------------------------------------------

    def _apply(self, kind: str, stacked: nnx.State, obs: dict, k: jax.Array) -> jax.Array:
        gd = self.graphdefs[kind]
        outs = jax.vmap(lambda st: nnx.merge(gd, st)(obs))(stacked)
        return outs[jnp.minimum(k, self.n_stages - 1)]

    def _T_ref(self, data, k):
        b = self.ref_bodies[jnp.minimum(k, self.n_stages - 1)]
        return geometry.pose_matrix(data.xpos[b], data.xmat[b].reshape(3, 3))

    def teacher_pose(
        self, rng: jax.Array, data, k: jax.Array, keep: jax.Array | None = None
    ) -> tuple[jax.Array, jax.Array]:
        """I^Priv: (source index, initiation pose) of stage k carried to the object's pose;
        `keep` >= 0 uses that source instead of selecting one."""
        cfg = self.config
        k = jnp.minimum(k, self.n_stages - 1)
        s, seg = src_lib.transformed_segment(
            rng,
            self.sources,
            k,
            self._T_ref(data, k),
            cfg.selection,
            cfg.nearest_k,
            src_lib.held_in_hand(self.sources, data, self.env.robot.eef_site, self.ref_bodies, k),
            keep,
        )
        return s, seg[0]

    def handcrafted_termination(self, data, k: jax.Array) -> jax.Array:
        return jax.lax.switch(jnp.minimum(k, self.n_stages - 1), self._terms, data)

    def success_prob(self, models: Models, obs: dict, k: jax.Array) -> jax.Array:
        """p_k(s): the success predictor's probability that the task succeeds if stage k
        terminates in this state."""
        state = {SUCCESS_INPUT: state_vector(obs)}
        return jax.nn.sigmoid(self._apply(nets.SUCCESS, models.success, state, k)[0])

    def rejects(self, models: Models, obs: dict, k: jax.Array) -> jax.Array:
        """The fine-tuned termination's veto: stage k has a success predictor and it scores
        this state at most `reject_threshold` (T_i(s) = T^r_i(s) [p_i(s) > eps])."""
        on = jnp.asarray(models.success_on)[jnp.minimum(k, self.n_stages - 1)]
        return reject_rule(self.success_prob(models, obs, k), on, self.config.reject_threshold)

    def init(self, rng: jax.Array, state: env_lib.State) -> HSPState:
        """The policy state at an episode's start (stage 0, about to predict)."""
        p = self.config.planner.steps
        z = jnp.zeros((), jnp.int32)
        return HSPState(
            stage=z,
            phase=z,
            need_pose=jnp.ones((), bool),
            need_plan=jnp.zeros((), bool),
            target=jnp.eye(4),
            targets=jnp.zeros((p, 7)),
            needed=z,
            t=z,
            grip=jnp.asarray(-1.0),
            src=z,
            stage_done=jnp.zeros(self.n_stages, bool),
            end_state=jnp.zeros((self.n_stages, state_size(state.obs))),
            target_err=jnp.zeros((self.n_stages, 2)),
            reached=jnp.zeros(self.n_stages, bool),
            success=jnp.zeros((), bool),
            unstable=jnp.zeros((), bool),
            steps=z,
            plans=z,
            plan_failures=z,
            replans=z,
            rejections=z,
            rng=rng,
        )

    def _predict(self, models: Models, md: Mode, h: HSPState, s: env_lib.State) -> HSPState:
        """Initiation pose at a stage's start; with replanning, a fresh prediction every step."""
        rng, rng_t = jax.random.split(h.rng)

        # The learned predictor runs only where it is used (with one Mode for the batch this
        # stays a real branch under vmap and HSP-Priv pays for no pose network).
        def learned():
            def pose(stacked):
                return nets.decode_pose(self._apply(nets.POSE, stacked, s.obs, h.stage))

            if models.pose_ft is None:
                return pose(models.pose)
            return jax.lax.cond(
                md.finetuned, lambda: pose(models.pose_ft), lambda: pose(models.pose)
            )

        T_learned = jax.lax.cond(md.priv_pose, lambda: jnp.eye(4), learned)
        src, T_priv = self.teacher_pose(rng_t, s.data, h.stage)
        start = h.need_pose & (h.phase == CONNECT)
        T_start = jnp.where(md.priv_pose, T_priv, T_learned)
        hit = (md.pose_noise > 0) & ((md.noise_stage < 0) | (md.noise_stage == h.stage))
        noisy = geometry.noisy_pose(T_start, md.pose_noise, jax.random.fold_in(rng_t, 7))
        T_start = jnp.where(hit, noisy, T_start)
        far = geometry.paper_pose_distance(T_learned, h.target) > self.config.replan_threshold
        replan = (h.phase == CONNECT) & ~start & md.replan & ~md.priv_pose & far
        target = jnp.where(start, T_start, jnp.where(replan, T_learned, h.target))
        return h.replace(
            rng=rng,
            target=target,
            src=jnp.where(start, src, h.src),
            need_pose=h.need_pose & ~start,
            need_plan=h.need_plan | start | replan,
            replans=h.replans + replan.astype(jnp.int32),
        )

    def _residual(self, stacked, obs: dict, base: jax.Array, k: jax.Array) -> jax.Array:
        outs = jax.vmap(lambda st: self.residual.residual(st, obs, base))(stacked)
        return outs[jnp.minimum(k, self.n_stages - 1)]

    def _act(
        self, models: Models, md: Mode, h: HSPState, s: env_lib.State
    ) -> tuple[jax.Array, HSPState]:
        cfg = self.net_config
        skill_out = self._apply(nets.SKILL, models.skill, s.obs, h.stage)
        osc = nets.gmm_mode(cfg, skill_out)
        if self.residual is not None and models.residual is not None:
            fine = jax.lax.cond(
                md.finetuned,
                lambda: jnp.clip(osc + self._residual(models.residual, s.obs, osc, h.stage),
                                 -1.0, 1.0),
                lambda: osc,
            )  # fmt: skip
            osc = fine
        in_skill, connecting = h.phase == SKILL, h.phase == CONNECT
        q_target = h.targets[jnp.clip(h.t, 0, h.targets.shape[0] - 1)]
        joint = jnp.concatenate([q_target, h.grip[None]])
        # Done: hold the pose with the last gripper command.
        hold = jnp.zeros(7).at[-1].set(h.grip)
        if self.config.connect_osc:
            hold = jnp.where(connecting, self.connect_osc_action(s.data, q_target, h.grip), hold)
        osc = jnp.where(in_skill, osc, hold)
        if self.config.action_noise > 0:
            noise = self.config.action_noise * jax.random.normal(jax.random.fold_in(h.rng, 2), (6,))
            osc = osc.at[:6].set(jnp.clip(osc[:6] + noise, -1.0, 1.0))
        joint_mode = connecting if not self.config.connect_osc else jnp.zeros((), bool)
        action = env_lib.mixed_action(joint_mode, osc, joint)
        grip = jnp.where(in_skill, jnp.sign(osc[-1]), h.grip)
        return action, h.replace(grip=jnp.where(grip == 0, h.grip, grip))

    def connect_osc_action(self, data, q_target: jax.Array, grip: jax.Array) -> jax.Array:
        """(7,) OSC action from the current grip_site pose towards the pose that the arm
        configuration `q_target` gives it (forward kinematics in the scene of `data`), with
        the gripper command `grip`."""
        idx, ccfg = self.env.robot, self.env.config.controller
        pos, rot = self.planner.ik.eef_pose(q_target, data.qpos)
        cur_pos, cur_rot = data.site_xpos[idx.eef_site], data.site_xmat[idx.eef_site]
        arm = ctl.target_pose_to_action(ccfg, cur_pos, cur_rot.reshape(3, 3), pos, rot)
        return jnp.concatenate([arm, grip[None]])

    def _advance(self, models: Models, md: Mode, h: HSPState, s: env_lib.State) -> HSPState:
        """Phase transitions after the environment stepped to `s`."""
        cfg = self.config
        t = jnp.where(h.phase == CONNECT, h.t + 1, h.t)
        arrived = (h.phase == CONNECT) & (t >= h.needed + cfg.settle_steps)
        if cfg.connect_osc:
            # The OSC lags a joint-speed path (it covers a fraction of each delta per step), so
            # the segment ends once grip_site is at the last waypoint's pose, or
            # `osc_extra_steps` later at the latest.
            q_last = h.targets[jnp.clip(h.needed - 1, 0, h.targets.shape[0] - 1)]
            pos, rot = self.planner.ik.eef_pose(q_last, s.data.qpos)
            site = self.env.robot.eef_site
            dpos = jnp.linalg.norm(s.data.site_xpos[site] - pos)
            drot = geometry.rotation_angle(s.data.site_xmat[site].reshape(3, 3), rot)
            close = (dpos < cfg.osc_arrival[0]) & (drot < cfg.osc_arrival[1])
            arrived = arrived & (close | (t >= h.needed + cfg.settle_steps + cfg.osc_extra_steps))

        def classifier():
            def prob(stacked):
                return jax.nn.sigmoid(self._apply(nets.TERM, stacked, s.obs, h.stage)[0])

            if models.term_ft is None:
                return prob(models.term) > cfg.term_threshold
            p = jax.lax.cond(md.finetuned, lambda: prob(models.term_ft), lambda: prob(models.term))
            return p > cfg.term_threshold

        learned = jax.lax.cond(md.learned_term, classifier, lambda: jnp.zeros((), bool))
        hand = self.handcrafted_termination(s.data, h.stage)
        reject = jnp.zeros((), bool)
        if models.success is not None:
            reject = jax.lax.cond(
                md.term_ft, lambda: self.rejects(models, s.obs, h.stage), lambda: reject
            )
        term = jnp.where(md.learned_term, learned, hand & ~reject)
        in_skill = h.phase == SKILL
        ended = in_skill & term
        rejected = in_skill & ~md.learned_term & hand & reject
        stage = h.stage + ended.astype(jnp.int32)
        this = jnp.arange(self.n_stages) == h.stage
        stage_done = h.stage_done | (ended & this)
        end_state = jnp.where((ended & this)[:, None], state_vector(s.obs), h.end_state)
        _, teacher = self.teacher_pose(h.rng, s.data, h.stage, keep=h.src)
        err = jnp.stack([jnp.linalg.norm(h.target[:3, 3] - teacher[:3, 3]),
                         geometry.rotation_angle(h.target[:3, :3], teacher[:3, :3])])  # fmt: skip
        begins = arrived & this
        target_err = jnp.where(begins[:, None], err, h.target_err)
        phase = jnp.where(arrived, SKILL, h.phase)
        phase = jnp.where(ended, jnp.where(stage >= self.n_stages, DONE, CONNECT), phase)
        success = h.success | s.info["success"]
        phase = jnp.where(success, DONE, phase)
        return h.replace(
            t=t,
            stage=stage,
            phase=phase,
            stage_done=stage_done,
            end_state=end_state,
            target_err=target_err,
            reached=h.reached | begins,
            rejections=h.rejections + rejected.astype(jnp.int32),
            need_pose=h.need_pose | (ended & (stage < self.n_stages)),
            success=success,
            unstable=h.unstable | s.info["unstable"],
            steps=jnp.where(h.success, h.steps, h.steps + 1),
        )

    # -- Batch ------------------------------------------------------------------------------

    def _plan_batch(self, h: HSPState, s: env_lib.State) -> HSPState:
        """Plan for the environments that need it, `plan_chunk` at a time: the environments
        needing a plan are gathered to the front and planned in as many chunks as they fill
        (none when no environment needs one), and the results scattered back."""
        n = h.need_plan.shape[0]
        chunk = min(self.config.plan_chunk or n, n)
        keys = jax.vmap(lambda r: jax.random.fold_in(r, 1))(h.rng)
        attached = jax.vmap(
            lambda k, g, d: planner_lib.held_object(
                self.ref_bodies, k, g, self.task.references_in_hand(d)
            )
        )(h.stage, h.grip, s.data)
        need = h.need_plan
        count = jnp.sum(need)
        # Needing environments first (stable), padded to whole chunks with an out-of-range index.
        order = jnp.argsort(~need, stable=True)
        order = jnp.concatenate([order, jnp.full((-n) % chunk, n, order.dtype)])

        def body(i, acc):
            idx, take = chunk_lanes(order, count, i, chunk, n)
            plan = jax.vmap(self.planner.plan)(
                keys[take], s.data.qpos[take], h.target[take], attached[take]
            )
            targets, needed, ok = acc
            return (
                targets.at[idx].set(plan.targets, mode="drop"),
                needed.at[idx].set(plan.needed, mode="drop"),
                ok.at[idx].set(plan.ok, mode="drop"),
            )

        targets, needed, ok = jax.lax.fori_loop(
            0, (count + chunk - 1) // chunk, body, (h.targets, h.needed, jnp.ones(n, bool))
        )
        return h.replace(
            targets=targets,
            needed=needed,
            t=jnp.where(need, 0, h.t),
            plans=h.plans + need.astype(jnp.int32),
            plan_failures=h.plan_failures + (need & ~ok).astype(jnp.int32),
            need_plan=jnp.zeros_like(need),
        )

    def predict_batch(self, models: Models, md: Mode, h: HSPState, s: env_lib.State) -> HSPState:
        """`_predict` over the batch; `md` is one variant for the whole batch (scalar fields)
        or one per environment ((B,) fields), so that several variants share one batch
        (`evaluation.evaluate`). Per environment, the variant branches become selects, so every
        environment then pays for the pose and termination networks."""
        axis = 0 if jnp.ndim(md.priv_pose) else None
        fn = jax.vmap(lambda mm, hh, ss: self._predict(models, mm, hh, ss), in_axes=(axis, 0, 0))
        return fn(md, h, s)

    def advance_batch(self, models: Models, md: Mode, h: HSPState, s: env_lib.State) -> HSPState:
        """`_advance` over the batch; `md` as in `predict_batch`."""
        axis = 0 if jnp.ndim(md.priv_pose) else None
        fn = jax.vmap(lambda mm, hh, ss: self._advance(models, mm, hh, ss), in_axes=(axis, 0, 0))
        return fn(md, h, s)

    def act_batch(self, models: Models, md: Mode, h: HSPState, s: env_lib.State):
        """Predict, plan, act and step the environments: (h, s) -> (h before the phase
        transitions, s after the step, the (B, 16) mixed-mode actions taken)."""
        h = self.predict_batch(models, md, h, s)
        h = self._plan_batch(h, s)
        axis = 0 if jnp.ndim(md.priv_pose) else None
        action, h = jax.vmap(
            lambda mm, hh, ss: self._act(models, mm, hh, ss), in_axes=(axis, 0, 0)
        )(md, h, s)
        s = jax.vmap(lambda ss, a: self.env.step(ss, a, env_lib.MIXED))(s, action)
        return h, s, action

    def step(self, models: Models, md: Mode, h: HSPState, s: env_lib.State):
        """One control step of the batch: (h (B,), s (B,)) -> (h, s); `md` one variant for the
        batch or one per environment (`predict_batch`)."""
        h, s, _ = self.act_batch(models, md, h, s)
        return self.advance_batch(models, md, h, s), s

    def sample(self, h: HSPState, s: env_lib.State) -> Records:
        """One environment's record of the step that led to `s` (h: the policy state that
        acted), one slot: the models' inputs, the teacher's pose of the stage (its source kept)
        and the stage's hand-crafted termination."""
        keys = self.net_config.cameras + self.net_config.lowdim
        _, pose = self.teacher_pose(h.rng, s.data, h.stage, keep=h.src)
        return Records(
            obs={k: s.obs[k] for k in keys},
            pose=pose,
            label=self.handcrafted_termination(s.data, h.stage),
            stage=h.stage,
            valid=jnp.ones((), bool),
        )

    def empty_records(self, s: env_lib.State, slots: int) -> Records:
        """`slots` empty record slots of one environment (`s`: its state, for the shapes)."""
        one = jax.eval_shape(lambda: self.sample(self.init(jax.random.PRNGKey(0), s), s))
        return jax.tree.map(lambda x: jnp.zeros((slots, *x.shape), x.dtype), one)

    def rollout(
        self,
        models: Models,
        md: Mode,
        keys: jax.Array,
        horizon: int,
        trace: int = 0,
        progress_every: int = 0,
        capture: jax.Array | int = -1,
        record: int = 0,
        trajectory: bool = False,
    ):
        """Episodes from fresh resets for `keys` (B, 2) under `md` (one variant, or one per
        environment). Returns the final policy states; for the first `trace` environments, qpos
        per step (T, trace, nq) for videos (None without); per environment, the state at the
        first step of stage `capture`'s skill phase: (env state (B,), policy state (B,), found
        (B,) bool), found False where the episode never got there stably (`capture` is traced,
        so collecting a stage's start states and evaluating run one compiled program; -1: none);
        and with `record` > 0, per environment `record` connect steps and `record` skill steps
        drawn uniformly from its episode (reservoir sampling, stable steps only): {"connect":
        Records (B, record), "skill": Records (B, record)}, else None. The connect records are
        the pose distillation's data, the skill records the termination classifier's.
        With `progress_every` > 0 the host prints the step and the successes so far every that
        many steps (a batch can run for minutes).
        With `trajectory`, a fifth output: every environment's steps as a dataset stores them
        (`hdf5.record_step` of the state each action was taken in; the OSC part of the mixed
        action as "actions", which is the executed action with `HSPConfig.connect_osc`), with
        "success" and "unstable" after the step and "skill_info" {"phase", "stage"} of the
        acting policy state, each (T, B, ...): the end-to-end distillation's data."""

        def reset(key):
            k_env, k_h = jax.random.split(key)
            s = self.env.reset(k_env)
            return s, self.init(k_h, s)

        s, h = jax.vmap(reset)(keys)
        found = jnp.zeros(keys.shape[0], bool)
        recs = None
        if record:
            empty = jax.vmap(lambda ss: self.empty_records(ss, record))(s)
            zero = jnp.zeros(keys.shape[0], jnp.int32)
            recs = {"connect": (empty, zero), "skill": (empty, zero)}

        def keep_records(recs, h_act, s2, t):
            item = jax.vmap(self.sample)(h_act, s2)
            stable = ~s2.info["unstable"]
            eligible = {
                "connect": (h_act.phase == CONNECT) & ~h_act.need_pose & stable,
                "skill": (h_act.phase == SKILL) & stable,
            }
            out = {}
            for i, (name, (buf, n)) in enumerate(recs.items()):
                keys_t = jax.vmap(lambda r, i=i: jax.random.fold_in(jax.random.fold_in(r, t), i))(
                    h_act.rng
                )
                out[name] = jax.vmap(reservoir_add)(buf, n, keys_t, eligible[name], item)
            return out

        def body(carry, t):
            h, s, found, keep_s, keep_h, recs = carry
            h_act, s2, action = self.act_batch(models, md, h, s)
            if record:
                recs = keep_records(recs, h_act, s2, t)
            h2 = self.advance_batch(models, md, h_act, s2)
            new = (
                ~found
                & (h.phase == CONNECT)
                & (h2.phase == SKILL)
                & (h2.stage == capture)
                & ~h2.unstable
            )
            keep_s, keep_h = wrappers.select_envs(new, (s2, h2), (keep_s, keep_h))
            if progress_every:
                jax.lax.cond(
                    (t + 1) % progress_every == 0,
                    lambda: jax.debug.callback(_print_progress, t + 1, h2.success, horizon=horizon),
                    lambda: None,
                )
            carry = (h2, s2, found | new, keep_s, keep_h, recs)
            traj = None
            if trajectory:
                traj = jax.vmap(lambda ss, a: hdf5.record_step(self.task, self.env, ss, a))(
                    s, action[:, 1:8]
                )
                traj["success"], traj["unstable"] = s2.info["success"], s2.info["unstable"]
                traj["skill_info"] = {"phase": h_act.phase, "stage": h_act.stage}
            return carry, (s2.data.qpos[:trace] if trace else None, traj)

        carry = (h, s, found, s, h, recs)
        (h, _, found, keep_s, keep_h, recs), (qpos, traj) = jax.lax.scan(
            body, carry, jnp.arange(horizon)
        )
        if recs is not None:
            recs = {name: buf for name, (buf, _) in recs.items()}
        if trajectory:
            return h, qpos, (keep_s, keep_h, found), recs, traj
        return h, qpos, (keep_s, keep_h, found), recs


def reservoir_add(buf, n: jax.Array, rng: jax.Array, eligible: jax.Array, item):
    """Reservoir sampling into one environment's R slots: after n eligible items the slots
    hold a uniform sample of min(n, R) of them (the i-th item replaces a random slot with
    probability R / i). Returns (buffer, count)."""
    slots = jax.tree.leaves(buf)[0].shape[0]
    n = n + eligible.astype(jnp.int32)
    j = jax.random.randint(rng, (), 0, jnp.maximum(n, 1))
    slot = jnp.where(n <= slots, n - 1, j)
    write = eligible & (slot < slots)
    slot = jnp.clip(slot, 0, slots - 1)
    buf = jax.tree.map(lambda b, x: b.at[slot].set(jnp.where(write, x, b[slot])), buf, item)
    return buf, n


def state_vector(obs: dict) -> jax.Array:
    """The privileged state of one environment (`nets.STATE_LOWDIM`), one float32 vector."""
    return nets.lowdim_vector(obs, nets.STATE_LOWDIM)


def state_size(obs: dict) -> int:
    return int(sum(np.prod(jnp.shape(obs[k])) for k in nets.STATE_LOWDIM))


def reject_rule(p_success: jax.Array, on: jax.Array, threshold: float = 0.4) -> jax.Array:
    """The paper's termination fine-tuning (section 4.3): a hand-crafted termination is
    rejected where the stage's predictor is on and scores it at most `threshold`."""
    return on & (p_success <= threshold)


def chunk_lanes(
    order: jax.Array, count: jax.Array, i: jax.Array, chunk: int, n: int
) -> tuple[jax.Array, jax.Array]:
    """The lanes of planning chunk `i` of `n` environments, where `order` (n + padding,) holds
    the `count` environments needing a plan first. Returns (scatter, gather) indices (chunk,):
    the environment each lane's plan is written to (n, dropped, for a padding lane) and the one
    whose inputs it plans. A padding lane repeats the chunk's first problem: the vmapped
    planner's loops run until every lane is done, and a copy ends with its original, where
    another environment's target (stale or unreachable) could run the RRT's whole iteration
    budget for nothing."""
    real = i * chunk + jnp.arange(chunk) < count
    lanes = jax.lax.dynamic_slice(order, (i * chunk,), (chunk,))
    return jnp.where(real, lanes, n), jnp.where(real, lanes, order[i * chunk])


def _print_progress(t, success, horizon: int) -> None:
    success = np.asarray(success)
    done = f"{int(success.sum())} of {success.size} succeeded"
    print(f"  step {int(t)}/{horizon}: {done}", flush=True)
