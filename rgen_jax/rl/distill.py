"""Pose-predictor distillation from the privileged teacher (the paper's section 4.1).

The teacher I^Priv carries a source demo's initiation pose to the reference object's current
pose; the student I(o) sees only the observations. Along every connect segment of batched HSP
rollouts the rollout program records observations with the teacher's pose of the stage as
label (`HSP.rollout(record=R)`, the source the teacher chose at the stage's start kept, so
labels stay consistent along a segment). Distillation then runs DAgger-style:

  1. roll out with the teacher planning the connects (HSP-Priv), train the student on those
     states (the first iteration, every stage);
  2. roll out with the student planning (HSP + Replan: the student's own transit states, where
     a BC-trained predictor drifts out of distribution), label them with the teacher, aggregate
     with the first iteration's data and train again (the second iteration, on the stages of
     the paper's Table 6).

The students start from the behaviour-cloned predictors. Part of the student's rollouts is held
out to report the pose error of the BC, first- and second-iteration predictors on the states
the deployed student visits.
"""

import jax
import jax.numpy as jnp
import numpy as np

from rgen_jax.policy import bc, evaluation
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets


def collect(rollout, models: hsp_lib.Models, flags: dict, episodes: int, batch: int,
            seed: int, log=print):  # fmt: skip
    """Batched rollouts of `episodes` episodes under one variant's `flags`
    (`hsp.VARIANTS[...]`), `batch` per call of `rollout` (`evaluation.make_rollout` with
    `record` > 0). Returns (final policy states (N,), records {"connect", "skill"} (N, R)) as
    numpy, with N = `episodes`; episode i's key is `evaluation.episode_keys(seed, i)`."""
    md = hsp_lib.modes([flags] * batch)
    hs, recs = [], []
    for start in range(0, episodes, batch):
        n = min(batch, episodes - start)
        keys = evaluation.episode_keys(seed, start, batch)  # the tail beyond n is dropped
        h, _, _, r = jax.device_get(rollout(models, md, keys))
        if r is None:
            raise ValueError("the rollout records nothing: build it with record > 0")
        hs.append(jax.tree.map(lambda x, n=n: np.asarray(x)[:n], h))
        recs.append(jax.tree.map(lambda x, n=n: np.asarray(x)[:n], r))
        ok = np.asarray(hs[-1].success & ~hs[-1].unstable)
        log(f"rollouts {start + n}/{episodes}: {ok.sum()} of {n} succeeded")
    cat = lambda *x: np.concatenate(x)  # noqa: E731
    return jax.tree.map(cat, *hs), jax.tree.map(cat, *recs)


def record_samples(recs: hsp_lib.Records, n_stages: int, episode_offset: int = 0) -> list[dict]:
    """Per stage, the valid record slots as a BC sample set: `obs`, `T_init` (the teacher's
    pose), `label` (the hand-crafted termination) and `demo` (the episode index, plus
    `episode_offset`, so that validation holds out whole episodes)."""
    valid = np.asarray(recs.valid)
    episode = np.broadcast_to(np.arange(valid.shape[0])[:, None], valid.shape) + episode_offset
    stage = np.asarray(recs.stage)
    out = []
    for k in range(n_stages):
        m = valid & (stage == k)
        out.append({
            "obs": {key: np.asarray(v)[m] for key, v in recs.obs.items()},
            "T_init": np.asarray(recs.pose)[m],
            "label": np.asarray(recs.label)[m],
            "demo": episode[m].astype(np.int32),
        })  # fmt: skip
    return out


def concat(*sets: dict) -> dict:
    """Sample sets joined (DAgger's aggregation)."""
    return jax.tree.map(lambda *x: np.concatenate(x), *sets)


def split_episodes(samples: dict, held_out: np.ndarray) -> tuple[dict, dict]:
    """(samples of the other episodes, samples of the `held_out` episode indices)."""
    m = np.isin(samples["demo"], held_out)
    return jax.tree.map(lambda x: x[~m], samples), jax.tree.map(lambda x: x[m], samples)


def pose_error(model: nets.HSPNet, samples: dict) -> dict:
    """Mean position (m) and rotation (degrees) error of a pose predictor on `samples`
    (None for an empty set)."""
    n = len(samples["demo"])
    if n == 0:
        return {"pos_err_m": None, "rot_err_deg": None, "samples": 0}
    obs = jax.tree.map(jnp.asarray, samples["obs"])

    @jax.jit
    def errors(obs, T):
        pred = jax.vmap(lambda o: nets.decode_pose(model(o)))(obs)
        return jax.vmap(nets.pose_errors)(pred, T)

    dpos, drot = errors(obs, jnp.asarray(samples["T_init"]))
    return {"pos_err_m": float(jnp.mean(dpos)), "rot_err_deg": float(jnp.mean(drot)),
            "samples": n}  # fmt: skip


def train_student(model: nets.HSPNet, samples: dict, config: bc.BCConfig, log=None):
    """Train a pose predictor (starting from `model`: the BC one, or the last iteration's)
    on teacher-labelled samples; returns (model, loss history). The input and target
    statistics stay the model's, so a student and its teacher-trained start share them."""
    train_set, val_set = bc.split_by_demo(samples, config.val_fraction,
                                          np.random.default_rng(config.seed))  # fmt: skip
    keep = ("obs", "T_init", "demo")
    train_set = {k: train_set[k] for k in keep}
    val_set = None if val_set is None else {k: val_set[k] for k in keep}
    return bc.train(model, bc.make_loss(nets.POSE, model.cfg), train_set, val_set, config, log)
