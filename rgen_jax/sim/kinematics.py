"""Whole-scene forward kinematics in a few array operations, for every MJX program.

`mjx.kinematics` walks the body tree level by level and, within a level, vmaps MuJoCo's per-body
recursion over each group of bodies with the same joint types. For the task scenes (about 20
bodies, 12 levels deep) that is about 8,400 jaxpr equations, a quarter of a control step's
program, and an episode program holds it three times (the reset, `fwd_position` in the substep,
the refresh after the substeps): a large share of what every rollout costs to trace and compile.

`kinematics` computes the same outputs in about 2,400 equations:
  1. every body's local transform, its offset from the parent followed by its joint (a hinge
     turns about its anchor, a slide moves along its axis, a free or ball joint sets the pose
     or the rotation from qpos; a mocap body takes its mocap pose), vectorised per joint type;
  2. the world poses, composed down the tree: per level, one gather of the parents' poses and
     one product for that level's bodies;
  3. the joint anchors and axes from each joint's frame before it moves (MuJoCo's convention),
     then the inertial, geom and site frames.
The values are C MuJoCo's to float32 rounding (tests/test_kinematics.py: the box and Coffee
scenes and a model with every joint type and a mocap body). Unlike `mjx.kinematics`, a mocap
body's children move with it, as in C MuJoCo. A model with a body of more than one joint gets
`mjx.kinematics`. `fwd_position` is `mjx.fwd_position` with this kinematics.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from rgen_jax import geometry

_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)


def supported(m: mjx.Model) -> bool:
    """Whether `kinematics` handles `m` itself: every body has at most one joint."""
    return bool(np.all(np.asarray(m.body_jntnum) <= 1))


def _rotate(quat: jax.Array, vec: jax.Array) -> jax.Array:
    """(..., 3) `vec` rotated by the unit (..., 4) `quat` (the formula of `mjx` math.rotate)."""
    s, u = quat[..., :1], quat[..., 1:]
    dot_uv = jnp.sum(u * vec, axis=-1, keepdims=True)
    dot_uu = jnp.sum(u * u, axis=-1, keepdims=True)
    return 2 * dot_uv * u + (s * s - dot_uu) * vec + 2 * s * jnp.cross(u, vec)


def _quat_to_mat(q: jax.Array) -> jax.Array:
    """(..., 4) -> (..., 3, 3), the formula of `mjx` math.quat_to_mat (exact for unit norms)."""
    w, x, y, z = (q[..., i] for i in range(4))
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    rows = [
        [ww + xx - yy - zz, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), ww - xx + yy - zz, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), ww - xx - yy + zz],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _normalize(q: jax.Array) -> jax.Array:
    norm = jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q / (norm + 1e-6 * (norm == 0.0))


def _local_to_global(pos, quat, local_pos, local_quat):
    """World position and rotation matrix of frames given in their bodies' frames."""
    return pos + _rotate(quat, local_pos), _quat_to_mat(geometry.quat_mul(quat, local_quat))


def _turn(lpos, lquat, b, rot, anchor):
    """Bodies `b`'s local frames turned by `rot` about their joints' `anchor`s: the origin moves
    by anchor - R anchor (in the body frame)."""
    lpos = lpos.at[b].add(_rotate(lquat[b], anchor - _rotate(rot, anchor)))
    return lpos, lquat.at[b].set(geometry.quat_mul(lquat[b], rot))


def kinematics(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.kinematics`: body, joint, geom and site frames from `d.qpos` (and the mocap poses);
    free and ball joint quaternions in qpos normalised."""
    if not supported(m):
        return mjx.kinematics(m, d)
    nbody = m.nbody
    parent = np.asarray(m.body_parentid)
    jnt_type = np.asarray(m.jnt_type)
    qposadr = np.asarray(m.jnt_qposadr)
    jnt_body = np.asarray(m.jnt_bodyid)
    mocapid = np.asarray(m.body_mocapid)
    depth = np.zeros(nbody, int)
    for b in range(1, nbody):
        depth[b] = depth[parent[b]] + 1

    qpos = d.qpos
    # Each body's offset from its parent, then its joint's motion: (nbody, 3) and (nbody, 4).
    lpos, lquat = m.body_pos, m.body_quat
    body_of = {t: jnt_body[jnt_type == t] for t in (_FREE, _BALL, _SLIDE, _HINGE)}
    jnt_of = {t: np.flatnonzero(jnt_type == t) for t in (_FREE, _BALL, _SLIDE, _HINGE)}

    if jnt_of[_HINGE].size:
        j, b = jnt_of[_HINGE], body_of[_HINGE]
        angle = qpos[qposadr[j]] - m.qpos0[qposadr[j]]
        axis, anchor = m.jnt_axis[j], m.jnt_pos[j]
        rot = jnp.concatenate([jnp.cos(angle / 2)[:, None], axis * jnp.sin(angle / 2)[:, None]], -1)
        lpos, lquat = _turn(lpos, lquat, b, rot, anchor)
    if jnt_of[_SLIDE].size:
        j, b = jnt_of[_SLIDE], body_of[_SLIDE]
        dist = qpos[qposadr[j]] - m.qpos0[qposadr[j]]
        lpos = lpos.at[b].add(_rotate(lquat[b], m.jnt_axis[j] * dist[:, None]))
    if jnt_of[_BALL].size:
        j, b = jnt_of[_BALL], body_of[_BALL]
        adr = qposadr[j][:, None] + np.arange(4)
        rot = _normalize(qpos[adr])
        qpos = qpos.at[adr].set(rot)
        lpos, lquat = _turn(lpos, lquat, b, rot, m.jnt_pos[j])
    if jnt_of[_FREE].size:
        # A free joint's body hangs from the world (MuJoCo requires it): qpos is its world pose.
        j, b = jnt_of[_FREE], body_of[_FREE]
        rot = _normalize(qpos[qposadr[j][:, None] + np.arange(3, 7)])
        qpos = qpos.at[qposadr[j][:, None] + np.arange(3, 7)].set(rot)
        lpos = lpos.at[b].set(qpos[qposadr[j][:, None] + np.arange(3)])
        lquat = lquat.at[b].set(rot)
    mocap = np.flatnonzero(mocapid >= 0)
    if mocap.size:
        # Mocap bodies hang from the world too; their children follow them (as in C MuJoCo).
        lpos = lpos.at[mocap].set(d.mocap_pos[mocapid[mocap]])
        lquat = lquat.at[mocap].set(_normalize(d.mocap_quat[mocapid[mocap]]))

    # World poses, one level of the tree at a time (the world body stays at the origin).
    xpos = jnp.zeros((nbody, 3), lpos.dtype)
    xquat = jnp.zeros((nbody, 4), lquat.dtype).at[:, 0].set(1.0)
    for level in range(1, int(depth.max(initial=0)) + 1):
        b = np.flatnonzero(depth == level)
        ppos, pquat = xpos[parent[b]], xquat[parent[b]]
        xpos = xpos.at[b].set(ppos + _rotate(pquat, lpos[b]))
        xquat = xquat.at[b].set(geometry.quat_mul(pquat, lquat[b]))

    # Joint anchors and axes in the frame of the body before its joint moves.
    njnt = jnt_type.shape[0]
    xanchor = jnp.zeros((njnt, 3), xpos.dtype)
    xaxis = jnp.zeros((njnt, 3), xpos.dtype)
    moving = np.flatnonzero(jnt_type != _FREE)
    if moving.size:
        b = jnt_body[moving]
        pre_pos = xpos[parent[b]] + _rotate(xquat[parent[b]], m.body_pos[b])
        pre_quat = geometry.quat_mul(xquat[parent[b]], m.body_quat[b])
        xanchor = xanchor.at[moving].set(pre_pos + _rotate(pre_quat, m.jnt_pos[moving]))
        xaxis = xaxis.at[moving].set(_rotate(pre_quat, m.jnt_axis[moving]))
    if jnt_of[_FREE].size:
        j = jnt_of[_FREE]
        xanchor = xanchor.at[j].set(qpos[qposadr[j][:, None] + np.arange(3)])
        xaxis = xaxis.at[j].set(jnp.array([0.0, 0.0, 1.0], xpos.dtype))

    xmat = _quat_to_mat(xquat)
    xipos, ximat = _local_to_global(xpos, xquat, m.body_ipos, m.body_iquat)
    d = d.replace(qpos=qpos, xanchor=xanchor, xaxis=xaxis, xpos=xpos, xquat=xquat, xmat=xmat)
    d = d.replace(xipos=xipos, ximat=ximat)
    if m.ngeom:
        g = np.asarray(m.geom_bodyid)
        geom_xpos, geom_xmat = _local_to_global(xpos[g], xquat[g], m.geom_pos, m.geom_quat)
        d = d.replace(geom_xpos=geom_xpos, geom_xmat=geom_xmat)
    if m.nsite:
        s = np.asarray(m.site_bodyid)
        site_xpos, site_xmat = _local_to_global(xpos[s], xquat[s], m.site_pos, m.site_quat)
        d = d.replace(site_xpos=site_xpos, site_xmat=site_xmat)
    return d


def fwd_position(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.fwd_position` (the position-dependent stages of a step) with `kinematics`."""
    d = kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.camlight(m, d)
    d = mjx.tendon(m, d)
    d = mjx.crb(m, d)
    d = mjx.tendon_armature(m, d)
    d = mjx.factor_m(m, d)
    d = mjx.collision(m, d)
    d = mjx.make_constraint(m, d)
    return mjx.transmission(m, d)
