"""robosuite's UniformRandomSampler with overlap rejection, in JAX (reference/tasks.md 1.8).

Objects are placed in order. Each draws `num_candidates` uniform (x, y, yaw) samples at once and
takes the first that keeps its horizontal distance to every already-placed object above the sum of
their `horizontal_radius` values (robosuite's rejection; its vertical-overlap test always holds
for objects resting on the same table, so it is not repeated). z is
`reference_z + z_offset - bottom_offset`, so objects are dropped from just above the table.
"""

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where one object may appear.

    Attributes:
      x_range: (lo, hi) of x relative to the reference (m); lo == hi fixes it.
      y_range: (lo, hi) of y relative to the reference (m).
      yaw_range: (lo, hi) yaw about world z (rad).
      z_offset: extra height above the reference (m).
      bottom_offset: z of the object's bottom in its body frame (m, negative).
      horizontal_radius: radius used for the overlap rejection (m).
      reference: the reference point, (0, 0, table top) for table placements.
    """

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    yaw_range: tuple[float, float]
    z_offset: float
    bottom_offset: float
    horizontal_radius: float
    reference: tuple[float, float, float] = (0.0, 0.0, 0.8)


@struct.dataclass
class Placed:
    """Sampled poses of a sequence of placements.

    Attributes:
      pos: (n, 3) world positions of the body frames (m).
      quat: (n, 4) w-x-y-z orientations (yaw only).
      yaw: (n,) the sampled yaws (rad).
      valid: (n,) whether a non-overlapping candidate was found.
    """

    pos: jax.Array
    quat: jax.Array
    yaw: jax.Array
    valid: jax.Array


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """w-x-y-z quaternion of a rotation by `yaw` about world z."""
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)])


def sample_placements(
    rng: jax.Array, placements: tuple[Placement, ...], num_candidates: int = 64
) -> Placed:
    """Sample every placement in order with rejection against the earlier ones."""
    pos_list, yaw_list, valid_list = [], [], []
    for i, p in enumerate(placements):
        rng, rng_x, rng_y, rng_yaw = jax.random.split(rng, 4)
        shape = (num_candidates,)
        x = jax.random.uniform(rng_x, shape, minval=p.x_range[0], maxval=p.x_range[1])
        y = jax.random.uniform(rng_y, shape, minval=p.y_range[0], maxval=p.y_range[1])
        yaw = jax.random.uniform(rng_yaw, shape, minval=p.yaw_range[0], maxval=p.yaw_range[1])
        xy = jnp.stack([x + p.reference[0], y + p.reference[1]], axis=-1)
        ok = jnp.ones(shape, bool)
        for j in range(i):
            dist = jnp.linalg.norm(xy - pos_list[j][:2], axis=-1)
            ok &= dist > p.horizontal_radius + placements[j].horizontal_radius
        k = jnp.argmax(ok)  # first valid candidate (0 if none)
        z = p.reference[2] + p.z_offset - p.bottom_offset
        pos_list.append(jnp.array([xy[k, 0], xy[k, 1], z]))
        yaw_list.append(yaw[k])
        valid_list.append(ok[k])
    yaws = jnp.stack(yaw_list)
    return Placed(
        pos=jnp.stack(pos_list),
        quat=jax.vmap(yaw_quat)(yaws),
        yaw=yaws,
        valid=jnp.stack(valid_list),
    )
