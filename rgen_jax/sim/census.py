"""Contact census: which geom pairs of a scene touch, how often, and with how many points.

MJX computes every contact slot of every candidate pair in every substep, and the solver's
problem grows with the slots that `max_contact_points` lets through (per condim), whether
they touch or not. A census runs a policy in the environment and counts, per geom pair and
per substep, the contacts that are active (distance <= 0) or within the pair's margin (the
solver sees these), so a scene can drop pairs that never come close and cap the points where
no state needs more:

    counts = census.run(env, init, policy, keys, steps)
    rows = census.pair_rows(env.mj_model, counts)

Counts cover every substep of every control step (`Env.step_physics(probe=...)`), not only the
states at control steps: an impact shorter than a control step is seen.
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from rgen_jax.sim.env import OSC, Env, State
from rgen_jax.sim.wrappers import batched_scan

CONDIMS = (1, 3, 4, 6)


def _pair_key(contact, ngeom: int) -> jax.Array:
    """(ncon,) index of each slot's unordered geom pair in [0, ngeom**2); -1 geoms map to 0."""
    g = jnp.maximum(contact.geom, 0)
    lo, hi = jnp.minimum(g[:, 0], g[:, 1]), jnp.maximum(g[:, 0], g[:, 1])
    return lo * ngeom + hi


def probe(ngeom: int, condims: np.ndarray) -> Callable[[mjx.Data], dict]:
    """A substep probe (`Env.step_physics`): per geom pair the active points and whether any
    slot is within margin; per condim the active slots and whether every slot is within
    margin (the `max_contact_points` cap may be dropping candidates). `condims`: (ncon,) the
    condim of each slot (`slot_dims`)."""
    dims = [d for d in CONDIMS if np.any(condims == d)]

    def fn(d: mjx.Data) -> dict:
        c = d._impl.contact
        valid = c.geom[:, 0] >= 0
        active = valid & (c.dist <= 0.0)
        near = valid & (c.dist < c.includemargin)
        key = _pair_key(c, ngeom)
        seg = lambda x: jax.ops.segment_sum(x.astype(jnp.int32), key, ngeom * ngeom)  # noqa: E731
        group_active = jnp.stack([jnp.sum(active[condims == k]) for k in dims])
        group_full = jnp.stack([jnp.all(near[condims == k]) for k in dims])
        return {"points": seg(active), "near": seg(near) > 0, "group_active": group_active,
                "group_full": group_full}  # fmt: skip

    return fn


def slot_dims(env: Env) -> np.ndarray:
    """(ncon,) the condim of each contact slot (static in MJX)."""
    d = mjx.make_data(env.mj_model, impl="jax")
    return np.asarray(d._impl.contact.dim)


def run(
    env: Env,
    init: Callable[[jax.Array], object],
    policy: Callable[[object, State], tuple[jax.Array, object]],
    keys: jax.Array,
    steps: int,
    mode: str = OSC,
) -> dict[str, np.ndarray]:
    """Counts of `steps` control steps from resets `keys` (B, 2), as one `jit(vmap(scan))`.

    `init(rng) -> carry` and `policy(carry, state) -> (action, carry)` drive each environment
    (a scripted demonstrator, a trained policy, a constant action). Returns host arrays, summed
    over the batch unless noted, per unordered geom pair (indexed `lo * ngeom + hi`):
    `touch_substeps` (substeps with an active point), `near_substeps` (a slot within margin),
    `point_substeps` (active points summed over substeps), `max_points` (the most active points
    in one substep), `episodes_touching` (environments with an active point at some substep);
    per condim of `dims`: `group_max_active`, `group_full_substeps`; and `substeps` (B x steps x
    n_substeps), `success` (B,) and `unstable` (B,) per environment.
    """
    ngeom = env.mj_model.ngeom
    sd = slot_dims(env)
    fn = probe(ngeom, sd)
    dims = [d for d in CONDIMS if np.any(sd == d)]

    def start(rng):
        rng_env, rng_pol = jax.random.split(rng)
        state, carry = env.reset(rng_env), init(rng_pol)
        zeros = jnp.zeros(ngeom * ngeom, jnp.int32)
        acc = {
            "touch_substeps": zeros, "near_substeps": zeros, "point_substeps": zeros,
            "max_points": zeros, "group_max_active": jnp.zeros(len(dims), jnp.int32),
            "group_full_substeps": jnp.zeros(len(dims), jnp.int32),
            "success": jnp.zeros((), bool), "unstable": jnp.zeros((), bool),
        }  # fmt: skip
        return state, carry, acc

    def body(inner, _):
        state, carry, acc = inner
        action, carry = policy(carry, state)
        data, cs, ys = env.step_physics(state.data, state.ctrl, action, mode, probe=fn)
        step = state.step + 1
        state = env.make_state(data, cs, state.rng, step, env.status(data, step))
        pts = ys["points"]  # (n_substeps, ngeom**2)
        acc = {
            "touch_substeps": acc["touch_substeps"] + jnp.sum(pts > 0, axis=0),
            "near_substeps": acc["near_substeps"] + jnp.sum(ys["near"], axis=0),
            "point_substeps": acc["point_substeps"] + jnp.sum(pts, axis=0),
            "max_points": jnp.maximum(acc["max_points"], jnp.max(pts, axis=0)),
            "group_max_active": jnp.maximum(
                acc["group_max_active"], jnp.max(ys["group_active"], axis=0)
            ),
            "group_full_substeps": acc["group_full_substeps"] + jnp.sum(ys["group_full"], axis=0),
            "success": acc["success"] | state.info["success"],
            "unstable": acc["unstable"] | state.info["unstable"],
        }
        return (state, carry, acc), None

    def episodes(keys):
        (_, _, acc), _ = batched_scan(body, jax.vmap(start)(keys), length=steps)
        acc["episodes_touching"] = acc["touch_substeps"] > 0
        return acc

    out = jax.device_get(jax.jit(episodes)(keys))
    # Over the batch: maxima stay maxima, per-environment flags stay per environment, the
    # rest are counts and add up.
    maxima, flags = ("max_points", "group_max_active"), ("success", "unstable")
    counts = {k: v if k in flags else v.max(0) if k in maxima else v.sum(0)
              for k, v in out.items()}  # fmt: skip
    counts["dims"] = np.array(dims)
    counts["group_slots"] = np.array([int(np.sum(sd == d)) for d in dims])
    counts["substeps"] = np.array(keys.shape[0] * steps * env.config.n_substeps)
    return counts


def pair_rows(model: mujoco.MjModel, counts: dict[str, np.ndarray]) -> list[dict]:
    """One row per explicit `<pair>` of `model` and per other geom pair that touched: names,
    condim, and the census figures as fractions of substeps / episodes, most frequent first."""
    ngeom, total = model.ngeom, float(counts["substeps"])
    episodes = float(len(counts["success"]))
    keys, dims = {}, {}
    for i in range(model.npair):
        g1, g2 = int(model.pair_geom1[i]), int(model.pair_geom2[i])
        k = min(g1, g2) * ngeom + max(g1, g2)
        keys.setdefault(k, (g1, g2))
        dims[k] = int(model.pair_dim[i])
    for k in np.nonzero(counts["near_substeps"])[0]:
        keys.setdefault(int(k), (int(k) // ngeom, int(k) % ngeom))
    rows = []
    for k, (g1, g2) in keys.items():
        touch = int(counts["touch_substeps"][k])
        rows.append({
            "geom1": mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g1) or str(g1),
            "geom2": mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g2) or str(g2),
            "explicit": k in dims,
            "condim": dims.get(k),
            "touch_frac": touch / total,
            "near_frac": int(counts["near_substeps"][k]) / total,
            "episodes_frac": int(counts["episodes_touching"][k]) / episodes,
            "max_points": int(counts["max_points"][k]),
            "mean_points": int(counts["point_substeps"][k]) / touch if touch else 0.0,
        })  # fmt: skip
    rows.sort(key=lambda r: (-r["near_frac"], -r["touch_frac"], r["geom1"], r["geom2"]))
    return rows


def never_near(rows: list[dict]) -> list[tuple[str, str]]:
    """The explicit pairs that never came within margin: candidates to drop."""
    return [(r["geom1"], r["geom2"]) for r in rows if r["explicit"] and r["near_frac"] == 0.0]


def set_numeric(model: mujoco.MjModel, name: str, value: float) -> None:
    """Set an existing `<numeric>` of a compiled model (such as MJX's `max_contact_points`)."""
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if i < 0:
        raise ValueError(f"model has no numeric '{name}'")
    model.numeric_data[model.numeric_adr[i]] = value
