"""Residual RL: the replay buffer's n-step sampling, the residual agent, learning on a toy reach."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgen_jax.rl import drq, finetune, loop
from rgen_jax.rl import replay as rp

GAMMA = 0.9


def _buffer(rewards, terminal, done, capacity):
    """One environment's transitions written in order; obs and next_obs carry the step index."""
    example = {
        "obs": {"t": jnp.zeros(1)},
        "residual": jnp.zeros((1, 2)),
        "reward": jnp.zeros(1),
        "terminal": jnp.zeros(1, bool),
        "done": jnp.zeros(1, bool),
        "next_obs": {"t": jnp.zeros(1)},
    }
    buf = rp.init(example, capacity)
    for t, (r, term, d) in enumerate(zip(rewards, terminal, done, strict=True)):
        buf = rp.add(
            buf,
            {
                "obs": {"t": jnp.array([t], jnp.float32)},
                "residual": jnp.full((1, 2), float(t)),
                "reward": jnp.array([r], jnp.float32),
                "terminal": jnp.array([term]),
                "done": jnp.array([d]),
                "next_obs": {"t": jnp.array([t + 0.5], jnp.float32)},
            },
        )
    return buf


def _by_start(sample):
    out = {}
    for i, t in enumerate(np.asarray(sample["obs"]["t"])):
        row = (float(sample["reward"][i]), float(sample["discount"][i]),
               float(sample["next_obs"]["t"][i]))  # fmt: skip
        assert out.setdefault(int(t), row) == row  # one start, one answer
        assert np.all(np.asarray(sample["residual"][i]) == t)  # the start step's own action
    return out


def test_n_step_returns_stop_at_episode_ends():
    # Steps 0-2 are one episode ending in a terminal state (success), 3-4 one ending out of
    # time, 5-7 a third still running.
    rewards = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    terminal = [False, False, True, False, False, False, False, False]
    done = [False, False, True, False, True, False, False, False]
    buf = _buffer(rewards, terminal, done, capacity=8)
    got = _by_start(rp.sample(buf, jax.random.PRNGKey(0), 512, n_step=3, discount=GAMMA))
    g = GAMMA
    want = {
        0: (1 + 2 * g + 3 * g**2, 0.0, 2.5),  # window 0-2 ends terminal: no bootstrap
        1: (2 + 3 * g, 0.0, 2.5),  # stops at the terminal step 2
        2: (3.0, 0.0, 2.5),
        3: (4 + 5 * g, g**2, 4.5),  # out of time at step 4: bootstraps from its next obs
        4: (5.0, g, 4.5),
        5: (6 + 7 * g + 8 * g**2, g**3, 7.5),  # a full window
    }
    assert set(got) == set(want)  # starts 6 and 7 have no complete window yet
    for t, (r, disc, nxt) in want.items():
        np.testing.assert_allclose(got[t], (r, disc, nxt), rtol=1e-6, err_msg=f"start {t}")


def test_buffer_wraps_and_samples_only_written_complete_windows():
    # Capacity 4, six steps: slots now hold steps 2-5; with n = 2 the window of step 5 is
    # incomplete, so starts are 2, 3 and 4 only.
    buf = _buffer([0.0] * 6, [False] * 6, [False] * 6, capacity=4)
    assert int(buf.count) == 4 and int(buf.ptr) == 2
    starts = set(_by_start(rp.sample(buf, jax.random.PRNGKey(1), 256, 2, GAMMA)))
    assert starts == {2, 3, 4}
    assert int(rp.num_samplable(buf, 2)) == 3
    # Partly filled: three of ten slots written, n = 1 -> starts 0, 1, 2.
    buf = _buffer([0.0] * 3, [False] * 3, [False] * 3, capacity=10)
    assert set(_by_start(rp.sample(buf, jax.random.PRNGKey(2), 256, 1, GAMMA))) == {0, 1, 2}


# -- A toy reach: the base policy aims 3 cm off the goal, success needs 2 cm ---------------------

BIAS = jnp.array([0.03, 0.0, 0.0])


def _reset(rng):
    rng_p, rng_g = jax.random.split(rng)
    return {
        "pos": jax.random.uniform(rng_p, (3,), minval=-0.1, maxval=0.1),
        "goal": jax.random.uniform(rng_g, (3,), minval=-0.1, maxval=0.1),
    }


def _step(s, action):
    pos = s["pos"] + 0.1 * action[:3]
    s = dict(s, pos=pos)
    return s, jnp.linalg.norm(pos - s["goal"]) < 0.02, jnp.zeros((), bool)


def _base(obs):
    arm = jnp.clip(2.0 * (obs["goal"] + BIAS - obs["pos"]), -1.0, 1.0)
    return jnp.concatenate([arm, jnp.zeros(4)])


TOY = loop.ResidualEnv(reset=_reset, observe=lambda s: s, step=_step, base_action=_base, budget=40)


def _toy_trainer(alpha, seed=0):
    cfg = drq.DrQConfig(lowdim=("pos", "goal"), hidden=128, feature_dim=32, alpha=alpha)
    agent, state = drq.make(cfg, 6, jax.random.PRNGKey(seed))
    lc = loop.LoopConfig(
        num_envs=32, batch_size=256, updates_per_step=2, capacity=500, seed_frames=1000,
        std_init=0.2, std_final=0.05, std_steps=40_000, chunk=100,
    )  # fmt: skip
    trainer = loop.Trainer(TOY, agent, lc)
    return trainer, trainer.init(jax.random.PRNGKey(seed + 1), state)


@pytest.mark.fast_compile
def test_residual_policy_starts_at_the_base_policy():
    trainer, ls = _toy_trainer(alpha=5.0)
    obs = jax.vmap(_reset)(jax.random.split(jax.random.PRNGKey(3), 64))
    base = jax.vmap(_base)(obs)
    res = jax.vmap(lambda o, b: trainer.agent.residual(ls.agent, o, b))(obs, base)
    assert np.all(np.asarray(res) == 0.0)
    ev = trainer.evaluate(ls.agent, jax.random.PRNGKey(5), num_envs=64, residual=True)
    base_ev = trainer.evaluate(ls.agent, jax.random.PRNGKey(5), num_envs=64, residual=False)
    assert float(ev["success"]) == float(base_ev["success"])


def _train(trainer, ls, chunks):
    for _ in range(chunks):
        ls, metrics = trainer.run_chunk(ls)
    return ls, metrics


@pytest.mark.slow
def test_residual_rl_fixes_a_biased_base_policy():
    trainer, ls = _toy_trainer(alpha=5.0)
    key = jax.random.PRNGKey(5)
    before = trainer.evaluate(ls.agent, key, num_envs=256, residual=False)
    assert 0.05 < float(before["success"]) < 0.4  # the base passes near the goal only by chance
    ls, _ = _train(trainer, ls, 48)  # 153,600 environment steps
    after = trainer.evaluate(ls.agent, key, num_envs=256, residual=True)
    assert float(after["success"]) >= 0.9, jax.device_get(after)
    # The fix is small: about the base's gain times its 3 cm bias, not a new policy.
    assert float(after["residual_norm"]) < 0.15
    assert int(ls.env_steps) == 48 * 100 * 32 and int(ls.replay.count) == 500


@pytest.mark.slow
def test_the_penalty_bounds_the_residual():
    runs = {}
    for alpha in (0.0, 500.0):
        trainer, ls = _toy_trainer(alpha=alpha)
        ls, _ = _train(trainer, ls, 16)
        runs[alpha] = trainer.evaluate(ls.agent, jax.random.PRNGKey(5), num_envs=256, residual=True)
    assert float(runs[0.0]["residual_norm"]) > 1.0  # unpenalised, the residual saturates
    assert float(runs[500.0]["residual_norm"]) < 0.05


@pytest.mark.fast_compile
def test_killed_finetuning_resumes_from_its_checkpoint(tmp_path):
    """Two chunks, stop, two more from the checkpoint == four chunks straight through."""
    cfg = drq.DrQConfig(lowdim=("pos", "goal"), hidden=32, feature_dim=16)
    lc = loop.LoopConfig(
        num_envs=8, batch_size=32, updates_per_step=1, capacity=30, seed_frames=16,
        std_steps=1000, chunk=10,
    )  # fmt: skip
    per_chunk = lc.chunk * lc.num_envs

    def run(out, chunks):
        fc = finetune.FinetuneConfig(steps=chunks * per_chunk, eval_every=10**6, eval_envs=8,
                                     checkpoint_every=1)  # fmt: skip
        return finetune.finetune_stage(TOY, cfg, lc, fc, out, 6, log=lambda s: None,
                                       progress=False)  # fmt: skip

    _, straight, _ = run(tmp_path / "straight", 4)
    run(tmp_path / "killed", 2)
    agent, state, history = run(tmp_path / "killed", 4)
    # The base row, the end of the first run, the end of the resumed one.
    assert [r["env_steps"] for r in history] == [0, 2 * per_chunk, 4 * per_chunk]
    assert int(state.updates) == int(straight.updates) > 0
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(straight), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    abstract = jax.eval_shape(loop.Trainer(TOY, agent, lc).init, jax.random.PRNGKey(0), state)
    ls, _ = finetune.restore_state(tmp_path / "killed" / "state", abstract)
    assert int(ls.env_steps) == 4 * per_chunk
    assert int(ls.replay.count) == lc.capacity and int(ls.replay.ptr) == 4 * lc.chunk % lc.capacity
    assert (tmp_path / "killed" / "curves.png").exists()


@pytest.mark.fast_compile
def test_image_agent_updates_and_starts_at_zero():
    """Image observations: the conv encoder (random-shift augmented in the update) feeds a
    critic and a zero residual; one update moves the critic and the encoder, not yet the
    actor (its burn-in)."""
    cfg = drq.DrQConfig(cameras=("cam",), lowdim=("pos",), image_size=(20, 20), channels=4,
                        hidden=16, feature_dim=8, actor_delay=1)  # fmt: skip
    agent, st = drq.make(cfg, 3, jax.random.PRNGKey(0))
    n = 8
    rng = np.random.default_rng(0)
    obs = {"cam": jnp.asarray(rng.integers(0, 255, (n, 20, 20, 3)), jnp.uint8),
           "pos": jnp.asarray(rng.normal(size=(n, 3)), jnp.float32)}  # fmt: skip
    base = jnp.asarray(rng.uniform(-1, 1, (n, 7)), jnp.float32)
    res = jax.vmap(lambda o, b: agent.residual(st, o, b))(obs, base)
    assert res.shape == (n, 7) and np.all(np.asarray(res) == 0.0)
    batch = {
        "obs": obs,
        "next_obs": obs,
        "base_action": base,
        "next_base_action": base,
        "residual": jnp.zeros((n, 7)),
        "reward": jnp.ones(n),
        "discount": jnp.zeros(n),
    }
    st1, metrics = jax.jit(agent.update)(st, batch, jax.random.PRNGKey(1), jnp.asarray(0.1))

    def moved(a, b):
        pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
        return any(not np.array_equal(x, y) for x, y in pairs)

    assert moved(st.critic, st1.critic) and moved(st.encoder, st1.encoder)
    assert not moved(st.actor, st1.actor) and float(metrics["actor_loss"]) == 0.0
    st2, _ = jax.jit(agent.update)(st1, batch, jax.random.PRNGKey(2), jnp.asarray(0.1))
    assert moved(st1.actor, st2.actor)  # after the burn-in the actor learns
