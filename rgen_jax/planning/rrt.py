"""RRT-connect in joint space, written for `jit`/`vmap`; shortcutting; per-step joint targets.

Trees have a fixed capacity and grow inside one `lax.while_loop` with an iteration budget. Each
iteration samples a configuration, extends the active tree one step towards it, and tries to
join the other tree to the new node by a straight, densely checked edge; otherwise that tree
extends one step towards it; then the trees swap roles. A failed plan is reported
(`success=False`), never hidden. The path is resampled to a fixed number of waypoints,
shortcut by random straight segments that are checked collision-free, and turned into one joint
target per control step at a bounded joint speed (`to_joint_targets`).
"""

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@dataclasses.dataclass(frozen=True)
class RRTConfig:
    """Attributes:
    capacity: nodes per tree.
    max_iters: iteration budget.
    step: extension step (rad, joint-space L2).
    check_res: collision-check spacing along an edge (rad).
    connect_checks: samples of a connecting edge (longer edges are not tried at once).
    waypoints: fixed length of the returned path.
    shortcuts: shortcut attempts.
    """

    capacity: int = 256
    max_iters: int = 400
    step: float = 0.3
    check_res: float = 0.05
    connect_checks: int = 40
    waypoints: int = 32
    shortcuts: int = 100


@struct.dataclass
class Tree:
    """Attributes:
    q: (C, 7) node configurations.
    parent: (C,) int32 parent index (root: itself).
    n: () int32 nodes in use.
    """

    q: jax.Array
    parent: jax.Array
    n: jax.Array


@struct.dataclass
class Plan:
    """Attributes:
    path: (P, 7) waypoints from start to goal (a valid path only where success).
    success: () bool a collision-free path was found within the budget.
    iterations: () int32 RRT iterations used.
    """

    path: jax.Array
    success: jax.Array
    iterations: jax.Array


def edge_points(a: jax.Array, b: jax.Array, n: int) -> jax.Array:
    """(n, 7): the n evenly spaced configurations after a, up to and including b."""
    t = jnp.linspace(0.0, 1.0, n + 1)[1:, None]
    return a[None] + t * (b - a)[None]


def edge_free(free: Callable, a: jax.Array, b: jax.Array, n: int) -> jax.Array:
    """() bool: the n evenly spaced configurations after a, up to and including b, are free.

    `a` itself is not checked: it is a tree node (or the start) already accepted.
    """
    return jnp.all(jax.vmap(free)(edge_points(a, b, n)))


def edges_free(free: Callable, edges: list[tuple[jax.Array, jax.Array, int]]) -> list[jax.Array]:
    """`edge_free` of several edges `(a, b, n)` through one vmapped call of `free`.

    Each call site of `free` is a copy of the collision checker in the compiled program, so a
    loop body that checks its edges in one call compiles one copy instead of one per edge.
    """
    points = jnp.concatenate([edge_points(a, b, n) for a, b, n in edges])
    ok = jax.vmap(free)(points)
    ends = np.cumsum([0] + [n for _, _, n in edges])
    return [jnp.all(ok[i:j]) for i, j in zip(ends[:-1], ends[1:], strict=True)]


def _new_tree(q0, capacity):
    q = jnp.zeros((capacity, q0.shape[0])).at[0].set(q0)
    return Tree(q=q, parent=jnp.zeros((capacity,), jnp.int32), n=jnp.ones((), jnp.int32))


def _nearest(tree: Tree, q: jax.Array) -> jax.Array:
    d = jnp.sum((tree.q - q) ** 2, axis=-1)
    d = jnp.where(jnp.arange(tree.q.shape[0]) < tree.n, d, jnp.inf)
    return jnp.argmin(d)


def _steer(a, b, step):
    d = b - a
    dist = jnp.linalg.norm(d)
    return jnp.where(dist > step, a + d * (step / jnp.maximum(dist, 1e-9)), b)


def _add(tree: Tree, q, parent, ok):
    ok = ok & (tree.n < tree.q.shape[0])
    i = jnp.minimum(tree.n, tree.q.shape[0] - 1)
    return (
        Tree(
            q=jnp.where(ok, tree.q.at[i].set(q), tree.q),
            parent=jnp.where(ok, tree.parent.at[i].set(parent), tree.parent),
            n=tree.n + ok,
        ),
        i,
        ok,
    )


def _trace(tree: Tree, leaf: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(C, 7) configurations from `leaf` to the root (then repeated root), and the count."""

    def body(i, _):
        return tree.parent[i], (tree.q[i], i)

    _, (qs, idx) = jax.lax.scan(body, leaf, None, length=tree.q.shape[0])
    # The walk reaches the root (index 0, its own parent) after n nodes.
    return qs, jnp.argmax(idx == 0) + 1


def _resample(points: jax.Array, n_valid: jax.Array, n_out: int) -> jax.Array:
    """n_out points evenly spaced by arc length along the first n_valid points."""
    valid = jnp.arange(points.shape[0]) < n_valid
    seg = jnp.linalg.norm(points[1:] - points[:-1], axis=-1) * valid[1:]
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    s = jnp.linspace(0.0, cum[-1], n_out)
    i = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, points.shape[0] - 2)
    i = jnp.minimum(i, jnp.maximum(n_valid - 2, 0))
    frac = jnp.where(seg[i] > 0, (s - cum[i]) / jnp.maximum(seg[i], 1e-12), 0.0)
    out = points[i] + jnp.clip(frac, 0.0, 1.0)[:, None] * (points[i + 1] - points[i])
    return jnp.where(n_valid >= 2, out, jnp.broadcast_to(points[0], out.shape))


def line_points(config: RRTConfig) -> int:
    """Configurations checked along the straight start-goal line: 4x the connect resolution."""
    return 4 * config.connect_checks


def plan(
    rng: jax.Array,
    q_start: jax.Array,
    q_goal: jax.Array,
    free: Callable[[jax.Array], jax.Array],
    lower: jax.Array,
    upper: jax.Array,
    config: RRTConfig = RRTConfig(),
    line_ok: jax.Array | None = None,
) -> Plan:
    """A collision-free joint-space path from q_start to q_goal (`free(q) -> bool`).

    `line_ok`: `free` of the straight line's points, `edge_points(q_start, q_goal,
    line_points(config))`, where the caller checked them together with its own configurations
    (each call site of `free` is a copy of the collision checker in the compiled program);
    None: checked here.
    """
    cfg = config
    n_edge = max(1, int(round(cfg.step / cfg.check_res)))
    # The start is not required to be free (a just-lifted object may sit within the margin of
    # the table); every configuration the path adds is.
    # The straight line first, checked at 4x the connect resolution; its last point is q_goal.
    if line_ok is None:
        line_ok = jax.vmap(free)(edge_points(q_start, q_goal, line_points(cfg)))
    ok_ends = line_ok[-1]
    direct = jnp.all(line_ok)
    max_connect = cfg.connect_checks * cfg.check_res

    def cond(c):
        _, _, _, done, it, _, _ = c
        return ~done & (it < cfg.max_iters)

    def body(c):
        a, b, rng, done, it, joint, a_is_start = c
        rng, rng_s = jax.random.split(rng)
        q_rand = jax.random.uniform(rng_s, lower.shape, minval=lower, maxval=upper)
        ia = _nearest(a, q_rand)
        q_new = _steer(a.q[ia], q_rand, cfg.step)
        ib = _nearest(b, q_new)
        q_ext = _steer(b.q[ib], q_new, cfg.step)
        # Extend a towards q_rand; join b to q_new, else extend b towards it: the three edges
        # are checked together (one copy of the collision checker in the loop body).
        edges = [(a.q[ia], q_new, n_edge), (b.q[ib], q_new, cfg.connect_checks)]
        new_ok, join_ok, ext_ok = edges_free(free, [*edges, (b.q[ib], q_ext, n_edge)])
        a, new_i, added = _add(a, q_new, ia, new_ok)
        dist = jnp.linalg.norm(b.q[ib] - q_new)
        joined = added & (dist <= max_connect) & join_ok
        b, _, _ = _add(b, q_ext, ib, added & ~joined & ext_ok)
        joint = jnp.where(joined, jnp.stack([new_i, ib]), joint)
        # Swap roles unless joined (keep the orientation that `joint` refers to).
        swap = ~joined
        a2 = jax.tree.map(lambda x, y: jnp.where(swap, x, y), b, a)
        b2 = jax.tree.map(lambda x, y: jnp.where(swap, x, y), a, b)
        joint = jnp.where(swap, joint[::-1], joint)
        return a2, b2, rng, joined, it + 1, joint, jnp.where(swap, ~a_is_start, a_is_start)

    start, goal = _new_tree(q_start, cfg.capacity), _new_tree(q_goal, cfg.capacity)
    init = (
        start,
        goal,
        rng,
        direct | ~ok_ends,
        jnp.zeros((), jnp.int32),
        jnp.zeros(2, jnp.int32),
        jnp.ones((), bool),
    )
    a, b, rng, joined, iters, joint, a_is_start = jax.lax.while_loop(cond, body, init)
    t_start = jax.tree.map(lambda x, y: jnp.where(a_is_start, x, y), a, b)
    t_goal = jax.tree.map(lambda x, y: jnp.where(a_is_start, x, y), b, a)
    i_start = jnp.where(a_is_start, joint[0], joint[1])
    i_goal = jnp.where(a_is_start, joint[1], joint[0])
    qs_s, n_s = _trace(t_start, i_start)  # leaf -> start root
    qs_g, n_g = _trace(t_goal, i_goal)  # leaf -> goal root
    cap = cfg.capacity
    # Pack start root ... leaf_s, leaf_g ... goal root at the front of one array.
    k = jnp.arange(2 * cap)
    from_start = qs_s[jnp.clip(n_s - 1 - k, 0, cap - 1)]
    from_goal = qs_g[jnp.clip(k - n_s, 0, cap - 1)]
    pts = jnp.where((k < n_s)[:, None], from_start, from_goal)
    n_pts = n_s + n_g
    path_tree = _resample(pts, n_pts, cfg.waypoints)
    line = jnp.linspace(0.0, 1.0, cfg.waypoints)[:, None] * (q_goal - q_start) + q_start
    path = jnp.where(direct, line, path_tree)
    success = ok_ends & (direct | joined)
    path = shortcut(rng, path, free, cfg)
    path = path.at[0].set(q_start).at[-1].set(q_goal)
    return Plan(path=path, success=success, iterations=iters)


def shortcut(rng: jax.Array, path: jax.Array, free: Callable, cfg: RRTConfig) -> jax.Array:
    """Replace random stretches i..j of a fixed-length path by straight, checked segments."""
    p = path.shape[0]

    def body(path, key):
        i, j = jnp.sort(jax.random.randint(key, (2,), 0, p))
        a, b = path[i], path[j]
        length = jnp.linalg.norm(b - a)
        n = cfg.connect_checks
        ok = (j > i + 1) & (length <= n * cfg.check_res) & edge_free(free, a, b, n)
        k = jnp.arange(p)
        t = jnp.clip((k - i) / jnp.maximum(j - i, 1), 0.0, 1.0)[:, None]
        inside = ((k >= i) & (k <= j))[:, None]
        return jnp.where(ok & inside, a + t * (b - a), path), None

    path, _ = jax.lax.scan(body, path, jax.random.split(rng, cfg.shortcuts))
    return path


def to_joint_targets(path: jax.Array, max_step: float, n_steps: int) -> tuple[jax.Array, jax.Array]:
    """(n_steps, 7) per-control-step joint targets along `path` and the steps actually needed.

    The targets advance at most `max_step` rad per step on every joint (arc length measured in
    the infinity norm), then hold the goal for the remaining steps.
    """
    seg = jnp.max(jnp.abs(path[1:] - path[:-1]), axis=-1)
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    needed = jnp.ceil(cum[-1] / max_step).astype(jnp.int32)
    s = jnp.minimum((jnp.arange(n_steps) + 1) * max_step, cum[-1])
    i = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, path.shape[0] - 2)
    frac = jnp.where(seg[i] > 0, (s - cum[i]) / jnp.maximum(seg[i], 1e-12), 1.0)
    return path[i] + jnp.clip(frac, 0.0, 1.0)[:, None] * (path[i + 1] - path[i]), needed
