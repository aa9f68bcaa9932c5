"""A stage's skill as an RL environment: its reset distribution and its `ResidualEnv`.

The reset distribution is the paper's (section 4.2): the states in which the hybrid policy hands
control to stage k's skill, i.e. after the earlier stages (their base or already fine-tuned
skills) and stage k's connect segment to the predicted initiation pose. `collect_starts` runs
batched HSP rollouts and keeps, per environment, the state at the first step of stage k's
skill phase (full simulator state and the HSP state). An episode of `skill_env` starts from
one of them, drawn uniformly, runs the skill through the OSC controller and ends when the
stage's hand-crafted termination holds (the task's success for the last stage), when the
simulation goes unstable, or after `budget` steps.
"""

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import loop
from rgen_jax.sim import env as env_lib


@struct.dataclass
class Starts:
    """Start states of one stage's skill, stacked on axis 0.

    Attributes:
      env: environment states (full simulator state, controller, observation).
      hsp: the hybrid policy's state at that step.
    """

    env: env_lib.State
    hsp: hsp_lib.HSPState

    def __len__(self) -> int:
        return int(self.hsp.stage.shape[0])


def _select(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(-1, *[1] * (x.ndim - 1)), x, y), a, b)


def make_collect(policy: hsp_lib.HSP, stage: int, horizon: int):
    """jit of (models, mode, keys (B, 2)) -> (Starts (B,), found (B,) bool): HSP rollouts
    from fresh resets, each kept at the first step of stage `stage`'s skill phase (`found`
    False where an episode never got there in `horizon` steps, or went unstable first). The
    loop stops once no environment can still get there."""

    def run(models, md, keys):
        def reset(key):
            k_env, k_h = jax.random.split(key)
            s = policy.env.reset(k_env)
            return s, policy.init(k_h, s)

        s, h = jax.vmap(reset)(keys)
        n = keys.shape[0]

        def waiting(h, found):
            return ~found & (h.stage <= stage) & (h.phase != hsp_lib.DONE) & ~h.unstable

        def cond(c):
            t, h, _, found, _, _ = c
            return (t < horizon) & jnp.any(waiting(h, found))

        def body(c):
            t, h, s, found, keep_s, keep_h = c
            h2, s2 = policy.step(models, md, h, s)
            new = (
                ~found
                & (h.phase == hsp_lib.CONNECT)
                & (h2.phase == hsp_lib.SKILL)
                & (h2.stage == stage)
                & ~h2.unstable
            )
            return (
                t + 1,
                h2,
                s2,
                found | new,
                _select(new, s2, keep_s),
                _select(new, h2, keep_h),
            )

        c = (jnp.zeros((), jnp.int32), h, s, jnp.zeros(n, bool), s, h)
        _, _, _, found, keep_s, keep_h = jax.lax.while_loop(cond, body, c)
        return Starts(env=keep_s, hsp=keep_h), found

    return jax.jit(run)


def collect_starts(
    policy: hsp_lib.HSP,
    models: hsp_lib.Models,
    md: hsp_lib.Mode,
    stage: int,
    num: int,
    batch: int,
    horizon: int,
    seed: int = 0,
    max_batches: int = 50,
    log=print,
) -> Starts:
    """At least `num` start states of stage `stage` from batched HSP rollouts under `md`
    (one variant), `batch` episodes per call; the first `num` found are returned."""
    collect = make_collect(policy, stage, horizon)
    kept, total, tried = [], 0, 0
    for i in range(max_batches):
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), i), batch)
        starts, found = jax.device_get(collect(models, md, keys))
        found = np.asarray(found)
        tried += batch
        if found.any():
            kept.append(jax.tree.map(lambda x, f=found: np.asarray(x)[f], starts))
            total += int(found.sum())
        log(f"starts of stage {stage}: {total} of {tried} episodes reached it")
        if total >= num:
            break
    if total == 0:
        raise RuntimeError(
            f"no episode of {tried} reached stage {stage}'s skill: the earlier stages fail"
        )
    starts = jax.tree.map(lambda *x: np.concatenate(x)[:num], *kept)
    if total < num:
        log(f"starts of stage {stage}: only {total} found, using them all")
    return jax.tree.map(jnp.asarray, starts)


def base_skill(policy: hsp_lib.HSP, skill_state: nnx.State, stage: int):
    """obs -> the stage's behaviour-cloned skill action (the GMM's most likely mode)."""
    gd = policy.graphdefs[nets.SKILL]
    state = jax.tree.map(lambda x: x[stage], skill_state)
    cfg = policy.net_config

    def act(obs):
        return nets.gmm_mode(cfg, nnx.merge(gd, state)(obs))

    return act


def skill_env(
    policy: hsp_lib.HSP, models: hsp_lib.Models, stage: int, starts: Starts, budget: int
) -> loop.ResidualEnv:
    """Stage `stage`'s skill as a `ResidualEnv`: resets from `starts`, the base policy is the
    stage's BC skill, success is the stage's hand-crafted termination."""
    pool = starts.env
    n = len(starts)
    keys = policy.net_config.cameras + policy.net_config.lowdim

    def reset(rng):
        i = jax.random.randint(rng, (), 0, n)
        return jax.tree.map(lambda x: x[i], pool)

    def observe(s):
        return {k: s.obs[k] for k in keys}

    def step(s, action):
        s = policy.env.step(s, action, env_lib.OSC)
        return s, policy.handcrafted_termination(s.data, stage), s.info["unstable"]

    return loop.ResidualEnv(
        reset=reset,
        observe=observe,
        step=step,
        base_action=base_skill(policy, models.skill, stage),
        budget=budget,
    )
