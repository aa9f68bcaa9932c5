"""Termination fine-tuning (the paper's section 4.3) and the learned termination classifier
trained on fine-tuned rollouts (App. F).

Success predictor. A stage's hand-crafted termination T^r_i can fire in states from which the
rest of the task fails (a grasp that will slip, a piece set down askew): false positives that
skill RL, rewarded by T^r_i, may even learn to exploit. From batched rollouts of the
fine-tuned policy, every state in which stage i terminated is labelled with whether the whole
task then succeeded, and p_i(s) is fitted to P(success | T_i(s) = 1) by binary cross-entropy on
the privileged state (`nets.STATE_LOWDIM`, one vector `"state"`). At deployment a termination
with p_i(s) <= 0.4 is rejected and the skill continues (`hsp.reject_rule`):
T_i(s) = T^r_i(s) [p_i(s) > 0.4].

Classifier. The termination classifier of the HSP (observations only, no state) is trained
further on the skill steps of the same rollouts, labelled with T^r_i, so that it sees the
fine-tuned skills' states rather than the generated data's.
"""

import numpy as np

from rgen_jax.policy import bc
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets

STATE_KEY = hsp_lib.SUCCESS_INPUT


def success_config(hidden: tuple[int, ...]) -> nets.NetConfig:
    """The success predictors' architecture: an MLP on the privileged state vector."""
    return nets.NetConfig(cameras=(), lowdim=(STATE_KEY,), hidden=hidden)


def success_samples(h, n_stages: int) -> list[dict]:
    """Per stage, from final policy states `h` (N,) of rollouts: the state at each episode's
    termination of that stage and whether the episode then succeeded (stably)."""
    done = np.asarray(h.stage_done)
    ok = np.asarray(h.success) & ~np.asarray(h.unstable)
    states = np.asarray(h.end_state)
    out = []
    for k in range(n_stages):
        m = done[:, k]
        out.append({
            "obs": {STATE_KEY: states[m, k].astype(np.float32)},
            "label": ok[m],
            "demo": np.flatnonzero(m).astype(np.int32),
        })  # fmt: skip
    return out


def class_weight(labels: np.ndarray) -> float:
    """The positive class's BCE weight that balances the two classes (1 when one is empty)."""
    n_pos = int(np.sum(labels))
    n_neg = len(labels) - n_pos
    return float(n_neg / n_pos) if n_pos and n_neg else 1.0


def train_success(samples: dict, hidden: tuple[int, ...], config: bc.BCConfig, log=None):
    """A success predictor fitted to `samples` (`success_samples`' set of one stage), classes
    balanced; returns (model, loss history)."""
    cfg = success_config(hidden)
    train_set, val_set = bc.split_by_demo(samples, config.val_fraction,
                                          np.random.default_rng(config.seed))  # fmt: skip
    model = bc.make_model(nets.TERM, cfg, train_set, config.seed)
    loss = bc.make_loss(nets.TERM, cfg, class_weight(train_set["label"]))
    return bc.train(model, loss, train_set, val_set, config, log)


def rejection_report(p: np.ndarray, label: np.ndarray, threshold: float) -> dict:
    """How the rule p <= threshold sorts terminations: the share of those followed by a failure
    that it rejects, and of those followed by a success that it keeps."""
    reject = np.asarray(p) <= threshold
    label = np.asarray(label, bool)
    share = lambda m: float(m.mean()) if m.size else None  # noqa: E731
    return {
        "terminations": int(label.size),
        "followed_by_success": int(label.sum()),
        "rejected_of_failures": share(reject[~label]),
        "kept_of_successes": share(~reject[label]),
    }


def train_classifier(model: nets.HSPNet, samples: dict, config: bc.BCConfig, log=None):
    """Train a termination classifier further (from `model`, the BC one) on rollout skill
    steps labelled with the hand-crafted termination; returns (model, loss history)."""
    train_set, val_set = bc.split_by_demo(samples, config.val_fraction,
                                          np.random.default_rng(config.seed))  # fmt: skip
    keep = ("obs", "label", "demo")
    train_set = {k: train_set[k] for k in keep}
    val_set = None if val_set is None else {k: val_set[k] for k in keep}
    loss = bc.make_loss(nets.TERM, model.cfg, class_weight(train_set["label"]))
    return bc.train(model, loss, train_set, val_set, config, log)
