"""A stage's skill as an RL environment: its reset distribution and its `ResidualEnv`.

The reset distribution is the paper's (section 4.2): the states in which the hybrid policy hands
control to stage k's skill, i.e. after the earlier stages (their base or already fine-tuned
skills) and stage k's connect segment to the predicted initiation pose. `collect_starts` runs
batched HSP rollouts and keeps, per environment, the state at the first step of stage k's
skill phase (full simulator state and the HSP state), with the rollout program that evaluates
the policy (`HSP.rollout`'s `capture`). An episode of `skill_env` starts from
one of them, drawn uniformly, runs the skill through the OSC controller and ends when the
stage's hand-crafted termination holds (the task's success for the last stage), when the
simulation goes unstable, or after `budget` steps.
"""

import pathlib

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


def collect_starts(
    rollout,
    models: hsp_lib.Models,
    md: hsp_lib.Mode,
    stage: int,
    num: int,
    batch: int,
    seed: int = 0,
    max_batches: int = 50,
    log=print,
) -> Starts:
    """At least `num` start states of stage `stage` from batched HSP rollouts, `batch`
    episodes per call of `rollout` (`evaluation.make_rollout`, the same compiled program that
    evaluates the policy) under `md` (one variant's flags, given to every environment); the
    first `num` found are returned."""
    per_env = jax.tree.map(lambda x: jnp.full((batch,), x), md)
    kept, total, tried = [], 0, 0
    for i in range(max_batches):
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), i), batch)
        _, _, (env_s, hsp_s, found), _ = jax.device_get(rollout(models, per_env, keys, stage))
        found = np.asarray(found)
        tried += batch
        if found.any():
            kept.append(jax.tree.map(lambda x, f=found: np.asarray(x)[f], Starts(env_s, hsp_s)))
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
    policy: hsp_lib.HSP,
    models: hsp_lib.Models,
    stage: int,
    starts: Starts,
    budget: int,
    term_ft: bool = False,
) -> loop.ResidualEnv:
    """Stage `stage`'s skill as a `ResidualEnv`: resets from `starts`, the base policy is the
    stage's BC skill, success is the stage's hand-crafted termination; with `term_ft`, the
    fine-tuned termination (a hand-crafted one that the stage's success predictor rejects
    neither rewards nor ends the episode)."""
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
        done = policy.handcrafted_termination(s.data, stage)
        if term_ft:
            done = done & ~policy.rejects(models, s.obs, jnp.asarray(stage))
        return s, done, s.info["unstable"]

    return loop.ResidualEnv(
        reset=reset,
        observe=observe,
        step=step,
        base_action=base_skill(policy, models.skill, stage),
        budget=budget,
    )


def _abstract_start(policy: hsp_lib.HSP) -> Starts:
    def one(key):
        s = policy.env.reset(key)
        return Starts(env=s, hsp=policy.init(key, s))

    return jax.eval_shape(one, jax.random.PRNGKey(0))


def save_starts(path, starts: Starts) -> None:
    """Write start states to an .npz (via a temporary name), leaves in tree order."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, *[np.asarray(x) for x in jax.tree.leaves(starts)])
    tmp.replace(path)


def load_starts(path, policy: hsp_lib.HSP) -> Starts:
    """Start states saved by `save_starts` for `policy`'s environment."""
    treedef = jax.tree.structure(_abstract_start(policy))
    with np.load(path) as f:
        leaves = [jnp.asarray(f[f"arr_{i}"]) for i in range(len(f.files))]
    if len(leaves) != treedef.num_leaves:
        raise ValueError(
            f"{path}: {len(leaves)} arrays, the environment's state has {treedef.num_leaves}: "
            "it was saved for another task or settings"
        )
    return jax.tree.unflatten(treedef, leaves)
