"""The hybrid policy's state machine: predictions, replanning threshold, phase transitions."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

import tasks
from rgen_jax import geometry
from rgen_jax.demos import hdf5
from rgen_jax.demos import source as src_lib
from rgen_jax.planning import planner as planner_lib
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.sim.env import EnvConfig

CFG = nets.NetConfig(cameras=(), lowdim=("robot0_eef_pos",), hidden=(8,))


def _constant_pose_model(pos):
    """A pose model whose output is `pos` with identity rotation, whatever it observes."""
    m = nets.HSPNet(nets.POSE, CFG, 3, nnx.Rngs(0))
    m.out.kernel[...] = jnp.zeros_like(m.out.kernel[...])
    m.out.bias[...] = jnp.array([0, 0, 0, 1.0, 0, 0, 0, 1.0, 0])
    m.pos_mean[...] = jnp.asarray(pos, jnp.float32)
    return m


def _stack(models):
    states = [nnx.split(m)[1] for m in models]
    return nnx.split(models[0])[0], jax.tree.map(lambda *x: jnp.stack(x), *states)


@pytest.fixture(scope="module")
def setup():
    task = tasks.make(
        "threading", "D0", env_config=EnvConfig(cameras=(), terminate_on_success=False)
    )
    env = task.make_env()
    K = len(task.stages())
    # One "source": per stage an initiation pose 10 cm above the reference object.
    T_obj = np.tile(np.eye(4), (1, K, 1, 1))
    T_eef = np.tile(np.eye(4), (1, K, 3, 1, 1))
    T_eef[..., 2, 3] = 0.1
    sources = src_lib.SourceSegments(
        T_world_eef=jnp.asarray(T_eef, jnp.float32),
        gripper=-jnp.ones((1, K, 3)),
        length=jnp.full((1, K), 3, jnp.int32),
        T_world_obj=jnp.asarray(T_obj, jnp.float32),
        start=jnp.zeros((1, K), jnp.int32),
    )
    gd_pose, pose = _stack([_constant_pose_model([0.1, 0.2, 0.9]) for _ in range(K)])
    gd_skill, skill = _stack([nets.HSPNet(nets.SKILL, CFG, 3, nnx.Rngs(k)) for k in range(K)])
    gd_term, term = _stack([nets.HSPNet(nets.TERM, CFG, 3, nnx.Rngs(k)) for k in range(K)])
    graphdefs = {nets.POSE: gd_pose, nets.SKILL: gd_skill, nets.TERM: gd_term}
    policy = hsp_lib.HSP(task, env, sources, graphdefs, CFG)
    models = hsp_lib.Models(pose=pose, skill=skill, term=term)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    return task, policy, models, state


@pytest.mark.fast_compile
def test_stage_start_predicts_with_the_teacher_or_the_learned_model(setup):
    task, policy, models, state = setup
    h = policy.init(jax.random.PRNGKey(1), state)
    predict = jax.jit(policy._predict)
    priv = predict(models, hsp_lib.mode(priv_pose=True), h, state)
    needle = task.model.body(task.stages()[0].reference_object).id
    T_needle = geometry.pose_matrix(state.data.xpos[needle], state.data.xmat[needle].reshape(3, 3))
    np.testing.assert_allclose(priv.target, T_needle @ geometry.pose_matrix(
        jnp.array([0, 0, 0.1]), jnp.eye(3)), atol=1e-5)  # fmt: skip
    assert bool(priv.need_plan) and not bool(priv.need_pose)
    learned = predict(models, hsp_lib.mode(), h, state)
    np.testing.assert_allclose(learned.target[:3, 3], [0.1, 0.2, 0.9], atol=1e-5)
    np.testing.assert_allclose(learned.target[:3, :3], np.eye(3), atol=1e-6)


def test_replanning_triggers_exactly_above_the_threshold(setup):
    """In transit the learned prediction (0.1, 0.2, 0.9) is compared with the current target by
    the paper's distance: a target 4.9 cm away keeps the plan, 5.1 cm away replans."""
    _, policy, models, state = setup
    predict = jax.jit(policy._predict)
    h = policy.init(jax.random.PRNGKey(1), state).replace(need_pose=jnp.zeros((), bool))
    for offset, expect in ((0.049, False), (0.051, True)):
        target = geometry.pose_matrix(jnp.array([0.1, 0.2, 0.9 + offset]), jnp.eye(3))
        hh = h.replace(target=target)
        out = predict(models, hsp_lib.mode(replan=True), hh, state)
        assert bool(out.need_plan) == expect, offset
        assert int(out.replans) == int(expect)
        np.testing.assert_allclose(out.target[2, 3], 0.9 if expect else 0.9 + offset, atol=1e-6)
        # The same under vmap, as the batched rollout runs it (Mode stays unbatched).
        pair = jax.tree.map(lambda x: jnp.stack([x, x]), (hh, state))
        vout = jax.jit(jax.vmap(policy._predict, in_axes=(None, None, 0, 0)))(
            models, hsp_lib.mode(replan=True), *pair
        )
        assert vout.need_plan.tolist() == [expect, expect]
        # Without replanning (or with the teacher) nothing changes in transit.
        for md in (hsp_lib.mode(), hsp_lib.mode(priv_pose=True, replan=True)):
            assert not bool(predict(models, md, hh, state).need_plan)


def test_phases_advance_connect_skill_next_stage_done(setup):
    """Connect ends settle_steps after the path; a terminated skill starts the next stage's
    connect; the last stage's termination ends the episode."""
    task, policy, models, state = setup
    K = len(task.stages())
    advance = jax.jit(policy._advance)
    md = hsp_lib.mode()
    h = policy.init(jax.random.PRNGKey(1), state).replace(
        need_pose=jnp.zeros((), bool), needed=jnp.asarray(3)
    )
    settle = policy.config.settle_steps
    for t in range(3 + settle - 1):
        h = advance(models, md, h, state)
        assert int(h.phase) == hsp_lib.CONNECT, t
    assert not bool(h.reached.any())
    before = h
    h = advance(models, md, h, state)
    assert int(h.phase) == hsp_lib.SKILL
    # The skill began: the target the connect went to (here the identity) is scored against
    # the teacher's pose of the stage's kept source at this state.
    _, teacher = jax.jit(policy.teacher_pose)(h.rng, state.data, 0, keep=h.src)
    assert h.reached.tolist() == [True, False]
    np.testing.assert_allclose(h.target_err[0, 0], np.linalg.norm(teacher[:3, 3]), rtol=1e-5)
    angle = np.arccos(np.clip((np.trace(np.asarray(teacher[:3, :3])) - 1) / 2, -1, 1))
    np.testing.assert_allclose(h.target_err[0, 1], angle, atol=1e-3)
    np.testing.assert_array_equal(h.target_err[1], [0.0, 0.0])
    exact = advance(models, md, before.replace(target=teacher), state)
    np.testing.assert_allclose(exact.target_err[0], [0.0, 0.0], atol=1e-3)
    # Nothing is grasped at a reset: the hand-crafted grasp termination keeps the skill going.
    h2 = advance(models, md, h, state)
    assert int(h2.phase) == hsp_lib.SKILL and int(h2.stage) == 0
    # The learned classifier, when selected, decides instead: one that always says "done".
    sure = nets.HSPNet(nets.TERM, CFG, 3, nnx.Rngs(0))
    sure.out.kernel[...] = jnp.zeros_like(sure.out.kernel[...])
    sure.out.bias[...] = jnp.array([5.0])
    _, term = _stack([sure] * K)
    h_l = advance(models.replace(term=term), hsp_lib.mode(learned_term=True), h, state)
    assert int(h_l.stage) == 1 and int(h_l.phase) == hsp_lib.CONNECT
    assert int(advance(models.replace(term=term), md, h, state).stage) == 0
    # Force each stage's hand-crafted termination to fire.
    policy._terms, saved = [lambda d: jnp.ones((), bool)] * K, policy._terms
    try:
        advance = jax.jit(policy._advance)
        h3 = advance(models, md, h, state)
        assert int(h3.stage) == 1 and int(h3.phase) == hsp_lib.CONNECT
        assert bool(h3.need_pose) and h3.stage_done.tolist() == [True, False]
        h3 = h3.replace(phase=jnp.asarray(hsp_lib.SKILL), need_pose=jnp.zeros((), bool))
        h4 = advance(models, md, h3, state)
        assert int(h4.stage) == K and int(h4.phase) == hsp_lib.DONE
        assert h4.stage_done.tolist() == [True, True] and not bool(h4.need_pose)
    finally:
        policy._terms = saved


def test_variants_per_environment_match_each_variant_alone(setup):
    """Evaluation pools variants in one batch (a Mode per environment): each environment must
    predict and advance exactly as a batch of its variant alone would."""
    _, policy, models, state = setup
    names = ["hsp_priv", "hsp", "hsp_replan", "hsp_replan_learned_term"]
    mds = [hsp_lib.mode(**hsp_lib.VARIANTS[n]) for n in names]
    pooled = jax.tree.map(lambda *x: jnp.stack(x), *mds)
    h0 = policy.init(jax.random.PRNGKey(1), state)
    # Environment 2 is in transit 6 cm from the learned prediction (replans), the others start.
    far = geometry.pose_matrix(jnp.array([0.1, 0.2, 0.96]), jnp.eye(3))
    hs = [h0, h0, h0.replace(need_pose=jnp.zeros((), bool), target=far), h0]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *hs)
    states = jax.tree.map(lambda x: jnp.stack([x] * len(names)), state)
    predict, advance = jax.jit(policy.predict_batch), jax.jit(policy.advance_batch)
    together = predict(models, pooled, batch, states)
    for i, md in enumerate(mds):
        alone = predict(models, md, batch, states)
        for a, b in zip(jax.tree.leaves(together), jax.tree.leaves(alone), strict=True):
            np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b)[i])
    assert together.replans.tolist() == [0, 0, 1, 0]
    stepped = together.replace(phase=jnp.full(len(names), hsp_lib.SKILL))
    together = advance(models, pooled, stepped, states)
    for i, md in enumerate(mds):
        alone = advance(models, md, stepped, states)
        for a, b in zip(jax.tree.leaves(together), jax.tree.leaves(alone), strict=True):
            np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b)[i])


def test_chunked_planning_plans_exactly_the_environments_that_need_it(setup):
    """Plans are computed `plan_chunk` environments at a time for just the environments that
    need one; the result must equal planning the whole batch, and the others stay untouched."""
    _, policy, _, state = setup
    steps = policy.config.planner.steps

    def stand_in(rng, qpos, T_target, attached):
        # Depends on every input, so a gather or scatter mix-up changes the result.
        base = T_target[0, 3] + qpos[0] + attached + jax.random.uniform(rng)
        return planner_lib.ConnectPlan(
            targets=jnp.full((steps, 7), base),
            needed=jnp.asarray(base * 100, jnp.int32),
            ok=base > 0.5,
            ik_ok=jnp.ones((), bool),
            rrt_ok=jnp.ones((), bool),
            start_free=jnp.ones((), bool),
            goal_free=jnp.ones((), bool),
            retreated=jnp.zeros((), bool),
            clearance=jnp.asarray(0.005),
            ends_ok=jnp.ones((), bool),
            q_goal=jnp.zeros(7),
        )

    n = 5
    hs = [
        policy.init(jax.random.PRNGKey(i), state).replace(
            target=geometry.pose_matrix(jnp.array([0.1 * i, 0, 0]), jnp.eye(3)),
            need_plan=jnp.asarray(i in (0, 2, 4)),
            t=jnp.asarray(7),
            needed=jnp.asarray(-1),
        )
        for i in range(n)
    ]
    h = jax.tree.map(lambda *x: jnp.stack(x), *hs)
    states = jax.tree.map(lambda x: jnp.stack([x] * n), state)
    out = {}
    saved = policy.planner.plan, policy.config
    try:
        policy.planner.plan = stand_in
        for chunk in (0, 2):
            policy.config = dataclasses.replace(saved[1], plan_chunk=chunk)
            out[chunk] = jax.jit(policy._plan_batch)(h, states)
    finally:
        policy.planner.plan, policy.config = saved
    whole, chunked = out[0], out[2]
    need = np.asarray(h.need_plan)
    for name in ("targets", "needed", "t", "plans", "plan_failures", "need_plan"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name), name)
    np.testing.assert_array_equal(np.asarray(chunked.needed)[~need], -1)
    np.testing.assert_array_equal(np.asarray(chunked.t), np.where(need, 0, 7))
    assert np.asarray(chunked.plans).tolist() == need.astype(int).tolist()
    assert not np.asarray(chunked.need_plan).any()
    # Each planned environment got the plan of its own inputs (nothing is held at a reset).
    for i in np.flatnonzero(need):
        key = jax.random.fold_in(h.rng[i], 1)
        expect = stand_in(key, states.data.qpos[i], h.target[i], -1)
        np.testing.assert_allclose(chunked.targets[i], expect.targets, rtol=1e-6)


def test_padding_lanes_repeat_their_chunks_first_problem():
    """Chunk lanes past the needing environments are dropped on scatter (index n) and plan a
    copy of the chunk's first problem, never another environment's (a stale or unreachable
    target would keep the vmapped RRT running its whole budget for nothing)."""
    need = jnp.array([True, False, True, True, False])  # n = 5, chunk 2: one padding slot
    order = jnp.concatenate([jnp.argsort(~need, stable=True), jnp.array([5])])
    count = jnp.sum(need)
    lanes = [jax.tree.map(np.asarray, hsp_lib.chunk_lanes(order, count, i, 2, 5)) for i in (0, 1)]
    assert [s.tolist() for s, _ in lanes] == [[0, 2], [3, 5]]
    assert [g.tolist() for _, g in lanes] == [[0, 2], [3, 3]]  # not env 4, which needs none


def _constant_term_model(logit, lowdim=("robot0_eef_pos",), size=3):
    cfg = nets.NetConfig(cameras=(), lowdim=lowdim, hidden=(8,))
    m = nets.HSPNet(nets.TERM, cfg, size, nnx.Rngs(0))
    m.out.kernel[...] = jnp.zeros_like(m.out.kernel[...])
    m.out.bias[...] = jnp.array([logit])
    return m


def test_fine_tuned_termination_rejects_what_the_success_predictor_doubts(setup):
    """T_i(s) = T^r_i(s) [p_i(s) > 0.4]: with every hand-crafted termination firing, a stage
    whose predictor says p = 0.3 is rejected (the skill goes on, counted), p = 0.6 terminates;
    a stage without a predictor and the variants without term_ft terminate regardless; the
    state of an accepted termination is kept for the success predictor's data."""
    task, policy, models, state = setup
    K = len(task.stages())
    size = hsp_lib.state_size(state.obs)
    h = policy.init(jax.random.PRNGKey(1), state).replace(
        need_pose=jnp.zeros((), bool), phase=jnp.asarray(hsp_lib.SKILL)
    )
    assert h.end_state.shape == (K, size)
    policy._terms, saved = [lambda d: jnp.ones((), bool)] * K, policy._terms
    try:
        cases = [(0.3, True, True, True), (0.6, True, True, False),
                 (0.3, False, True, False), (0.3, True, False, False)]  # fmt: skip
        for p, on, term_ft, rejected in cases:
            logit = float(np.log(p / (1 - p)))
            gd, success = _stack([_constant_term_model(logit, (hsp_lib.SUCCESS_INPUT,), size)] * K)
            policy.graphdefs[nets.SUCCESS] = gd
            m = models.replace(success=success, success_on=jnp.asarray([on] * K))
            out = jax.jit(policy._advance)(m, hsp_lib.mode(term_ft=term_ft), h, state)
            assert int(out.stage) == (0 if rejected else 1), (p, on, term_ft)
            assert int(out.rejections) == int(rejected)
            kept = np.asarray(out.end_state[0])
            want = np.asarray(hsp_lib.state_vector(state.obs))
            np.testing.assert_array_equal(kept, np.zeros(size) if rejected else want)
    finally:
        policy._terms = saved
        del policy.graphdefs[nets.SUCCESS]


def test_fine_tuned_models_act_only_in_the_fine_tuned_variants(setup):
    """The distilled pose predictor replaces the BC one under `finetuned` alone, and the
    classifier trained on fine-tuned rollouts replaces the BC one under `finetuned` +
    `learned_term` alone."""
    task, policy, models, state = setup
    K = len(task.stages())
    _, pose_ft = _stack([_constant_pose_model([0.3, 0.2, 0.9]) for _ in range(K)])
    _, never = _stack([_constant_term_model(-5.0)] * K)
    _, always = _stack([_constant_term_model(5.0)] * K)
    m = models.replace(pose_ft=pose_ft, term=never, term_ft=always)
    h = policy.init(jax.random.PRNGKey(1), state)
    predict = jax.jit(policy._predict)
    for md, x in ((hsp_lib.mode(), 0.1), (hsp_lib.mode(finetuned=True), 0.3)):
        np.testing.assert_allclose(predict(m, md, h, state).target[0, 3], x, atol=1e-5)
    skill = h.replace(need_pose=jnp.zeros((), bool), phase=jnp.asarray(hsp_lib.SKILL))
    advance = jax.jit(policy._advance)
    assert int(advance(m, hsp_lib.mode(learned_term=True), skill, state).stage) == 0
    both = hsp_lib.mode(learned_term=True, finetuned=True)
    assert int(advance(m, both, skill, state).stage) == 1


def test_records_label_with_the_teacher_pose_of_the_kept_source(setup):
    """A record holds the models' inputs, the teacher's initiation pose of the step's stage
    with the source chosen at the stage's start, and the hand-crafted termination."""
    task, policy, models, state = setup
    h = policy.init(jax.random.PRNGKey(1), state)
    h = jax.jit(policy._predict)(models, hsp_lib.mode(priv_pose=True), h, state)
    rec = jax.jit(policy.sample)(h, state)
    np.testing.assert_allclose(rec.pose, h.target, atol=1e-6)
    np.testing.assert_array_equal(rec.obs["robot0_eef_pos"], state.obs["robot0_eef_pos"])
    assert not bool(rec.label) and int(rec.stage) == 0 and bool(rec.valid)


def test_reservoir_keeps_a_uniform_sample_of_the_eligible_steps():
    """R slots over n eligible steps: the first R fill the slots in order, after that every
    eligible step is kept with probability R / n (measured over 4000 independent runs);
    ineligible steps are never kept."""
    slots, steps, runs = 4, 40, 4000

    def one(key):
        buf, n = {"t": jnp.full((slots,), -1)}, jnp.zeros((), jnp.int32)

        def body(carry, t):
            buf, n = carry
            eligible = t % 2 == 0  # the odd steps are not eligible
            out = hsp_lib.reservoir_add(buf, n, jax.random.fold_in(key, t), eligible, {"t": t})
            return out, None

        (buf, n), _ = jax.lax.scan(body, (buf, n), jnp.arange(steps))
        return buf["t"], n

    kept, n = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(0), runs))
    kept = np.asarray(kept)
    assert np.all(np.asarray(n) == steps // 2) and np.all(kept % 2 == 0)
    assert len({tuple(sorted(r)) for r in kept[:50]}) > 1 and np.all(kept >= 0)
    freq = np.bincount(kept.reshape(-1), minlength=steps)[::2] / runs
    np.testing.assert_allclose(freq, slots / (steps // 2), atol=0.03)

    def short(key):  # fewer eligible steps than slots: kept in order, the rest empty
        buf, n = {"t": jnp.full((slots,), -1)}, jnp.zeros((), jnp.int32)
        for t in range(3):
            buf, n = hsp_lib.reservoir_add(buf, n, key, jnp.asarray(True), {"t": jnp.asarray(t)})
        return buf["t"]

    np.testing.assert_array_equal(short(jax.random.PRNGKey(0)), [0, 1, 2, -1])


@pytest.mark.slow
def test_osc_connect_trajectories_replay_as_valid_robomimic_files(setup, tmp_path):
    """With `connect_osc` a rollout is one OSC action sequence (the end-to-end data): the
    connect segment hands over to the skill with grip_site at its last waypoint's pose (within
    the 1 cm and 0.05 rad of `osc_arrival`, before `osc_extra_steps` ran out), and the recorded
    trajectories, written as a robomimic file, replay open loop from the same resets to the
    recorded states."""
    task, policy, models, state = setup
    env = policy.env
    config = dataclasses.replace(policy.config, connect_osc=True)
    osc = hsp_lib.HSP(task, env, policy.sources, policy.graphdefs, CFG, config)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    # A segment takes at most planner.steps (60) + settle_steps (5) + osc_extra_steps (40).
    horizon = 110
    rollout = jax.jit(
        lambda keys: osc.rollout(
            models, hsp_lib.mode(priv_pose=True), keys, horizon, trajectory=True
        )  # fmt: skip
    )
    h, _, _, _, traj = jax.device_get(rollout(keys))
    traj = jax.tree.map(lambda x: np.swapaxes(np.asarray(x), 0, 1), traj)  # (B, T, ...)
    phase, stage = traj["skill_info"]["phase"], traj["skill_info"]["stage"]
    firsts = []
    for i in range(len(keys)):
        # The teacher's one plan of stage 0, then its skill (the untrained one never grasps).
        first = int(np.argmax(phase[i] == hsp_lib.SKILL))
        firsts.append(first)
        assert first > config.settle_steps and (phase[i, :first] == hsp_lib.CONNECT).all()
        assert (stage[i] == 0).all() and int(h.plans[i]) == 1
        q_last = h.targets[i, int(h.needed[i]) - 1]
        qpos0 = jnp.asarray(traj["states"][i, 0, : task.model.nq])
        pos, rot = osc.planner.ik.eef_pose(jnp.asarray(q_last), qpos0)
        eef = traj["datagen_info"]["eef_pose"][i, first]
        err = float(np.linalg.norm(eef[:3, 3] - np.asarray(pos)))
        ang = np.degrees(float(geometry.rotation_angle(jnp.asarray(eef[:3, :3]), rot)))
        assert err < 0.01 and ang < np.degrees(0.05), (i, err, ang)
        budget = int(h.needed[i]) + config.settle_steps + config.osc_extra_steps
        assert first < budget, (i, first, budget)  # arrived, not timed out
        moved = np.linalg.norm(eef[:3, 3] - traj["datagen_info"]["eef_pose"][i, 0, :3, 3])
        assert moved > 0.05, moved
    assert np.abs(traj["actions"]).max() <= 1.0 and traj["actions"].shape[-1] == 7
    assert not traj["unstable"].any()
    keep = ("obs", "actions", "states", "datagen_info", "skill_info")
    demos = [jax.tree.map(lambda x, i=i: x[i], {k: traj[k] for k in keep}) for i in range(2)]
    path = hdf5.write_demos(tmp_path / "e2e.hdf5", demos, {"task": task.name, "variant": "D0"})
    hdf5.validate(path)
    read, _ = hdf5.read_demos(path)

    @jax.jit
    def replay(key, actions):
        s = env.reset(jax.random.split(key)[0])
        return jax.lax.scan(lambda s, a: (env.step(s, a), s.data.qpos), s, actions)[1]

    nq = task.model.nq
    for i, demo in enumerate(read):
        qpos = np.asarray(replay(keys[i], jnp.asarray(demo["actions"])))
        # Closed loop and open loop are two compiled programs: float round-off, which contacts
        # amplify once the untrained skill knocks the needle (it ran 5 cm apart within 30 steps
        # of a push), so the whole scene is compared through the connect segment, the arm to
        # the end.
        robot = np.concatenate([env.robot.arm_qpos, env.robot.finger_qpos])
        np.testing.assert_allclose(qpos[:, robot], demo["states"][:, robot], atol=5e-3)
        n = firsts[i] + 1
        np.testing.assert_allclose(qpos[:n], demo["states"][:n, :nq], atol=1e-3)
