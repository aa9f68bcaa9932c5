"""Rotations and rigid transforms in JAX.

Quaternions are (w, x, y, z) everywhere in the code; robomimic-compatible observations and dataset
keys use (x, y, z, w) and are converted at that boundary with `wxyz_to_xyzw` / `xyzw_to_wxyz`.
All functions act on one element; use `jax.vmap` for batches.
"""

import jax
import jax.numpy as jnp

_EPS = 1e-9


def wxyz_to_xyzw(quat: jax.Array) -> jax.Array:
    """(w, x, y, z) -> (x, y, z, w)."""
    return jnp.concatenate([quat[..., 1:], quat[..., :1]], axis=-1)


def xyzw_to_wxyz(quat: jax.Array) -> jax.Array:
    """(x, y, z, w) -> (w, x, y, z)."""
    return jnp.concatenate([quat[..., 3:], quat[..., :3]], axis=-1)


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(quat: jax.Array) -> jax.Array:
    """Conjugate (the inverse of a unit quaternion)."""
    return quat * jnp.array([1.0, -1.0, -1.0, -1.0])


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """Unit (w, x, y, z) quaternion -> 3x3 rotation matrix."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(mat: jax.Array) -> jax.Array:
    """3x3 rotation matrix -> unit (w, x, y, z) quaternion with w >= 0.

    Branch-free Shepperd: all four candidate solutions are computed and the numerically largest
    pivot is selected, so the result is accurate and differentiable almost everywhere.
    """
    m = mat
    t = jnp.array(
        [
            1 + m[0, 0] + m[1, 1] + m[2, 2],
            1 + m[0, 0] - m[1, 1] - m[2, 2],
            1 - m[0, 0] + m[1, 1] - m[2, 2],
            1 - m[0, 0] - m[1, 1] + m[2, 2],
        ]
    )
    cands = jnp.array(
        [
            [t[0], m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]],
            [m[2, 1] - m[1, 2], t[1], m[1, 0] + m[0, 1], m[0, 2] + m[2, 0]],
            [m[0, 2] - m[2, 0], m[1, 0] + m[0, 1], t[2], m[2, 1] + m[1, 2]],
            [m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[2, 1] + m[1, 2], t[3]],
        ]
    )
    i = jnp.argmax(t)
    q = cands[i] / (2.0 * jnp.sqrt(jnp.maximum(t[i], _EPS)))
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def axis_angle_to_mat(rotvec: jax.Array) -> jax.Array:
    """Rotation vector (axis * angle, radians) -> 3x3 matrix by Rodrigues' formula."""
    angle = jnp.linalg.norm(rotvec)
    safe = jnp.maximum(angle, _EPS)
    k = rotvec / safe
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot = jnp.eye(3) + jnp.sin(angle) * kx + (1 - jnp.cos(angle)) * (kx @ kx)
    return jnp.where(angle < 1e-12, jnp.eye(3), rot)


def mat_to_axis_angle(mat: jax.Array) -> jax.Array:
    """3x3 rotation matrix -> rotation vector (axis * angle), angle in [0, pi]."""
    quat = mat_to_quat(mat)
    vec = quat[1:]
    sin_half = jnp.linalg.norm(vec)
    angle = 2.0 * jnp.arctan2(sin_half, quat[0])
    return jnp.where(sin_half < 1e-12, 2.0 * vec, vec / jnp.maximum(sin_half, _EPS) * angle)


def orientation_error(rot_desired: jax.Array, rot_current: jax.Array) -> jax.Array:
    """robosuite's `orientation_error`: 0.5 * sum_i (r_current_i x r_desired_i) over the columns.

    Equals the rotation vector of R_desired R_current^T for small errors (world frame).
    """
    return 0.5 * jnp.sum(jnp.cross(rot_current.T, rot_desired.T), axis=0)


def rotation_angle(rot_a: jax.Array, rot_b: jax.Array) -> jax.Array:
    """Geodesic angle (radians) between two rotation matrices."""
    cos = (jnp.trace(rot_a.T @ rot_b) - 1.0) / 2.0
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def pose_matrix(pos: jax.Array, rot: jax.Array) -> jax.Array:
    """(4, 4) homogeneous transform from a (3,) position and a (3, 3) rotation."""
    return jnp.eye(4).at[:3, :3].set(rot).at[:3, 3].set(pos)


def noisy_pose(T: jax.Array, sigma: jax.Array, rng: jax.Array) -> jax.Array:
    """The paper's pose noise (App. E.1): position (m) and axis-angle rotation (rad) of the
    (4, 4) pose `T` each plus N(0, sigma^2) per component."""
    n = sigma * jax.random.normal(rng, (6,))
    rot = axis_angle_to_mat(mat_to_axis_angle(T[:3, :3]) + n[3:])
    return pose_matrix(T[:3, 3] + n[:3], rot)


def paper_pose_distance(T_a: jax.Array, T_b: jax.Array) -> jax.Array:
    """ReinforceGen's pose distance (App. D) between two (4, 4) poses (vmap for batches).

    d = |p_a - p_b| + min(acos(q_a . q_b), acos(-q_a . q_b)) / pi; the rotation term is half
    the relative rotation angle over pi, so it lies in [0, 0.5]. This is the metric of the
    replanning threshold (0.05).
    """
    dpos = jnp.linalg.norm(T_a[:3, 3] - T_b[:3, 3])
    q_a, q_b = mat_to_quat(T_a[:3, :3]), mat_to_quat(T_b[:3, :3])
    q_b = q_b * jnp.where(jnp.dot(q_a, q_b) < 0, -1.0, 1.0)
    # acos(|q_a . q_b|) in a form that stays accurate near 0 in float32.
    half = 2.0 * jnp.arctan2(jnp.linalg.norm(q_a - q_b), jnp.linalg.norm(q_a + q_b))
    return dpos + half / jnp.pi


def rot6d_to_mat(x: jax.Array) -> jax.Array:
    """Continuous 6-D rotation (Zhou et al. 2019): (..., 6) two columns -> (..., 3, 3).

    Gram-Schmidt on the two 3-vectors; the third column is their cross product.
    """
    a, b = x[..., :3], x[..., 3:6]
    c0 = a / jnp.maximum(jnp.linalg.norm(a, axis=-1, keepdims=True), 1e-8)
    b = b - jnp.sum(c0 * b, axis=-1, keepdims=True) * c0
    c1 = b / jnp.maximum(jnp.linalg.norm(b, axis=-1, keepdims=True), 1e-8)
    c2 = jnp.cross(c0, c1)
    return jnp.stack([c0, c1, c2], axis=-1)


def mat_to_rot6d(mat: jax.Array) -> jax.Array:
    """(..., 3, 3) -> (..., 6): the first two columns (inverse of `rot6d_to_mat`)."""
    return jnp.concatenate([mat[..., :, 0], mat[..., :, 1]], axis=-1)
