"""Batching and auto-reset around `Env`.

`VmapEnv` runs a batch of independent environments in one jitted call. `AutoResetEnv` also resets,
inside the same step, exactly the environments whose episode ended (success, horizon, or a
simulator blow-up), with a fresh random reset drawn from each environment's own key.

Auto-reset semantics, for an environment whose episode ends at this step:
  - `reward`, `done` (True) and `info["success" | "truncated" | "unstable"]` describe the step that
    ended the old episode;
  - `data`, `ctrl`, `obs`, `step` (0) and `info["object_pos" | "object_quat"]` already belong to
    the new episode, so the next action acts on a valid state.
Unstable environments are counted in `info["unstable"]` and never stepped further.

`batched_scan` runs per-environment episodes (a scan over steps) for a batch of environments.
"""

import jax
import jax.numpy as jnp

from rgen_jax.sim.env import OSC, Env, State


def select_envs(mask: jax.Array, new, old):
    """Per-environment `where` over two batched pytrees: `new` where the (B,) mask holds."""

    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - 1))
        return jnp.where(m, a, b)

    return jax.tree.map(pick, new, old)


def batched_scan(step, carry, xs=None, length: int | None = None, xs_batched: bool = False):
    """`jax.vmap` of the per-environment `lax.scan(step, carry, xs, length)` over a batch, as a
    scan of the vmapped step: same results, half the tracing.

    `vmap` of a scan batches its body once with the carries that start unbatched (a constant
    counter, a zero flag, a field of `Env`'s template data) and again once they turn out to be
    batched, and does so for every scan and while loop nested in the body; a Threading episode
    of scripted steps traces in 12 s that way and in 6 s as this scan of a vmapped step (CPU),
    compiles in about three quarters of the time, and gives equal outputs.

    Args:
      step: `(carry, x) -> (carry, y)` of one environment.
      carry: the batch's initial carries, every leaf with a leading batch axis (B, ...), as
        `jax.vmap` of a per-environment start gives them.
      xs: per-step inputs: shared by the batch (T, ...), or per environment (B, T, ...) with
        `xs_batched`; None with `length`.

    Returns:
      `(carry (B, ...), ys (B, T, ...))`, batch first, as `jax.vmap` of the scan returns them.
    """
    if xs_batched:
        xs = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), xs)
    vstep = jax.vmap(step, in_axes=(0, 0 if xs_batched else None))
    carry, ys = jax.lax.scan(vstep, carry, xs, length=length)
    return carry, jax.tree.map(lambda y: jnp.swapaxes(y, 0, 1), ys)


class VmapEnv:
    """A batch of `batch_size` environments; every array gains a leading batch axis.

    Args:
      env: the single-environment `Env`.
      batch_size: number of environments.
    """

    def __init__(self, env: Env, batch_size: int):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.env = env
        self.batch_size = batch_size

    def reset(self, rng: jax.Array) -> State:
        """Reset all environments from one key (split into one key per environment)."""
        return jax.vmap(self.env.reset)(jax.random.split(rng, self.batch_size))

    def step(self, state: State, action: jax.Array, mode: str = OSC) -> State:
        """Step all environments; `action` is (B, 7) for "osc", (B, 8) for "joint"."""
        return jax.vmap(lambda s, a: self.env.step(s, a, mode))(state, action)


class AutoResetEnv(VmapEnv):
    """`VmapEnv` that resets finished environments inside `step` (see module docstring)."""

    def step(self, state: State, action: jax.Array, mode: str = OSC) -> State:
        env = self.env
        data, cs = jax.vmap(lambda d, c, a: env.step_physics(d, c, a, mode))(
            state.data, state.ctrl, action
        )
        step = state.step + 1
        status = jax.vmap(env.status)(data, step)
        done = status["done"]
        keys = jax.vmap(jax.random.split)(state.rng)
        rng_next, rng_reset = keys[:, 0], keys[:, 1]

        def reset_finished(args):
            data, cs, step = args
            data0, cs0 = jax.vmap(env.reset_physics)(rng_reset)
            data, cs = select_envs(done, (data0, cs0), (data, cs))
            return data, cs, jnp.where(done, 0, step)

        # Batch-level cond: the reset work is skipped entirely on steps where nothing finished.
        data, cs, step = jax.lax.cond(
            jnp.any(done), reset_finished, lambda args: args, (data, cs, step)
        )
        return jax.vmap(env.make_state)(data, cs, rng_next, step, status)
