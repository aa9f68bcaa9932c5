"""The residual RL training loop for many parallel environments, one jitted chunk at a time.

An iteration acts in all N environments at once (base action + exploratory residual), steps
them, writes the N transitions to the on-device replay buffer, resets the environments whose
episode ended, and takes `updates_per_step` gradient updates of `batch_size` n-step samples.
`chunk` iterations run as one `lax.scan` inside one `jit`, so a chunk of training is one XLA
call; the host loop between chunks logs, evaluates and checkpoints (`rgen_jax.rl.finetune`).

The environment is any `ResidualEnv`: pure functions of ONE environment, vmapped here. Its
reward is the paper's r = [s' in T] - alpha ||a_res||^2: 1 when the stage's termination
predicate holds (the episode then ends, terminal), minus the residual's squared norm (less the
exploration noise's expected share, `_iteration`). A step
that fails (the simulation went unstable) ends the episode as terminal with no success reward;
one that reaches the step budget ends it out of time (not terminal: the target bootstraps).
"""

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from rgen_jax.rl import drq as drq_lib
from rgen_jax.rl import replay as replay_lib
from rgen_jax.sim.wrappers import select_envs


@dataclasses.dataclass(frozen=True)
class ResidualEnv:
    """One environment's pure functions for residual RL.

    Attributes:
      reset: rng -> env state (a start state of the skill).
      observe: env state -> observation dict (the policy's inputs).
      step: (env state, action (A,)) -> (env state, success () bool, failed () bool).
      base_action: observation -> the frozen base policy's action (A,).
      budget: steps after which an episode ends out of time.
    """

    reset: Callable[[jax.Array], Any]
    observe: Callable[[Any], dict]
    step: Callable[[Any, jax.Array], tuple[Any, jax.Array, jax.Array]]
    base_action: Callable[[dict], jax.Array]
    budget: int


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Attributes (the paper's DrQ-v2 settings are the agent's; these are the parallel loop's):
    num_envs: environments stepped together.
    batch_size: samples per gradient update (paper: 256, one environment).
    updates_per_step: gradient updates per iteration (one iteration = `num_envs` env steps).
    capacity: replay time slots per environment (total transitions: capacity * num_envs).
    seed_frames: environment steps collected before the first update (paper: 4000).
    std_init, std_final, std_steps: exploration std, linear from `std_init` to `std_final`
      over `std_steps` environment steps (counted over all environments).
    chunk: iterations per jitted call.
    """

    num_envs: int = 1024
    batch_size: int = 1024
    updates_per_step: int = 2
    capacity: int = 1000
    seed_frames: int = 4000
    std_init: float = 0.2
    std_final: float = 0.05
    std_steps: int = 500_000
    chunk: int = 50

    def validate(self) -> None:
        for name in ("num_envs", "batch_size", "capacity", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("updates_per_step", "seed_frames", "std_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.std_init < 0 or self.std_final < 0:
            raise ValueError("std_init and std_final must be >= 0")


@struct.dataclass
class LoopState:
    """The whole training state (what a checkpoint holds).

    Attributes:
      agent: the agent's parameters and optimiser states.
      replay: the replay buffer.
      env: (N,) environment states.
      obs: (N,) current observations.
      base: (N, A) base actions of `obs`.
      t: (N,) int32 steps into each episode.
      ret: (N,) return of each episode so far (undiscounted, penalty included).
      env_steps: () int32 environment steps taken (all environments).
      rng: PRNG key.
    """

    agent: drq_lib.AgentState
    replay: replay_lib.Replay
    env: Any
    obs: dict
    base: jax.Array
    t: jax.Array
    ret: jax.Array
    env_steps: jax.Array
    rng: jax.Array


def exploration_std(cfg: LoopConfig, env_steps: jax.Array) -> jax.Array:
    """DrQ-v2's linear schedule: `std_init` -> `std_final` over `std_steps` env steps."""
    frac = jnp.clip(env_steps / max(cfg.std_steps, 1), 0.0, 1.0)
    return cfg.std_init + frac * (cfg.std_final - cfg.std_init)


class Trainer:
    """Residual RL of one skill: `init` the state, then `run_chunk` repeatedly.

    Args:
      env: the skill's environment functions.
      agent: the residual DrQ-v2 agent (`drq.make`).
      config: the loop's settings.
    """

    def __init__(self, env: ResidualEnv, agent: drq_lib.DrQ, config: LoopConfig):
        config.validate()
        self.env, self.agent, self.config = env, agent, config
        self.run_chunk = jax.jit(self._chunk, donate_argnums=0)
        self._evaluate_jit = jax.jit(self._evaluate, static_argnames=("num_envs", "residual"))

    def evaluate(
        self, agent_state: drq_lib.AgentState, rng: jax.Array, num_envs: int, residual: bool
    ) -> dict:
        """`_evaluate`, jitted. The agent state is committed to the device first, so that one
        compiled program serves a fresh state (parts restored from checkpoints, committed) and
        a trained one (outputs of `run_chunk`, not committed): jit compiles again for an
        argument placed differently from the last call's."""
        agent_state = jax.device_put(agent_state, jax.devices()[0])
        return self._evaluate_jit(agent_state, rng, num_envs=num_envs, residual=residual)

    def _reset_batch(self, rng: jax.Array, n: int):
        s = jax.vmap(self.env.reset)(jax.random.split(rng, n))
        obs = jax.vmap(self.env.observe)(s)
        return s, obs, jax.vmap(self.env.base_action)(obs)

    def init(self, rng: jax.Array, agent_state: drq_lib.AgentState) -> LoopState:
        """Fresh environments from `env.reset` and an empty buffer."""
        n = self.config.num_envs
        rng, rng_env = jax.random.split(rng)
        s, obs, base = self._reset_batch(rng_env, n)
        a = self.agent.config.action_dim
        example = {
            "obs": obs,
            "residual": jnp.zeros((n, a)),
            "base_action": base,
            "reward": jnp.zeros(n),
            "terminal": jnp.zeros(n, bool),
            "done": jnp.zeros(n, bool),
            "next_obs": obs,
            "next_base_action": base,
        }
        # Distinct buffers (an observation may be a view of the env state), since a chunk
        # donates the whole state.
        s, obs, base = jax.tree.map(jnp.copy, (s, obs, base))
        return LoopState(
            agent=agent_state,
            replay=replay_lib.init(example, self.config.capacity),
            env=s,
            obs=obs,
            base=base,
            t=jnp.zeros(n, jnp.int32),
            ret=jnp.zeros(n),
            env_steps=jnp.zeros((), jnp.int32),
            rng=rng,
        )

    def _iteration(self, ls: LoopState, _):
        cfg, agent, env = self.config, self.agent, self.env
        n = cfg.num_envs
        rng, rng_act, rng_reset, rng_upd = jax.random.split(ls.rng, 4)
        std = exploration_std(cfg, ls.env_steps)
        res = jax.vmap(lambda o, b, r: agent.explore(ls.agent, o, b, r, std))(
            ls.obs, ls.base, jax.random.split(rng_act, n)
        )
        action = jnp.clip(ls.base + res, -1.0, 1.0)
        s, success, failed = jax.vmap(env.step)(ls.env, action)
        next_obs = jax.vmap(env.observe)(s)
        next_base = jax.vmap(env.base_action)(next_obs)
        t = ls.t + 1
        terminal = success | failed
        done = terminal | (t >= env.budget)
        # The paper's penalty alpha ||pi_res(o)||^2 is on the residual the actor outputs; the
        # executed one carries exploration noise of variance std^2 per dimension, whose
        # expected square is taken off so that the reward is the paper's in expectation, not a
        # cost per step that grows with the noise (and rewards ending episodes early).
        sq = jnp.sum(res**2, axis=-1) - res.shape[-1] * std**2
        penalty = agent.config.alpha * sq
        reward = success.astype(jnp.float32) - penalty
        replay = replay_lib.add(
            ls.replay,
            {
                "obs": ls.obs,
                "residual": res,
                "base_action": ls.base,
                "reward": reward,
                "terminal": terminal,
                "done": done,
                "next_obs": next_obs,
                "next_base_action": next_base,
            },
        )

        def reset(args):
            s, obs, base = args
            return select_envs(done, self._reset_batch(rng_reset, n), (s, obs, base))

        s, obs, base = jax.lax.cond(jnp.any(done), reset, lambda x: x, (s, next_obs, next_base))
        env_steps = ls.env_steps + n

        def updates(agent_state):
            def one(st, key):
                k_s, k_u = jax.random.split(key)
                batch = replay_lib.sample(
                    replay, k_s, cfg.batch_size, agent.config.n_step, agent.config.discount
                )
                return agent.update(st, batch, k_u, std)

            keys = jax.random.split(rng_upd, cfg.updates_per_step)
            st, metrics = jax.lax.scan(one, agent_state, keys)
            return st, jax.tree.map(jnp.mean, metrics)

        ready = (replay_lib.num_samplable(replay, agent.config.n_step) >= cfg.batch_size) & (
            env_steps >= cfg.seed_frames
        )
        blank = {k: jnp.zeros(()) for k in ("critic_loss", "actor_loss", "q", "target_q")}
        if cfg.updates_per_step:
            agent_state, metrics = jax.lax.cond(ready, updates, lambda st: (st, blank), ls.agent)
        else:
            agent_state, metrics = ls.agent, blank
        ret = ls.ret + reward
        metrics = dict(
            metrics,
            updated=ready.astype(jnp.float32),
            episodes=jnp.sum(done).astype(jnp.float32),
            returns=jnp.sum(jnp.where(done, ret, 0.0)),
            successes=jnp.sum(success).astype(jnp.float32),
            failures=jnp.sum(failed).astype(jnp.float32),
            reward=jnp.mean(reward),
            residual_norm=jnp.mean(jnp.linalg.norm(res, axis=-1)),
            std=std,
        )
        new = LoopState(
            agent=agent_state,
            replay=replay,
            env=s,
            obs=obs,
            base=base,
            t=jnp.where(done, 0, t),
            ret=jnp.where(done, 0.0, ret),
            env_steps=env_steps,
            rng=rng,
        )
        return new, metrics

    def _chunk(self, ls: LoopState) -> tuple[LoopState, dict]:
        """`config.chunk` iterations; metrics summed (counts) or averaged over the chunk."""
        ls, m = jax.lax.scan(self._iteration, ls, None, length=self.config.chunk)
        counts = ("episodes", "successes", "failures", "updated", "returns")
        sums = {k: jnp.sum(m[k]) for k in counts}
        upd = jnp.maximum(sums["updated"], 1.0)
        means = {k: jnp.sum(m[k]) / upd for k in ("critic_loss", "actor_loss", "q", "target_q")}
        rest = {k: jnp.mean(m[k]) for k in ("reward", "residual_norm", "std")}
        return ls, {**sums, **means, **rest}

    def _evaluate(
        self, agent_state: drq_lib.AgentState, rng: jax.Array, num_envs: int, residual: bool
    ) -> dict:
        """Deterministic episodes (base + mean residual, or the base alone) from `num_envs`
        fresh resets, each until it ends: success rate, failure rate, mean steps of the
        successful ones and mean residual norm."""
        env, agent = self.env, self.agent
        s, obs, base = self._reset_batch(rng, num_envs)
        z = jnp.zeros(num_envs, bool)

        def body(carry, _):
            s, obs, base, ended, success, failed, steps, norm = carry
            res = jax.vmap(lambda o, b: agent.residual(agent_state, o, b))(obs, base)
            res = res if residual else jnp.zeros_like(res)
            s2, ok, bad = jax.vmap(env.step)(s, jnp.clip(base + res, -1.0, 1.0))
            live = ~ended
            obs2 = jax.vmap(env.observe)(s2)
            base2 = jax.vmap(env.base_action)(obs2)
            s = select_envs(live, s2, s)
            carry = (
                s,
                select_envs(live, obs2, obs),
                select_envs(live, base2, base),
                ended | ok | bad,
                success | (live & ok),
                failed | (live & bad),
                steps + live.astype(jnp.int32),
                norm + jnp.where(live, jnp.linalg.norm(res, axis=-1), 0.0),
            )
            return carry, None

        carry = (s, obs, base, z, z, z, jnp.zeros(num_envs, jnp.int32), jnp.zeros(num_envs))
        carry, _ = jax.lax.scan(body, carry, None, length=env.budget)
        _, _, _, _, success, failed, steps, norm = carry
        n_ok = jnp.maximum(jnp.sum(success), 1)
        return {
            "success": jnp.mean(success),
            "failure": jnp.mean(failed),
            "steps_success": jnp.sum(jnp.where(success, steps, 0)) / n_ok,
            "residual_norm": jnp.sum(norm) / jnp.maximum(jnp.sum(steps), 1),
        }
