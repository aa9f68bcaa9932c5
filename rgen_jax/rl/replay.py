"""A fixed-capacity replay buffer on the device for many parallel environments, with n-step
returns computed when sampling.

Every control step writes one transition per environment, so the storage is time-major: each
field is an array (T, N, ...) for T time slots of N environments, written as a ring (slot
`ptr`, then `ptr + 1`, ...). A transition holds what the learner needs to bootstrap from any
step, the way DrQ-v2's and FastTD3's buffers do: the observation, the action, the reward, the
observation after the step (before any reset) and two flags, `terminal` (the episode ended in
a state whose value is zero: success or failure) and `done` (the episode ended: terminal or out
of time). Images stay uint8.

An n-step sample starting at slot t of environment e sums rewards along e's own time axis,
    R = r_t + g r_{t+1} + ... + g^(m-1) r_{t+m-1},
where m <= n stops at the first `done` (the episode's last step), and bootstraps from the
next observation of step t+m-1 with discount g^m, or 0 if that step was terminal. A timeout
therefore bootstraps and a success or failure does not. Only starts whose n slots are written
are drawn (the newest n-1 slots wait until the window is complete), so no sample reads an
unwritten or overwritten slot.
"""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Replay:
    """Attributes:
    data: pytree of (T, N, ...) arrays; its leaves are the transition's fields.
    ptr: () int32 next slot written.
    count: () int32 slots written so far (at most T).
    """

    data: dict
    ptr: jax.Array
    count: jax.Array

    @property
    def capacity(self) -> int:
        """Time slots T."""
        return jax.tree.leaves(self.data)[0].shape[0]

    @property
    def num_envs(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[1]


def init(example: dict, capacity: int) -> Replay:
    """An empty buffer of `capacity` time slots for transitions shaped like `example`, a pytree
    of (N, ...) arrays (one transition per environment; its values are not stored)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be at least 1 time slot, got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), example)
    return Replay(data=data, ptr=jnp.zeros((), jnp.int32), count=jnp.zeros((), jnp.int32))


def add(buf: Replay, transition: dict) -> Replay:
    """Write one step's transitions (pytree of (N, ...)) at the next slot, overwriting the
    oldest once the buffer is full."""
    data = jax.tree.map(
        lambda d, x: jax.lax.dynamic_update_index_in_dim(d, x.astype(d.dtype), buf.ptr, 0),
        buf.data,
        transition,
    )
    t = buf.capacity
    return Replay(data=data, ptr=(buf.ptr + 1) % t, count=jnp.minimum(buf.count + 1, t))


def num_samplable(buf: Replay, n_step: int) -> jax.Array:
    """Transitions an n-step sample can start at: (count - n + 1) slots times N environments."""
    return jnp.maximum(buf.count - n_step + 1, 0) * buf.num_envs


def sample(buf: Replay, rng: jax.Array, batch: int, n_step: int, discount: float) -> dict:
    """`batch` n-step transitions drawn uniformly over the complete windows.

    Returns the start step's fields (`obs`, `action` and any other field but the ones below),
    with `reward` replaced by the n-step return, `discount` the bootstrap factor (g^m, or 0 after
    a terminal step), `next_obs` (and every other `next_*` field) from the window's last step.
    The caller makes sure `num_samplable(buf, n_step) > 0`.
    """
    t_cap, n_env = buf.capacity, buf.num_envs
    rng_t, rng_e = jax.random.split(rng)
    windows = jnp.maximum(buf.count - n_step + 1, 1)
    oldest = jnp.where(buf.count < t_cap, 0, buf.ptr)
    t0 = (oldest + jax.random.randint(rng_t, (batch,), 0, windows)) % t_cap
    env = jax.random.randint(rng_e, (batch,), 0, n_env)
    steps = (t0[:, None] + jnp.arange(n_step)[None, :]) % t_cap  # (batch, n)
    reward = buf.data["reward"][steps, env[:, None]]
    done = buf.data["done"][steps, env[:, None]]
    # alive[k]: step t0 + k lies in the start step's episode (no `done` before it).
    alive = jnp.concatenate(
        [jnp.ones((batch, 1), bool), jnp.cumprod(~done[:, :-1], axis=1).astype(bool)], axis=1
    )
    powers = discount ** jnp.arange(n_step, dtype=jnp.float32)
    ret = jnp.sum(jnp.where(alive, reward * powers, 0.0), axis=1)
    last = jnp.sum(alive, axis=1) - 1  # index of the window's last step
    t_last = steps[jnp.arange(batch), last]
    terminal = buf.data["terminal"][t_last, env]
    boot = jnp.where(terminal, 0.0, discount ** (last + 1).astype(jnp.float32))
    out = {}
    for key, value in buf.data.items():
        if key in ("reward", "done", "terminal"):
            continue
        at = t_last if key.startswith("next_") else t0
        out[key] = jax.tree.map(lambda x, at=at: x[at, env], value)
    out["reward"] = ret
    out["discount"] = boot
    return out
