"""Forward kinematics of the robot's bodies alone, for the planner's inner loops.

The scene's kinematics (`rgen_jax.sim.kinematics`) places every body, geom and site: the objects'
free joints, a coffee machine's hinges, a drawer. The planner's inner loops need only the robot:
the collision checker puts its covering spheres on the robot's bodies, and the IK needs grip_site
and its Jacobian, at every checked configuration (tens per RRT iteration) and every solver
iteration. `ArmKinematics` repeats MuJoCo's forward kinematics (`mj_kinematics`: body offset,
then each joint of the body, hinge about its anchor or slide along its axis, relative to `qpos0`)
for the robot's subtree of a fixed base, unrolled over its dozen bodies: a far smaller program
than the whole scene's kinematics, to compile and to run. `tests/test_planning_kinematics.py`
checks it against C MuJoCo.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)


def _quat_mat(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, np.float64))
    return out.reshape(3, 3)


def _axis_angle(axis: np.ndarray, angle: jax.Array) -> jax.Array:
    """(3, 3) rotation by `angle` about the unit `axis` (Rodrigues)."""
    k = np.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]], np.float32
    )
    return np.eye(3, dtype=np.float32) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


class ArmKinematics:
    """World poses of the bodies of `root`'s subtree from qpos (MuJoCo's forward kinematics).

    Args:
      model: the scene.
      root: body id of the subtree's root (the Panda's link0). Nothing between it and the world
        may move: its parent's world pose is taken from `model` once.

    Attributes:
      bodies: (n,) body ids of the subtree in MuJoCo's order (a parent before its children).
      index: {body id: row} of `bodies`.
    """

    def __init__(self, model: mujoco.MjModel, root: int):
        b = root
        while b != 0:
            if model.body_jntnum[b] or model.body_mocapid[b] >= 0:
                raise ValueError(
                    f"body '{model.body(b).name}' between '{model.body(root).name}' and the "
                    "world moves: the subtree has no fixed base"
                )
            b = int(model.body_parentid[b])
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        parent = int(model.body_parentid[root])
        self._base_pos = np.asarray(data.xpos[parent], np.float32)
        self._base_rot = np.asarray(data.xmat[parent].reshape(3, 3), np.float32)
        inside = {root}
        for i in range(root + 1, model.nbody):  # bodies are numbered parents first
            if int(model.body_parentid[i]) in inside:
                inside.add(i)
        self.bodies = np.asarray(sorted(inside), np.int32)
        self.index = {int(b): k for k, b in enumerate(self.bodies)}
        self._parent = [self.index.get(int(model.body_parentid[b]), -1) for b in self.bodies]
        self._offset = [
            (
                np.asarray(model.body_pos[b], np.float32),
                _quat_mat(model.body_quat[b]).astype(np.float32),
            )
            for b in self.bodies
        ]
        self._joints = []
        for b in self.bodies:
            joints = []
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                kind = int(model.jnt_type[j])
                if kind not in (_HINGE, _SLIDE):
                    raise ValueError(f"joint '{model.joint(j).name}': only hinge and slide joints")
                adr = int(model.jnt_qposadr[j])
                axis = np.asarray(model.jnt_axis[j], np.float32)
                anchor = np.asarray(model.jnt_pos[j], np.float32)
                joints.append((kind, adr, float(model.qpos0[adr]), axis, anchor))
            self._joints.append(joints)
        self._model = model

    def body_poses(self, qpos: jax.Array) -> tuple[jax.Array, jax.Array, dict]:
        """Positions (n, 3) and rotations (n, 3, 3) of `bodies` at the full `qpos`, and per
        joint qpos address its world axis and anchor (the Jacobian's columns).

        Each joint's axis and anchor are taken before its own motion, as MuJoCo's `xaxis` and
        `xanchor` (the motion leaves both unchanged).
        """
        pos, rot, axes = [], [], {}
        for k, parent in enumerate(self._parent):
            p_pos, p_rot = (
                (self._base_pos, self._base_rot) if parent < 0 else (pos[parent], rot[parent])
            )
            offset, offset_rot = self._offset[k]
            p = p_pos + p_rot @ offset
            r = p_rot @ offset_rot
            for kind, adr, q0, axis, anchor_local in self._joints[k]:
                world_axis = r @ axis
                anchor = p + r @ anchor_local
                axes[adr] = (world_axis, anchor)
                if kind == _HINGE:
                    r = r @ _axis_angle(axis, qpos[adr] - q0)
                    p = anchor - r @ anchor_local
                else:
                    p = p + world_axis * (qpos[adr] - q0)
            pos.append(p)
            rot.append(r)
        return jnp.stack(pos), jnp.stack(rot), axes

    def site(self, site: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(row of the site's body in `bodies`, the site's offset and rotation in that body)."""
        b = int(self._model.site_bodyid[site])
        if b not in self.index:
            raise ValueError(f"site '{self._model.site(site).name}' is not on the subtree")
        return (
            self.index[b],
            np.asarray(self._model.site_pos[site], np.float32),
            _quat_mat(self._model.site_quat[site]).astype(np.float32),
        )

    def site_pose_jacobian(
        self, qpos: jax.Array, site: int, qpos_adr: np.ndarray
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """The site's world position (3,) and rotation (3, 3), and its position and rotation
        Jacobians (3, n) w.r.t. the hinge joints at `qpos_adr` (n,) (all on the site's chain)."""
        row, s_pos, s_rot = self.site(site)
        m, hinges, b = self._model, set(), int(self._model.site_bodyid[site])
        while b != 0:
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                if int(m.jnt_type[j]) == _HINGE:
                    hinges.add(int(m.jnt_qposadr[j]))
            b = int(m.body_parentid[b])
        off = [int(a) for a in qpos_adr if int(a) not in hinges]
        if off:
            raise ValueError(
                f"qpos addresses {off} are no hinge joints between the site and the world"
            )
        pos, rot, axes = self.body_poses(qpos)
        p = pos[row] + rot[row] @ s_pos
        r = rot[row] @ s_rot
        axis = jnp.stack([axes[int(a)][0] for a in qpos_adr])
        anchor = jnp.stack([axes[int(a)][1] for a in qpos_adr])
        jacp = jnp.cross(axis, p[None] - anchor)
        return p, r, jacp.T, axis.T
