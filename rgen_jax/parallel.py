"""Data parallelism: one environment batch split over the devices of a 1-D mesh.

Every batched job in rgen-jax (generation attempts, evaluation rollouts) is a pure function of
per-environment PRNG keys, vmapped over the batch. `data_parallel` runs such a function with
`shard_map` over a 1-D mesh named `batch`: each device runs the single-device program on its
slice of the batch, parameters replicated, no communication inside (every device's while
loops stop on their own). Outputs come back as one array over the whole batch, so callers are
the same for one device and for many; the results are those of the single-device run for the
same keys, up to float32 round-off (XLA may compile a smaller per-device batch differently;
tests/test_parallel.py).

Several hosts: call `initialize()` first (`jax.distributed.initialize`); the mesh then spans
every process's devices, each process passes the same full inputs (they are derived from the
seed) and gets the full outputs back.

  mesh = parallel.make_mesh()                 # all devices
  run = parallel.data_parallel(jax.vmap(one_episode), mesh)
  records = jax.device_get(run(keys))         # keys (B, 2), B a multiple of mesh.size
"""

from collections.abc import Callable

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"


def initialize(**kwargs) -> None:
    """`jax.distributed.initialize` for several hosts (its arguments, or its auto-detection of
    SLURM / Open MPI / cloud TPU settings); call before any other JAX call."""
    jax.distributed.initialize(**kwargs)


def make_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `devices` devices (default: all of them)."""
    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise ValueError(
            f"--devices {n}: this run sees {len(available)} "
            f"{available[0].platform} device(s); choose 1 to {len(available)}"
        )
    return Mesh(np.array(available[:n]), (AXIS,))


def check_batch(batch: int, mesh: Mesh | None) -> None:
    """One clear error when `batch` cannot be split evenly over the mesh."""
    if mesh is not None and batch % mesh.size:
        raise ValueError(
            f"batch {batch} is not a multiple of the {mesh.size} devices; "
            "choose a multiple, or other --devices"
        )


def _spec(axis: int | None) -> P:
    if axis is None:
        return P()
    return P(*([None] * axis), AXIS)


def data_parallel(
    fn: Callable,
    mesh: Mesh | None,
    in_axes: tuple[int | None, ...] = (0,),
    out_axes=0,
) -> Callable:
    """`jit(fn)` with its batch split over `mesh`.

    Args:
      fn: a batched function (usually `jax.vmap` of a per-environment function).
      mesh: from `make_mesh`; None or a one-device mesh gives plain `jax.jit(fn)`.
      in_axes: per positional argument, the axis that holds the batch (0), or None for an
        argument that every device gets whole (parameters, modes).
      out_axes: the batch axis of the outputs: an int or None for all of them, or a pytree
        prefix of the outputs with an int or None per subtree.

    Returns:
      `f(*args)` on arrays over the whole batch; the batch must be a multiple of `mesh.size`.
    """
    if mesh is None or mesh.size == 1:
        return jax.jit(fn)
    in_specs = tuple(_spec(a) for a in in_axes)
    out_specs = jax.tree.map(_spec, out_axes, is_leaf=lambda x: x is None or isinstance(x, int))
    sharded = jax.jit(
        jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    )
    shardings = [NamedSharding(mesh, s) for s in in_specs]

    def run(*args):
        if len(args) != len(in_axes):
            raise TypeError(f"expected {len(in_axes)} arguments (in_axes), got {len(args)}")
        for a, axis in zip(args, in_axes, strict=True):
            if axis is not None:
                for leaf in jax.tree.leaves(a):
                    check_batch(leaf.shape[axis], mesh)
        placed = [
            jax.tree.map(lambda x, s=s: _place(x, s), a)
            for a, s in zip(args, shardings, strict=True)
        ]
        out = sharded(*placed)
        if jax.process_count() > 1:
            out = multihost_utils.process_allgather(out, tiled=True)
        return out

    return run


def _place(x, sharding: NamedSharding) -> jax.Array:
    """`x` as a global array with `sharding` (every process holds the full `x`)."""
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
