"""Residual DrQ-v2 (Yarats et al. 2021) on a frozen base policy: networks, acting, one update.

The skill policy is pi(o) = clip(pi_base(o) + pi_res(o), -1, 1) (the paper's section 4.2):
pi_base is the stage's behaviour-cloned skill (deterministic) and pi_res the actor trained here.
The actor's last layer starts at zero, so before any update pi_res(o) = 0 and the fine-tuned
policy is exactly the base policy.

As in DrQ-v2: a convolutional encoder per camera, trained by the critic's loss alone; actor and
critic each with their own trunk (linear to `feature_dim`, LayerNorm, tanh) and MLP of
`hidden` units; clipped double Q with a soft-updated target critic; a scheduled exploration std,
with the policy's noise clipped to `std_clip` inside the updates; random-shift augmentation of
the images. For residual learning, actor and critic also see the base action (a function of the
observation that they would otherwise have to learn from pixels), and the critic scores the
residual itself (`Critic`).

State observations (privileged object state + proprioception) skip the convolutions: the
encoder normalises the low-dimensional inputs with the statistics the base model was trained
with.

Every function here acts on ONE observation (dict of arrays without a batch axis) and is
vmapped by the caller, except `update`, which takes a batch.
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from rgen_jax.policy import networks as nets


@dataclasses.dataclass(frozen=True)
class DrQConfig:
    """Attributes (defaults: the paper's Table 5 where it gives them, else DrQ-v2's):
    cameras: image observation keys (empty: state observations).
    lowdim: low-dimensional observation keys, concatenated in this order.
    image_size: (H, W) of the images.
    channels: conv filters (DrQ-v2: 32).
    feature_dim: trunk output size (paper: 50).
    hidden: MLP width of actor and critic (paper: 1024).
    action_dim: action size (OSC_POSE + gripper).
    alpha: weight of the residual penalty alpha ||a_res||^2 in the reward (paper: 5).
    lr: Adam learning rate of encoder, actor and critic (paper: 1e-4).
    discount: gamma (paper: 0.99).
    n_step: n of the n-step returns (paper: 3).
    critic_tau: soft-update rate of the target critic (DrQ-v2: 0.01).
    std_clip: clip of the policy noise in the updates (DrQ-v2: 0.3).
    augment_pad: random-shift padding of the images in pixels (DrQ-v2: 4; 0: none).
    actor_delay: updates of the critic alone before the actor starts to learn (residual RL's
      critic burn-in): following an untrained critic's gradient drives the residual to
      saturation, far from the base policy, in the first hundred updates.
    """

    cameras: tuple[str, ...] = ()
    lowdim: tuple[str, ...] = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
    image_size: tuple[int, int] = (84, 84)
    channels: int = 32
    feature_dim: int = 50
    hidden: int = 1024
    action_dim: int = 7
    alpha: float = 5.0
    lr: float = 1e-4
    discount: float = 0.99
    n_step: int = 3
    critic_tau: float = 0.01
    std_clip: float = 0.3
    augment_pad: int = 4
    actor_delay: int = 1000


class Encoder(nnx.Module):
    """Observation -> representation: each camera's DrQ-v2 conv stack (4 conv 3x3, strides
    2, 1, 1, 1, ReLU), flattened, after the normalised low-dimensional inputs."""

    def __init__(self, cfg: DrQConfig, lowdim_size: int, rngs: nnx.Rngs):
        self.cfg = cfg
        self.convs = nnx.List([nets.drq_convs(cfg.channels, rngs) for _ in cfg.cameras])
        self.in_mean = nets.Stat(jnp.zeros(lowdim_size))
        self.in_std = nets.Stat(jnp.ones(lowdim_size))
        conv = nets.drq_conv_size(cfg.image_size, cfg.channels)
        self.repr_dim = lowdim_size + len(cfg.cameras) * conv

    def __call__(self, obs: dict[str, jax.Array]) -> jax.Array:
        low = nets.lowdim_vector(obs, self.cfg.lowdim)
        x = [(low - self.in_mean[...]) / self.in_std[...]]
        for convs, key in zip(self.convs, self.cfg.cameras, strict=True):
            x.append(nets.apply_convs(convs, obs[key]))
        return jnp.concatenate(x)


class _Trunk(nnx.Module):
    def __init__(self, cfg: DrQConfig, repr_dim: int, rngs: nnx.Rngs):
        self.proj = nnx.Linear(repr_dim, cfg.feature_dim, rngs=rngs)
        self.norm = nnx.LayerNorm(cfg.feature_dim, rngs=rngs)

    def __call__(self, h: jax.Array) -> jax.Array:
        return jnp.tanh(self.norm(self.proj(h)))


class Actor(nnx.Module):
    """(representation, base action) -> residual mean in [-1, 1]; the output layer starts at
    zero, so the residual does too."""

    def __init__(self, cfg: DrQConfig, repr_dim: int, rngs: nnx.Rngs):
        self.trunk = _Trunk(cfg, repr_dim, rngs)
        a, f, hd = cfg.action_dim, cfg.feature_dim, cfg.hidden
        self.l1 = nnx.Linear(f + a, hd, rngs=rngs)
        self.l2 = nnx.Linear(hd, hd, rngs=rngs)
        zeros = nnx.initializers.zeros_init()
        self.out = nnx.Linear(hd, a, kernel_init=zeros, bias_init=zeros, rngs=rngs)

    def __call__(self, h: jax.Array, base: jax.Array) -> jax.Array:
        x = jnp.concatenate([self.trunk(h), base])
        x = jax.nn.relu(self.l2(jax.nn.relu(self.l1(x))))
        return jnp.tanh(self.out(x))


class Critic(nnx.Module):
    """(representation, base action, residual) -> (Q1, Q2) + alpha ||residual||^2.

    The network predicts Q plus the current step's penalty, which is known exactly: the agent
    subtracts it analytically (`DrQ.q`). Left to the network, the penalty's curvature is learned
    only where exploration noise reaches, and the actor climbs the critic's overestimates just
    outside (on a reach task the residual saturated within 100 updates); added exactly, it
    pulls every residual back towards the base policy with slope 2 alpha.

    The critic scores the residual, not the executed action clip(base + residual): the penalty
    alpha ||residual||^2 is a function of the residual, which clipping would hide wherever the
    base action is saturated."""

    def __init__(self, cfg: DrQConfig, repr_dim: int, rngs: nnx.Rngs):
        self.trunk = _Trunk(cfg, repr_dim, rngs)
        a, f, hd = cfg.action_dim, cfg.feature_dim, cfg.hidden
        self.q = nnx.List(
            [
                nnx.List([nnx.Linear(f + 2 * a, hd, rngs=rngs), nnx.Linear(hd, hd, rngs=rngs),
                          nnx.Linear(hd, 1, rngs=rngs)])
                for _ in range(2)
            ]
        )  # fmt: skip

    def __call__(self, h: jax.Array, base: jax.Array, residual: jax.Array) -> jax.Array:
        x = jnp.concatenate([self.trunk(h), base, residual])
        qs = []
        for l1, l2, l3 in self.q:
            qs.append(l3(jax.nn.relu(l2(jax.nn.relu(l1(x)))))[0])
        return jnp.stack(qs)


@struct.dataclass
class AgentState:
    """Trained parameters, optimiser states and the target critic.

    Attributes:
      encoder, actor, critic, target: `nnx.Param` states (target: the target critic's).
      stats: the encoder's input statistics (`nets.Stat`, not trained).
      critic_opt: Adam state over (encoder, critic).
      actor_opt: Adam state over the actor.
      updates: () int32 gradient updates taken.
    """

    encoder: nnx.State
    actor: nnx.State
    critic: nnx.State
    target: nnx.State
    stats: nnx.State
    critic_opt: Any
    actor_opt: Any
    updates: jax.Array


@struct.dataclass
class Deployed:
    """What a deployed residual needs of an `AgentState`: the encoder and the actor."""

    encoder: nnx.State
    actor: nnx.State
    stats: nnx.State


def deployed(st: AgentState) -> Deployed:
    return Deployed(encoder=st.encoder, actor=st.actor, stats=st.stats)


@dataclasses.dataclass(frozen=True)
class DrQ:
    """The agent's static parts (graph definitions, optimiser) and its pure functions.

    Build with `make`; `init` gives the `AgentState`.
    """

    config: DrQConfig
    lowdim_size: int
    graphdefs: tuple  # (encoder, actor, critic)
    tx: optax.GradientTransformation

    def residual(self, st: AgentState | Deployed, obs: dict, base: jax.Array) -> jax.Array:
        """The deterministic residual pi_res(o) of one observation (deployment)."""
        ge, ga, _ = self.graphdefs
        enc = nnx.merge(ge, st.encoder, st.stats)
        return nnx.merge(ga, st.actor)(enc(obs), base)

    def explore(
        self, st: AgentState, obs: dict, base: jax.Array, rng: jax.Array, std: jax.Array
    ) -> jax.Array:
        """An exploratory residual: the mean plus Gaussian noise of `std`, clipped to [-1, 1]
        (DrQ-v2's truncated normal while acting)."""
        mean = self.residual(st, obs, base)
        return jnp.clip(mean + std * jax.random.normal(rng, mean.shape), -1.0, 1.0)

    def q(self, critic: Critic, h: jax.Array, base: jax.Array, residual: jax.Array) -> jax.Array:
        """(Q1, Q2) of a residual: the network's output minus alpha ||residual||^2."""
        return critic(h, base, residual) - self.config.alpha * jnp.sum(residual**2)

    def _noisy(self, act, h, base, rng, std):
        mean = act(h, base)
        noise = jnp.clip(std * jax.random.normal(rng, mean.shape), -self.config.std_clip,
                         self.config.std_clip)  # fmt: skip
        return jnp.clip(mean + noise, -1.0, 1.0)

    def _augment(self, rng: jax.Array, obs: dict) -> dict:
        pad = self.config.augment_pad
        if not pad or not self.config.cameras:
            return obs
        obs = dict(obs)
        for i, key in enumerate(self.config.cameras):
            keys = jax.random.split(jax.random.fold_in(rng, i), obs[key].shape[0])
            obs[key] = jax.vmap(lambda k, im: nets.random_shift(k, im, pad))(keys, obs[key])
        return obs

    def update(
        self, st: AgentState, batch: dict, rng: jax.Array, std: jax.Array
    ) -> tuple[AgentState, dict]:
        """One DrQ-v2 update on a batch of n-step transitions (`replay.sample`): the critic
        (and encoder) on the clipped double-Q target, then the actor on min(Q1, Q2) of its own
        noisy action, then the target critic's soft update."""
        cfg = self.config
        rng_a, rng_b, rng_n, rng_p = jax.random.split(rng, 4)
        n = batch["reward"].shape[0]
        obs = self._augment(rng_a, batch["obs"])
        next_obs = self._augment(rng_b, batch["next_obs"])
        ge, ga, gc = self.graphdefs

        enc_next = jax.vmap(nnx.merge(ge, st.encoder, st.stats))(next_obs)
        h_next = jax.lax.stop_gradient(enc_next)
        act = nnx.merge(ga, st.actor)
        next_a = jax.vmap(lambda h, b, r: self._noisy(act, h, b, r, std))(
            h_next, batch["next_base_action"], jax.random.split(rng_n, n)
        )
        target = nnx.merge(gc, st.target)
        target_q = jax.vmap(lambda h, b, r: self.q(target, h, b, r))(
            h_next, batch["next_base_action"], next_a
        )
        y = batch["reward"] + batch["discount"] * jnp.min(target_q, axis=1)
        y = jax.lax.stop_gradient(y)

        def critic_loss(params):
            enc_p, cri_p = params
            h = jax.vmap(nnx.merge(ge, enc_p, st.stats))(obs)
            cri = nnx.merge(gc, cri_p)
            q = jax.vmap(lambda h, b, r: self.q(cri, h, b, r))(
                h, batch["base_action"], batch["residual"]
            )
            return jnp.mean(jnp.sum((q - y[:, None]) ** 2, axis=1)), (h, q)

        (c_loss, (h, q)), grads = jax.value_and_grad(critic_loss, has_aux=True)(
            (st.encoder, st.critic)
        )
        upd, critic_opt = self.tx.update(grads, st.critic_opt, (st.encoder, st.critic))
        encoder, critic = optax.apply_updates((st.encoder, st.critic), upd)

        h = jax.lax.stop_gradient(h)
        cri = nnx.merge(gc, critic)
        keys = jax.random.split(rng_p, n)

        def actor_loss(actor_p):
            a_mod = nnx.merge(ga, actor_p)
            a = jax.vmap(lambda hh, b, r: self._noisy(a_mod, hh, b, r, std))(
                h, batch["base_action"], keys
            )
            qa = jax.vmap(lambda hh, b, r: self.q(cri, hh, b, r))(h, batch["base_action"], a)
            return -jnp.mean(jnp.min(qa, axis=1))

        def actor_step(_):
            loss, grads = jax.value_and_grad(actor_loss)(st.actor)
            upd, opt = self.tx.update(grads, st.actor_opt, st.actor)
            return optax.apply_updates(st.actor, upd), opt, loss

        actor, actor_opt, a_loss = jax.lax.cond(
            st.updates >= cfg.actor_delay,
            actor_step,
            lambda _: (st.actor, st.actor_opt, jnp.zeros(())),
            None,
        )
        tau = cfg.critic_tau
        target = jax.tree.map(lambda t, c: (1 - tau) * t + tau * c, st.target, critic)
        metrics = {
            "critic_loss": c_loss,
            "actor_loss": a_loss,
            "q": jnp.mean(q),
            "target_q": jnp.mean(y),
        }
        new = st.replace(
            encoder=encoder,
            actor=actor,
            critic=critic,
            target=target,
            critic_opt=critic_opt,
            actor_opt=actor_opt,
            updates=st.updates + 1,
        )
        return new, metrics


def make(cfg: DrQConfig, lowdim_size: int, rng: jax.Array, in_mean=None, in_std=None):
    """(agent, initial state). `in_mean` / `in_std` normalise the low-dimensional inputs (the
    base model's statistics; default: none)."""
    rngs = nnx.Rngs(rng)
    enc = Encoder(cfg, lowdim_size, rngs)
    if in_mean is not None:
        enc.in_mean[...] = jnp.asarray(in_mean, jnp.float32)
        enc.in_std[...] = jnp.asarray(in_std, jnp.float32)
    actor = Actor(cfg, enc.repr_dim, rngs)
    critic = Critic(cfg, enc.repr_dim, rngs)
    ge, enc_p, stats = nnx.split(enc, nnx.Param, nets.Stat)
    ga, act_p = nnx.split(actor, nnx.Param)
    gc, cri_p = nnx.split(critic, nnx.Param)
    tx = optax.adam(cfg.lr)
    agent = DrQ(config=cfg, lowdim_size=lowdim_size, graphdefs=(ge, ga, gc), tx=tx)
    state = AgentState(
        encoder=enc_p,
        actor=act_p,
        critic=cri_p,
        target=jax.tree.map(jnp.copy, cri_p),
        stats=stats,
        critic_opt=tx.init((enc_p, cri_p)),
        actor_opt=tx.init(act_p),
        updates=jnp.zeros((), jnp.int32),
    )
    return agent, state
