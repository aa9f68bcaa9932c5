"""The Hybrid Skill Policy's networks (Flax NNX): per-camera DrQ-v2 encoders fused with
proprioception, and three heads: initiation pose, skill action (GMM), termination.

Every model maps a robomimic observation dict of ONE environment (images (84, 84, 3) uint8,
low-dimensional vectors) to the raw outputs of its head; `vmap` batches it. The decoders and
losses below turn raw outputs into poses, actions and probabilities. Normalisation statistics of
the inputs (and of the pose targets) live in the model as `Stat` variables, so a checkpoint
rebuilds the policy alone: split with `nnx.split(model, nnx.Param, Stat)` and train the params.

Skill head: a 5-mode Gaussian mixture over the 7-D action (robomimic's BC-GMM, the head the
MimicGen and SkillMimicGen policies use), because generated skill data is multi-modal (several
source demos transformed to one scene, action noise) and a unimodal regressor averages modes.
Means pass through tanh (actions lie in [-1, 1]); at deployment the mean of the most likely
mode is taken (robomimic's low-noise evaluation). The gripper command, which is binary (its
sign is what the controller uses), gets its own Bernoulli logit: inside the mixture its exact
+-1 values let one component buy unbounded likelihood with a vanishing std and starve the rest.
"""

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from rgen_jax import geometry

POSE, SKILL, TERM = "pose", "skill", "term"
# The termination fine-tuning's success predictor p_i(s): a TERM head on the privileged state.
SUCCESS = "success"

# Low-dimensional inputs: the privileged state (proprioception + object poses) and the
# proprioception that image models see beside their cameras.
STATE_LOWDIM = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
IMAGE_LOWDIM = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


class Stat(nnx.Variable):
    """A non-trained statistic stored with the model (input / target normalisation)."""


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Attributes:
    cameras: image observation keys (e.g. "agentview_image"); empty for state observations.
    lowdim: low-dimensional observation keys, concatenated in this order.
    image_size: (H, W) of the images.
    channels: conv filters (DrQ-v2: 32).
    feature_dim: per-camera feature size after the encoder's linear + LayerNorm (DrQ-v2: 50).
    hidden: trunk MLP widths.
    gmm_modes: mixture components of the skill head.
    action_dim: action size (7: OSC_POSE + gripper).
    min_std: floor on the mixture standard deviations.
    """

    cameras: tuple[str, ...] = ("agentview_image", "robot0_eye_in_hand_image")
    lowdim: tuple[str, ...] = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
    image_size: tuple[int, int] = (84, 84)
    channels: int = 32
    feature_dim: int = 50
    hidden: tuple[int, ...] = (512, 512)
    gmm_modes: int = 5
    action_dim: int = 7
    min_std: float = 1e-4


def head_size(kind: str, cfg: NetConfig) -> int:
    if kind == POSE:
        return 9  # position (3) + 6-D rotation
    if kind == SKILL:
        return cfg.gmm_modes * (1 + 2 * (cfg.action_dim - 1)) + 1
    if kind == TERM:
        return 1
    raise ValueError(f"unknown head {kind!r}; choose from {POSE}, {SKILL}, {TERM}")


def drq_convs(channels: int, rngs: nnx.Rngs) -> nnx.List:
    """DrQ-v2's conv stack: 4 conv 3x3 (stride 2, 1, 1, 1), `channels` filters, no padding."""
    return nnx.List(
        [
            nnx.Conv(3 if i == 0 else channels, channels, (3, 3), strides=2 if i == 0 else 1,
                     padding="VALID", rngs=rngs)
            for i in range(4)
        ]
    )  # fmt: skip


def drq_conv_size(image_size: tuple[int, int], channels: int) -> int:
    """Flattened output size of `drq_convs` on (H, W) images."""
    h, w = image_size
    return ((h - 3) // 2 + 1 - 6) * ((w - 3) // 2 + 1 - 6) * channels


def apply_convs(convs: nnx.List, image: jax.Array) -> jax.Array:
    """A uint8 (H, W, 3) image through `drq_convs` (ReLU after each), flattened."""
    x = image.astype(jnp.float32) / 255.0 - 0.5
    for conv in convs:
        x = jax.nn.relu(conv(x))
    return x.reshape(-1)


class ConvEncoder(nnx.Module):
    """DrQ-v2 encoder: 4 conv 3x3 (stride 2, 1, 1, 1) + ReLU, then linear, LayerNorm, tanh."""

    def __init__(self, cfg: NetConfig, rngs: nnx.Rngs):
        self.convs = drq_convs(cfg.channels, rngs)
        size = drq_conv_size(cfg.image_size, cfg.channels)
        self.proj = nnx.Linear(size, cfg.feature_dim, rngs=rngs)
        self.norm = nnx.LayerNorm(cfg.feature_dim, rngs=rngs)

    def __call__(self, image: jax.Array) -> jax.Array:
        return jnp.tanh(self.norm(self.proj(apply_convs(self.convs, image))))


class HSPNet(nnx.Module):
    """Observation -> raw head output, for one head kind ("pose", "skill" or "term").

    Args:
      kind: the head.
      cfg: architecture.
      lowdim_size: total size of the `cfg.lowdim` vectors.
      rngs: initialisation keys.
    """

    def __init__(self, kind: str, cfg: NetConfig, lowdim_size: int, rngs: nnx.Rngs):
        self.kind, self.cfg = kind, cfg
        self.encoders = nnx.List([ConvEncoder(cfg, rngs) for _ in cfg.cameras])
        self.in_mean = Stat(jnp.zeros(lowdim_size))
        self.in_std = Stat(jnp.ones(lowdim_size))
        # Pose targets are predicted normalised; position statistics of the training targets.
        self.pos_mean = Stat(jnp.zeros(3))
        self.pos_std = Stat(jnp.ones(3))
        sizes = (lowdim_size + cfg.feature_dim * len(cfg.cameras), *cfg.hidden)
        self.layers = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
        )
        self.out = nnx.Linear(sizes[-1], head_size(kind, cfg), rngs=rngs)

    def __call__(self, obs: dict[str, jax.Array]) -> jax.Array:
        low = lowdim_vector(obs, self.cfg.lowdim)
        x = [(low - self.in_mean[...]) / self.in_std[...]]
        for enc, key in zip(self.encoders, self.cfg.cameras, strict=True):
            x.append(enc(obs[key]))
        x = jnp.concatenate(x)
        for layer in self.layers:
            x = jax.nn.relu(layer(x))
        out = self.out(x)
        if self.kind == POSE:  # de-normalise the position: the output is a world pose
            out = jnp.concatenate([self.pos_mean[...] + self.pos_std[...] * out[:3], out[3:]])
        return out


def lowdim_vector(obs: dict[str, jax.Array], keys: tuple[str, ...]) -> jax.Array:
    """The low-dimensional observation keys of one environment as one float32 vector."""
    return jnp.concatenate([jnp.asarray(obs[k], jnp.float32).reshape(-1) for k in keys])


# -- Initiation pose ----------------------------------------------------------------------------


def decode_pose(out: jax.Array) -> jax.Array:
    """Pose output (position (3,), 6-D rotation (6,)) -> (4, 4) grip_site pose, world frame."""
    return geometry.pose_matrix(out[:3], geometry.rot6d_to_mat(out[3:9]))


def pose_errors(T_pred: jax.Array, T_target: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Position error (m) and rotation error (degrees) between two (4, 4) poses."""
    dpos = jnp.linalg.norm(T_pred[:3, 3] - T_target[:3, 3])
    return dpos, jnp.degrees(geometry.rotation_angle(T_pred[:3, :3], T_target[:3, :3]))


def pose_loss(T_pred: jax.Array, T_target: jax.Array, pos_scale: float = 0.1) -> jax.Array:
    """Squared position error in units of `pos_scale` m plus the squared chordal rotation error.

    ||dp / pos_scale||^2 + ||R - R*||_F^2; the chordal term is 8 sin^2(theta / 2), so 1 cm and
    about 4 degrees cost about the same at the default scale. Zero iff the poses agree.
    """
    dpos = (T_pred[:3, 3] - T_target[:3, 3]) / pos_scale
    return jnp.sum(dpos**2) + jnp.sum((T_pred[:3, :3] - T_target[:3, :3]) ** 2)


def quat_pose_loss(T_pred: jax.Array, pos: jax.Array, quat_wxyz: jax.Array) -> jax.Array:
    """`pose_loss` against a target given as position + quaternion (either sign)."""
    return pose_loss(T_pred, geometry.pose_matrix(pos, geometry.quat_to_mat(quat_wxyz)))


# -- Skill policy (GMM) -------------------------------------------------------------------------


def gmm_params(cfg: NetConfig, out: jax.Array):
    """Raw skill output -> mixture logits (M,), arm means (M, A-1) in [-1, 1], stds (M, A-1)
    and the gripper logit (the gripper command is binary: > 0 closes)."""
    m, a = cfg.gmm_modes, cfg.action_dim - 1
    logits = out[:m]
    mean = jnp.tanh(out[m : m + m * a].reshape(m, a))
    std = jax.nn.softplus(out[m + m * a : m + 2 * m * a].reshape(m, a)) + cfg.min_std
    return logits, mean, std, out[m + 2 * m * a]


def gmm_nll(cfg: NetConfig, out: jax.Array, action: jax.Array) -> jax.Array:
    """Negative log-likelihood of one action: arm under the mixture, gripper as a Bernoulli."""
    logits, mean, std, grip = gmm_params(cfg, out)
    z = (action[None, :-1] - mean) / std
    comp = -0.5 * jnp.sum(z**2 + 2 * jnp.log(std) + jnp.log(2 * jnp.pi), axis=-1)
    arm = -jax.nn.logsumexp(jax.nn.log_softmax(logits) + comp)
    return arm + bce_loss(grip, action[-1] > 0)


def gmm_mode(cfg: NetConfig, out: jax.Array) -> jax.Array:
    """Deterministic action: the most likely component's mean, the likelier gripper command."""
    logits, mean, _, grip = gmm_params(cfg, out)
    return jnp.concatenate([mean[jnp.argmax(logits)], jnp.where(grip > 0, 1.0, -1.0)[None]])


def gmm_sample(cfg: NetConfig, rng: jax.Array, out: jax.Array) -> jax.Array:
    """A sample of the mixture (arm clipped to [-1, 1]) and of the gripper command."""
    logits, mean, std, grip = gmm_params(cfg, out)
    rng_k, rng_a, rng_g = jax.random.split(rng, 3)
    k = jax.random.categorical(rng_k, logits)
    arm = jnp.clip(mean[k] + std[k] * jax.random.normal(rng_a, mean[k].shape), -1.0, 1.0)
    close = jax.random.bernoulli(rng_g, jax.nn.sigmoid(grip))
    return jnp.concatenate([arm, jnp.where(close, 1.0, -1.0)[None]])


# -- Termination ---------------------------------------------------------------------------------


def bce_loss(logit: jax.Array, label: jax.Array, pos_weight: jax.Array | float = 1.0) -> jax.Array:
    """Binary cross-entropy on a logit; `pos_weight` scales the positive term (class balance)."""
    label = jnp.asarray(label, jnp.float32)
    return -(
        pos_weight * label * jax.nn.log_sigmoid(logit) + (1.0 - label) * jax.nn.log_sigmoid(-logit)
    )


# -- Augmentation -------------------------------------------------------------------------------


def random_shift(rng: jax.Array, image: jax.Array, pad: int = 4) -> jax.Array:
    """DrQ's augmentation for one (H, W, C) image: replicate-pad by `pad`, random crop back."""
    h, w, _ = image.shape
    padded = jnp.pad(image, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    dy, dx = jax.random.randint(rng, (2,), 0, 2 * pad + 1)
    return jax.lax.dynamic_slice(padded, (dy, dx, 0), (h, w, image.shape[2]))
