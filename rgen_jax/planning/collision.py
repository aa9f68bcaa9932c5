"""Batched collision checking of the Panda (as spheres) against the scene's collision geoms.

The arm's capsules are covered by spheres along their axes and the hand and finger boxes by rows
of spheres (built once from the model); obstacles are every non-robot geom that takes part in a
contact pair (the table, the objects), as boxes, spheres or capsules. A configuration is free when
every sphere keeps `margin` from every obstacle (analytic signed distances). A grasped object is
carried rigidly: passing its body as `attached` moves its geoms from the obstacles to the robot,
as their covering spheres, fixed in the hand frame. Everything is pure JAX: `distance` works
inside `jit`/`vmap`. The obstacles of a query (`scene`) are computed once; each checked
configuration then costs one forward-kinematics pass of the robot's bodies alone
(`planning.kinematics`, `free_in`).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from rgen_jax.planning import kinematics
from rgen_jax.sim import controller as ctl
from rgen_jax.sim import kinematics as scene_kinematics

_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)


def _robot_bodies(model: mujoco.MjModel, root: int) -> set[int]:
    out, frontier = {root}, [root]
    while frontier:
        b = frontier.pop()
        kids = [i for i in range(model.nbody) if model.body_parentid[i] == b and i != b]
        out.update(kids)
        frontier.extend(kids)
    return out


def _geom_spheres(model: mujoco.MjModel, g: int) -> list[tuple[np.ndarray, float]]:
    """Spheres (centre in the geom's body frame, radius) whose union covers one geom."""
    pos, quat, size = model.geom_pos[g], model.geom_quat[g], model.geom_size[g]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    t = int(model.geom_type[g])
    if t == _CAPSULE:
        r, h = size[0], size[1]
        n = max(2, int(np.ceil(2 * h / r)) + 1)
        # Grown so that the spheres' union covers the capsule between neighbours too.
        r_cover = float(np.hypot(r, h / (n - 1)))
        return [(pos + rot @ np.array([0, 0, z]), r_cover) for z in np.linspace(-h, h, n)]
    if t == _SPHERE:
        return [(pos, size[0])]
    if t == _BOX:
        axis = int(np.argmax(size))
        others = np.delete(size, axis)
        r = float(np.linalg.norm(others))  # covers the box's cross-section
        n = max(2, int(np.ceil(2 * size[axis] / r)) + 1)
        r = float(np.hypot(r, size[axis] / (n - 1)))
        out = []
        for s in np.linspace(-size[axis], size[axis], n):
            c = np.zeros(3)
            c[axis] = s
            out.append((pos + rot @ c, r))
        return out
    raise ValueError(f"geom {model.geom(g).name!r}: robot geoms must be capsules, spheres or boxes")


@struct.dataclass
class Spheres:
    """Attributes:
    body: (N,) int32 body each sphere moves with.
    center: (N, 3) centre in that body's frame (m).
    radius: (N,) radius (m).
    """

    body: jax.Array
    center: jax.Array
    radius: jax.Array


@struct.dataclass
class Scene:
    """One planning query's obstacles, fixed while the arm moves (`CollisionChecker.scene`).

    Attributes:
      qpos: full qpos (objects, fingers); the arm joints are replaced per checked configuration.
      pos, rot: (M, 3), (M, 3, 3) world poses of the obstacle geoms.
      carried: (S, 3) covering-sphere centres of the attached body's geoms in the hand frame.
      carried_radius: (S,) their radii; < 0 for padding and where nothing is attached.
      is_attached: (M,) the geom belongs to the attached body (not an obstacle).
    """

    qpos: jax.Array
    pos: jax.Array
    rot: jax.Array
    carried: jax.Array
    carried_radius: jax.Array
    is_attached: jax.Array


class CollisionChecker:
    """Signed distances between the robot's spheres and the scene's obstacles.

    Args:
      model: a scene containing the Panda.
      margin: clearance (m) a free configuration keeps.
      carried_bodies: the bodies a query may attach (`scene`'s `attached`); default: every body
        with a free joint that has obstacle geoms. The covering spheres of one of them ride
        with the hand, padded to the largest of them alone, so a check costs the robot's
        spheres plus one object's, not every obstacle's. A body outside them that a query
        attaches is left out of the obstacles and carried by nothing: the caller names each
        body it may attach.
    """

    def __init__(self, model: mujoco.MjModel, margin: float = 0.005,
                 carried_bodies: tuple[int, ...] | None = None):  # fmt: skip
        self.margin = margin
        self.robot = ctl.RobotIndex.from_model(model)
        self.mjx_model = mjx.put_model(model)
        self._data0 = mjx.make_data(model)
        robot_bodies = _robot_bodies(model, model.body("link0").id)
        self.hand_body = model.body("right_hand").id
        body, center, radius = [], [], []
        for g in range(model.ngeom):
            b = int(model.geom_bodyid[g])
            if b not in robot_bodies or b == model.body("link0").id:
                continue  # the base link cannot move
            if model.geom_group[g] >= 3 or int(model.geom_type[g]) not in (_BOX, _CAPSULE, _SPHERE):
                continue
            for c, r in _geom_spheres(model, g):
                body.append(b)
                center.append(c)
                radius.append(r)
        self.spheres = Spheres(
            body=jnp.asarray(body, jnp.int32),
            center=jnp.asarray(np.array(center), jnp.float32),
            radius=jnp.asarray(radius, jnp.float32),
        )
        # Each checked configuration places the robot's bodies alone (not the whole scene).
        self._fk = kinematics.ArmKinematics(model, self.robot.root_body)
        self._hand_row = self._fk.index[self.hand_body]
        # The spheres as runs of one body each (in order): a run's centres are placed by its
        # body's pose broadcast, where a gather of one pose per sphere ran the RRT's checks 25 %
        # slower on a CPU.
        runs, start = [], 0
        for i in range(1, len(body) + 1):
            if i == len(body) or body[i] != body[start]:
                runs.append((self._fk.index[body[start]], np.asarray(center[start:i], np.float32)))
                start = i
        self._runs = runs
        paired = set(model.pair_geom1.tolist()) | set(model.pair_geom2.tolist())
        obstacles = [
            g
            for g in sorted(paired)
            if int(model.geom_bodyid[g]) not in robot_bodies
            and int(model.geom_type[g]) in (_BOX, _CAPSULE, _SPHERE)
        ]
        self.obstacles = np.asarray(obstacles, np.int32)
        self.obstacle_body = jnp.asarray(model.geom_bodyid[self.obstacles], jnp.int32)
        self._type = jnp.asarray(model.geom_type[self.obstacles], jnp.int32)
        self._size = jnp.asarray(model.geom_size[self.obstacles], jnp.float32)
        # Each body that may be carried as the covering spheres of its obstacle geoms, in the
        # body's frame, padded to the largest such body (radius < 0: padding).
        bodies = [int(b) for b in model.geom_bodyid[self.obstacles]]
        if carried_bodies is None:
            free = {int(model.jnt_bodyid[j]) for j in range(model.njnt)
                    if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}  # fmt: skip
            carried_bodies = tuple(sorted(free & set(bodies)))
        per = [[sph for g, b in zip(self.obstacles, bodies, strict=True) if b == body
                for sph in _geom_spheres(model, int(g))] for body in carried_bodies]  # fmt: skip
        n_max = max([len(p) for p in per] + [1])
        att_c = np.zeros((len(per), n_max, 3))
        att_r = np.full((len(per), n_max), -1e3)
        for i, spheres in enumerate(per):
            for j, (c, r) in enumerate(spheres):
                att_c[i, j], att_r[i, j] = c, r
        self.carried_bodies = jnp.asarray(carried_bodies, jnp.int32).reshape(-1)
        self._att_center = jnp.asarray(att_c, jnp.float32)
        self._att_radius = jnp.asarray(att_r, jnp.float32)

    def kinematics(self, q: jax.Array, qpos: jax.Array) -> mjx.Data:
        d = self._data0.replace(qpos=qpos.at[self.robot.arm_qpos].set(q))
        return scene_kinematics.kinematics(self.mjx_model, d)

    def scene(self, qpos: jax.Array, attached: jax.Array | int = -1) -> Scene:
        """The obstacles of `qpos` and the carried object, computed once per planning query.

        Args:
          qpos: full qpos placing the objects (and the fingers).
          attached: body id of a grasped object carried with the hand (-1: none). Its geoms
            are not obstacles; their covering spheres, fixed in the hand frame as they are in
            `qpos`, join the robot.
        """
        d0 = self.kinematics(qpos[self.robot.arm_qpos], qpos)
        match = self.carried_bodies == attached
        if self._att_center.shape[0]:
            i = jnp.argmax(match)
            b = jnp.maximum(jnp.asarray(attached), 0)
            world0 = d0.xpos[b] + self._att_center[i] @ d0.xmat[b].reshape(3, 3).T
            radius = jnp.where(jnp.any(match), self._att_radius[i], -1e3)
        else:
            world0, radius = jnp.zeros((1, 3)), jnp.full((1,), -1e3)
        h_rot0 = d0.xmat[self.hand_body].reshape(3, 3)
        return Scene(
            qpos=qpos,
            pos=d0.geom_xpos[self.obstacles],
            rot=d0.geom_xmat[self.obstacles].reshape(-1, 3, 3),
            carried=(world0 - d0.xpos[self.hand_body]) @ h_rot0,
            carried_radius=radius,
            is_attached=self.obstacle_body == attached,
        )

    def distance_in(self, scene: Scene, q: jax.Array) -> jax.Array:
        """() smallest signed distance (m) between the robot at arm joints `q` (7,) and any
        obstacle of `scene` (`CollisionChecker.scene`)."""
        pos, rot, _ = self._fk.body_poses(scene.qpos.at[self.robot.arm_qpos].set(q))
        s = self.spheres
        centers = jnp.concatenate(
            [pos[k][None] + jnp.sum(rot[k][None] * c[:, None, :], axis=-1) for k, c in self._runs]
        )
        # The attached object's covering spheres ride with the hand.
        h = self._hand_row
        carried = pos[h] + jnp.sum(rot[h] * scene.carried[..., None, :], axis=-1)
        centers = jnp.concatenate([centers, carried.reshape(-1, 3)])
        radius = jnp.concatenate([s.radius, scene.carried_radius.reshape(-1)])
        # (N spheres, M obstacles) signed distances.
        local = jnp.einsum("mji,nmj->nmi", scene.rot, centers[:, None] - scene.pos[None])
        size = self._size[None]
        q_box = jnp.abs(local) - size
        box = jnp.linalg.norm(jnp.maximum(q_box, 0.0), axis=-1) + jnp.minimum(
            jnp.max(q_box, axis=-1), 0.0
        )
        sph = jnp.linalg.norm(local, axis=-1) - size[..., 0]
        seg = local.at[..., 2].set(jnp.clip(local[..., 2], -size[..., 1], size[..., 1]))
        cap = jnp.linalg.norm(local - seg.at[..., :2].set(0.0), axis=-1) - size[..., 0]
        t = self._type[None]
        dist = jnp.where(t == _BOX, box, jnp.where(t == _SPHERE, sph, cap)) - radius[:, None]
        valid = (radius[:, None] > 0) & ~scene.is_attached[None]
        return jnp.min(jnp.where(valid, dist, jnp.inf))

    def free_in(self, scene: Scene, q: jax.Array) -> jax.Array:
        """() bool: arm joints `q` keep `margin` from every obstacle of `scene`."""
        return self.distance_in(scene, q) > self.margin

    def distance(self, q: jax.Array, qpos: jax.Array, attached: jax.Array | int = -1) -> jax.Array:
        """() smallest signed distance (m) between the robot and any obstacle (see `scene`).

        Args:
          q: (7,) arm joints.
          qpos: full qpos placing the objects.
          attached: body id of a grasped object carried with the hand (-1: none).
        """
        return self.distance_in(self.scene(qpos, attached), q)

    def free(self, q: jax.Array, qpos: jax.Array, attached: jax.Array | int = -1) -> jax.Array:
        """() bool: the configuration keeps `margin` from every obstacle."""
        return self.free_in(self.scene(qpos, attached), q)
