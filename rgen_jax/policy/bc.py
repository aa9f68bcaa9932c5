"""Behaviour cloning of the HSP's three models per stage from a skill-mode dataset.

Samples per stage k of every generated demo (its `skill_info` says each step's stage and phase):
  - pose:  every connect step (phase 0) of stage k -> the stage's initiation pose (4, 4). Every
           step, not only the first, because with replanning the predictor is queried all along
           the transit;
  - skill: every skill step (phase 1) of stage k -> the recorded 7-D action;
  - term:  every skill and holding step (phase 1, 2) of stage k -> the stage's termination
           signal at that step (the last stage: task success).
Validation holds out whole demos. `train` is a jitted optax loop (`lax.scan` over `log_every`
steps) on minibatches drawn with replacement; images get DrQ's random shift.
"""

import dataclasses
import functools
import json
import pathlib
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from rgen_jax.policy import networks as nets


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Attributes:
    steps: gradient steps per model.
    batch_size: minibatch size.
    lr: Adam learning rate (robomimic: 1e-4).
    weight_decay: AdamW decoupled weight decay.
    grad_clip: global-norm gradient clip.
    val_fraction: share of demos held out for validation.
    log_every: steps between validation evaluations (one jitted scan each).
    augment_pad: random-shift padding in pixels (0: none).
    obs_noise: std of the Gaussian noise added to every low-dimensional input, in units of that
      input's standard deviation over the training set (0: none). It smooths the learned map
      across neighbouring states, so that with a few demos the skill models average the
      generation's action noise instead of memorising it.
    seed: PRNG seed of initialisation, minibatches and augmentation.
    """

    steps: int = 20_000
    batch_size: int = 256
    lr: float = 1e-4
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    val_fraction: float = 0.1
    log_every: int = 500
    augment_pad: int = 4
    obs_noise: float = 0.0
    seed: int = 0


# -- Datasets -----------------------------------------------------------------------------------


def stage_samples(demos: list[dict], stages, obs_keys: tuple[str, ...]) -> list[dict]:
    """Per stage, the pose / skill / term sample sets (numpy), each with its demo index.

    Returns a list over stages of {"pose": {...}, "skill": {...}, "term": {...}}; each set holds
    `obs` (key -> (N, ...)), its targets (`T_init` (N, 4, 4), `action` (N, 7) or `label` (N,))
    and `demo` (N,) the index of the demo it came from.
    """
    out = []
    for k, stage in enumerate(stages):
        sets = {nets.POSE: [], nets.SKILL: [], nets.TERM: []}
        for i, d in enumerate(demos):
            if "skill_info" not in d:
                raise ValueError(f"demo {i} has no skill_info: generate it with --mode skill")
            info = d["skill_info"]
            st, ph = np.asarray(info["stage"]), np.asarray(info["phase"])
            label = np.asarray(d["datagen_info"]["subtask_term_signals"][stage.name], bool)
            label = label.reshape(len(label), -1)[:, 0]
            for kind, mask in (
                (nets.POSE, (st == k) & (ph == 0)),
                (nets.SKILL, (st == k) & (ph == 1)),
                (nets.TERM, (st == k) & (ph >= 1)),
            ):
                idx = np.flatnonzero(mask)
                if not len(idx):
                    continue
                s = {"obs": {key: np.asarray(d["obs"][key])[idx] for key in obs_keys}}
                s["demo"] = np.full(len(idx), i, np.int32)
                if kind == nets.POSE:
                    s["T_init"] = np.repeat(np.asarray(info["init_pose"])[k][None], len(idx), 0)
                elif kind == nets.SKILL:
                    s["action"] = np.asarray(d["actions"], np.float32)[idx]
                else:
                    s["label"] = label[idx]
                sets[kind].append(s)
        merged = {}
        for kind, parts in sets.items():
            if not parts:
                raise ValueError(f"stage {k} ({stage.name}): no {kind} samples in the dataset")
            merged[kind] = jax.tree.map(lambda *x: np.concatenate(x), *parts)
        out.append(merged)
    return out


def split_by_demo(samples: dict, val_fraction: float, rng: np.random.Generator):
    """(train, val) sample sets, holding out whole demos (at least one when there are two)."""
    demos = np.unique(samples["demo"])
    n_val = int(round(val_fraction * len(demos)))
    n_val = min(max(n_val, 1 if len(demos) > 1 and val_fraction > 0 else 0), len(demos) - 1)
    val_demos = rng.permutation(demos)[:n_val]
    is_val = np.isin(samples["demo"], val_demos)

    def take(mask):
        return jax.tree.map(lambda x: x[mask], samples)

    return take(~is_val), (take(is_val) if is_val.any() else None)


# -- Models and losses --------------------------------------------------------------------------


def make_model(kind: str, cfg: nets.NetConfig, samples: dict, seed: int) -> nets.HSPNet:
    """A model whose input (and pose-target) statistics are those of `samples`."""
    low = np.concatenate(
        [
            np.asarray(samples["obs"][k], np.float32).reshape(len(samples["demo"]), -1)
            for k in cfg.lowdim
        ],
        axis=1,
    )
    model = nets.HSPNet(kind, cfg, low.shape[1], nnx.Rngs(seed))
    model.in_mean[...] = jnp.asarray(low.mean(0))
    model.in_std[...] = jnp.asarray(np.maximum(low.std(0), 1e-3))
    if kind == nets.POSE:
        pos = np.asarray(samples["T_init"])[:, :3, 3]
        model.pos_mean[...] = jnp.asarray(pos.mean(0))
        model.pos_std[...] = jnp.asarray(np.maximum(pos.std(0), 1e-3))
    return model


@dataclasses.dataclass(frozen=True)
class Loss:
    """`loss(model, sample, pos_weight) -> (loss, metrics)` of ONE sample of a model kind
    (vmapped by the trainer). `pos_weight`, the termination classifier's weight of positive
    labels, is an argument of the compiled trainer, not part of it: classifiers of differently
    balanced sets train in one program. It takes no part in comparisons (the jit cache's key)."""

    kind: str
    cfg: nets.NetConfig
    pos_weight: float = dataclasses.field(default=1.0, compare=False)

    def __call__(self, model, s, pos_weight):
        out = model(s["obs"])
        if self.kind == nets.POSE:
            T = nets.decode_pose(out)
            dpos, drot = nets.pose_errors(T, s["T_init"])
            return nets.pose_loss(T, s["T_init"]), {"pos_err_m": dpos, "rot_err_deg": drot}
        if self.kind == nets.SKILL:
            mode = nets.gmm_mode(self.cfg, out)
            return nets.gmm_nll(self.cfg, out, s["action"]), {
                "action_mse": jnp.mean((mode - s["action"]) ** 2)
            }
        label = s["label"]
        correct = (out[0] > 0) == label
        return nets.bce_loss(out[0], label, pos_weight), {
            "accuracy": correct.astype(jnp.float32),
            "recall": jnp.where(label, correct, jnp.nan),
            "specificity": jnp.where(label, jnp.nan, correct),
        }


def make_loss(kind: str, cfg: nets.NetConfig, pos_weight: float = 1.0) -> Loss:
    """The per-sample loss of `kind` (see `Loss`)."""
    return Loss(kind, cfg, float(pos_weight))


def _augment(rng, obs, cameras, pad, noise_std):
    """DrQ's random shift of the camera images; Gaussian noise of std `noise_std[key]` on the
    low-dimensional inputs."""
    obs = dict(obs)
    if pad:
        for i, key in enumerate(cameras):
            keys = jax.random.split(jax.random.fold_in(rng, i), obs[key].shape[0])
            obs[key] = jax.vmap(lambda k, im: nets.random_shift(k, im, pad))(keys, obs[key])
    for i, (key, std) in enumerate(sorted(noise_std.items())):
        noise = jax.random.normal(jax.random.fold_in(rng, len(cameras) + i), obs[key].shape)
        obs[key] = obs[key] + std * noise
    return obs


@dataclasses.dataclass(frozen=True)
class _Program:
    """What a compiled training program depends on besides its arguments' shapes."""

    graphdef: nnx.GraphDef
    loss_fn: Loss
    cameras: tuple[str, ...]
    batch_size: int
    log_every: int
    lr: float
    weight_decay: float
    grad_clip: float
    augment_pad: int

    def optimizer(self) -> optax.GradientTransformation:
        return optax.chain(
            optax.clip_by_global_norm(self.grad_clip),
            optax.adamw(self.lr, weight_decay=self.weight_decay),
        )

    def losses(self, params, stats, batch, pos_weight):
        m = nnx.merge(self.graphdef, params, stats)
        return jax.vmap(lambda s: self.loss_fn(m, s, pos_weight))(batch)

    def sgd_step(self, carry, rng, stats, data, n, noise_std, pos_weight):
        params, opt_state = carry
        rng_b, rng_a = jax.random.split(rng)
        idx = jax.random.randint(rng_b, (self.batch_size,), 0, n)
        batch = jax.tree.map(lambda x: x[idx], data)

        def batch_loss(params):
            obs = _augment(rng_a, batch["obs"], self.cameras, self.augment_pad, noise_std)
            losses, metrics = self.losses(params, stats, dict(batch, obs=obs), pos_weight)
            return losses.mean(), metrics

        (loss, _), grads = jax.value_and_grad(batch_loss, has_aux=True)(params)
        updates, opt_state = self.optimizer().update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), loss


@functools.partial(jax.jit, static_argnums=0)
def _chunk(program: _Program, params, opt_state, rng, stats, data, n, noise_std, pos_weight):
    """`log_every` SGD steps as one scan; the mean training loss."""
    keys = jax.random.split(rng, program.log_every)

    def step(carry, key):
        return program.sgd_step(carry, key, stats, data, n, noise_std, pos_weight)

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), keys)
    return params, opt_state, losses.mean()


@functools.partial(jax.jit, static_argnums=0)
def _one_step(program: _Program, carry, rng, stats, data, n, noise_std, pos_weight):
    return program.sgd_step(carry, rng, stats, data, n, noise_std, pos_weight)


@functools.partial(jax.jit, static_argnums=0)
def _evaluate(program: _Program, params, stats, batch, pos_weight):
    losses, metrics = program.losses(params, stats, batch, pos_weight)
    return losses.mean(), jax.tree.map(jnp.nanmean, metrics)


def padded_rows(n: int) -> int:
    """Rows a training set of `n` samples is padded to (never sampled): at least 256, else the
    next multiple of an eighth of the power of two at or above `n` (at most a quarter more).
    Sets of one model kind then share a compiled trainer: the stages of a task, the
    distillation's and termination fine-tuning's retraining."""
    if n <= 256:
        return 256
    step = 1 << max((n - 1).bit_length() - 3, 0)
    return -(-n // step) * step


def train(
    model: nets.HSPNet,
    loss_fn: Loss,
    train_set: dict,
    val_set: dict | None,
    config: BCConfig,
    log: Callable[[str], None] | None = None,
) -> tuple[nets.HSPNet, list[dict]]:
    """Train `model` in place of a copy; returns the trained model and the loss history.

    The training set, its size, the model's input statistics and the loss's `pos_weight` are
    arguments of the compiled programs, which are cached by model structure, loss kind and the
    optimiser's settings: a second model of the same kind compiles nothing."""
    cfg = config
    graphdef, params, stats = nnx.split(model, nnx.Param, nets.Stat)
    cameras = tuple(model.cfg.cameras)
    program = _Program(graphdef, loss_fn, cameras, cfg.batch_size, cfg.log_every, cfg.lr,
                       cfg.weight_decay, cfg.grad_clip, cfg.augment_pad)  # fmt: skip
    opt_state = program.optimizer().init(params)
    n = len(train_set["demo"])
    rows = padded_rows(n)
    data = jax.tree.map(
        lambda x: jnp.asarray(np.pad(np.asarray(x), [(0, rows - n)] + [(0, 0)] * (np.ndim(x) - 1))),
        {k: v for k, v in train_set.items() if k != "demo"},
    )
    noise_std = {}
    if cfg.obs_noise > 0:
        noise_std = {
            k: cfg.obs_noise * jnp.maximum(jnp.std(data["obs"][k][:n], axis=0), 1e-3)
            for k in model.cfg.lowdim
        }
    pos_weight = jnp.float32(loss_fn.pos_weight)
    args = (stats, data, jnp.int32(n), noise_std, pos_weight)

    def chunk_loop(params, opt_state, rng):
        # Rolled scans over convolutions are 8-30x slower on XLA-CPU (and unrolling them
        # compiles for minutes): one jitted step per Python iteration there.
        losses = []
        for key in jax.random.split(rng, cfg.log_every):
            (params, opt_state), loss = _one_step(program, (params, opt_state), key, *args)
            losses.append(loss)
        return params, opt_state, jnp.mean(jnp.stack(losses))

    def chunk(params, opt_state, rng):
        return _chunk(program, params, opt_state, rng, *args)

    run_chunk = chunk_loop if cameras and jax.default_backend() == "cpu" else chunk

    val = None
    if val_set is not None:
        val = jax.tree.map(jnp.asarray, {k: v for k, v in val_set.items() if k != "demo"})
        n_val = len(val_set["demo"])
        if n_val > 4096:  # a fixed evaluation subset keeps evaluation cheap
            sel = np.random.default_rng(cfg.seed).choice(n_val, 4096, replace=False)
            val = jax.tree.map(lambda x: x[sel], val)
    history = []
    rng = jax.random.PRNGKey(cfg.seed)
    n_chunks = max(1, -(-cfg.steps // cfg.log_every))
    for c in range(n_chunks):
        rng, rng_c = jax.random.split(rng)
        params, opt_state, train_loss = run_chunk(params, opt_state, rng_c)
        row = {"step": (c + 1) * cfg.log_every, "train_loss": float(train_loss)}
        if val is not None:
            val_loss, metrics = _evaluate(program, params, stats, val, pos_weight)
            row["val_loss"] = float(val_loss)
            # A metric with no samples in the validation set (recall without a positive label)
            # is left out rather than reported as NaN.
            row.update({f"val_{k}": float(v) for k, v in metrics.items() if np.isfinite(v)})
        history.append(row)
        if log is not None:
            log(json.dumps(row))
    return nnx.merge(graphdef, params, stats), history


def plot_history(path: str | pathlib.Path, histories: dict[str, list[dict]]) -> pathlib.Path:
    """One PNG of train / validation loss curves, one panel per model."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    names = list(histories)
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        h = histories[name]
        steps = [r["step"] for r in h]
        ax.plot(steps, [r["train_loss"] for r in h], label="train")
        if h and "val_loss" in h[0]:
            ax.plot(steps, [r["val_loss"] for r in h], label="validation")
        ax.set_title(name)
        ax.set_xlabel("step")
        ax.legend()
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
