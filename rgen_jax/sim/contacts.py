"""Contact queries on MJX data (robosuite's `check_contact` and `_check_grasp`)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


def geom_ids(model: mujoco.MjModel, names) -> np.ndarray:
    """Integer ids of named geoms; one clear error for an unknown name."""
    out = []
    for name in names:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if i < 0:
            raise ValueError(f"scene has no geom '{name}'")
        out.append(i)
    return np.array(out, dtype=np.int32)


def body_geom_ids(model: mujoco.MjModel, body: str) -> np.ndarray:
    """Ids of all geoms attached directly to `body`."""
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if b < 0:
        raise ValueError(f"scene has no body '{body}'")
    return np.nonzero(model.geom_bodyid == b)[0].astype(np.int32)


def in_contact(d: mjx.Data, geoms_a: np.ndarray, geoms_b: np.ndarray) -> jax.Array:
    """() bool: some active contact joins a geom of `geoms_a` with a geom of `geoms_b`.

    Active means penetrating or touching (dist <= 0), as MuJoCo lists contacts with zero margin.
    Only contacts that the scene's `<pair>`s generate can be seen.
    """
    contact = d._impl.contact
    if contact.geom.shape[0] == 0:
        return jnp.zeros((), bool)
    g1, g2 = contact.geom[:, 0], contact.geom[:, 1]
    a1 = jnp.isin(g1, geoms_a)
    a2 = jnp.isin(g2, geoms_a)
    b1 = jnp.isin(g1, geoms_b)
    b2 = jnp.isin(g2, geoms_b)
    active = contact.dist <= 0.0
    return jnp.any(active & ((a1 & b2) | (a2 & b1)))


def grasped(d: mjx.Data, pad1: np.ndarray, pad2: np.ndarray, obj: np.ndarray) -> jax.Array:
    """robosuite `_check_grasp`: both finger pads touch the object."""
    return in_contact(d, pad1, obj) & in_contact(d, pad2, obj)


def grasped_tolerant(
    d: mjx.Data,
    pad1: np.ndarray,
    pad2: np.ndarray,
    finger1: np.ndarray,
    finger2: np.ndarray,
    obj: np.ndarray,
) -> jax.Array:
    """MimicGen `_check_grasp_tolerant`: both pads touch the object, or one pad and the other
    finger's body do (a handle pinched between a pad and the opposite finger)."""
    p1, p2 = in_contact(d, pad1, obj), in_contact(d, pad2, obj)
    f1, f2 = in_contact(d, finger1, obj), in_contact(d, finger2, obj)
    return (p1 & p2) | (f1 & p2) | (f2 & p1)
