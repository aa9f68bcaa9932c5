"""Batched inverse kinematics of grip_site in JAX: damped least squares with joint limits.

`solve_ik` runs a fixed number of DLS iterations from several starts (the given configuration
plus random restarts inside the joint limits) and returns the best. Per iteration:

    J = [J_pos; J_rot] (6 x 7), e = [p_target - p; log(R_target R^T)]  (world frame),
    dq = J^T (J J^T + lambda^2 I)^-1 e,  clamped to |dq|_inf <= max_step, q clipped to limits.

It works inside `jit` and `vmap` (batch over targets). mink (`mink_ik`) is the reference solver
used in tests and as a host-side fallback.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from rgen_jax import geometry
from rgen_jax.planning import kinematics
from rgen_jax.sim import controller as ctl


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """DLS settings (apis.md: lambda 0.05 with a 0.2 rad step clamp converged on 96-98 %).

    Attributes:
      iterations: DLS iterations per start.
      restarts: random starts besides the given configuration.
      damping: lambda.
      max_step: infinity-norm clamp on each joint update (rad).
      pos_tol: success position tolerance (m).
      rot_tol: success rotation tolerance (rad).
    """

    iterations: int = 60
    restarts: int = 3
    damping: float = 0.05
    max_step: float = 0.2
    pos_tol: float = 1e-3
    rot_tol: float = float(np.deg2rad(1.0))


@struct.dataclass
class IKResult:
    """Attributes:
    q: (7,) arm joint angles (rad).
    pos_err: () grip_site position error (m).
    rot_err: () rotation error (rad).
    success: () bool both errors within tolerance.
    """

    q: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    success: jax.Array


class IK:
    """IK of grip_site for the Panda in a compiled model.

    Args:
      model: the MuJoCo model (any scene containing the robot).
      config: solver settings.
    """

    def __init__(self, model: mujoco.MjModel, config: IKConfig = IKConfig()):
        self.config = config
        self.robot = ctl.RobotIndex.from_model(model)
        # The robot's kinematics alone (the solver's loop need not place the scene's objects).
        self._fk = kinematics.ArmKinematics(model, self.robot.root_body)
        self._qpos0 = jnp.asarray(model.qpos0, jnp.float32)
        self.lower = jnp.asarray(model.jnt_range[model.dof_jntid[self.robot.arm_dof], 0])
        self.upper = jnp.asarray(model.jnt_range[model.dof_jntid[self.robot.arm_dof], 1])

    def fk(self, q: jax.Array, qpos: jax.Array | None = None):
        """grip_site's world position (3,) and rotation (3, 3) and its position and rotation
        Jacobians (3, 7) w.r.t. the arm joints, with the arm at q; other joints from qpos."""
        base = self._qpos0 if qpos is None else qpos
        return self._fk.site_pose_jacobian(
            base.at[self.robot.arm_qpos].set(q), self.robot.eef_site, self.robot.arm_qpos
        )

    def eef_pose(self, q: jax.Array, qpos: jax.Array | None = None):
        pos, rot, _, _ = self.fk(q, qpos)
        return pos, rot

    @staticmethod
    def _error(pos, rot, target_pos, target_rot):
        return target_pos - pos, geometry.mat_to_axis_angle(target_rot @ rot.T)

    def _solve_from(self, q0, target_pos, target_rot, qpos):
        cfg = self.config

        def body(q, _):
            pos, rot, jacp, jacr = self.fk(q, qpos)
            e_pos, e_rot = self._error(pos, rot, target_pos, target_rot)
            J = jnp.concatenate([jacp, jacr])
            e = jnp.concatenate([e_pos, e_rot])
            dq = J.T @ jnp.linalg.solve(J @ J.T + cfg.damping**2 * jnp.eye(6), e)
            dq = dq * jnp.minimum(1.0, cfg.max_step / jnp.maximum(jnp.max(jnp.abs(dq)), 1e-9))
            return jnp.clip(q + dq, self.lower, self.upper), None

        q, _ = jax.lax.scan(body, q0, None, length=cfg.iterations)
        e_pos, e_rot = self._error(*self.eef_pose(q, qpos), target_pos, target_rot)
        return q, jnp.linalg.norm(e_pos), jnp.linalg.norm(e_rot)

    def solve(
        self,
        rng: jax.Array,
        target_pos: jax.Array,
        target_rot: jax.Array,
        q_init: jax.Array,
        qpos: jax.Array | None = None,
        restarts: int | None = None,
    ) -> IKResult:
        """Arm configuration putting grip_site at (target_pos (3,), target_rot (3, 3)).

        Starts from q_init and `restarts` (default: the config's) uniform random configurations;
        returns the successful start nearest q_init in joint space, else the one with the
        smallest error. `qpos` (full, optional) places the other bodies (irrelevant to the arm's
        kinematics).
        """
        (res,) = self.solve_many(rng[None], target_pos[None], target_rot[None], q_init, qpos,
                                 restarts=(restarts,))  # fmt: skip
        return res

    def solve_many(
        self,
        rngs: jax.Array,
        target_pos: jax.Array,
        target_rot: jax.Array,
        q_init: jax.Array,
        qpos: jax.Array | None = None,
        restarts: tuple[int | None, ...] | None = None,
    ) -> tuple[IKResult, ...]:
        """`solve` of G targets (`rngs` (G, 2), `target_pos` (G, 3), `target_rot` (G, 3, 3)) from
        the same q_init, `restarts[g]` random starts for target g, as one vmapped solver: each
        call site of the solver is a copy in the compiled program. Results equal G `solve`
        calls with the same keys."""
        cfg = self.config
        counts = [cfg.restarts if r is None else r for r in (restarts or (None,) * len(rngs))]
        if len(counts) != len(rngs):
            raise ValueError(f"{len(rngs)} targets but {len(counts)} restart counts")
        rand = [
            jax.random.uniform(rng, (n, 7), minval=self.lower, maxval=self.upper)
            for rng, n in zip(rngs, counts, strict=True)
        ]
        starts = jnp.concatenate([jnp.concatenate([q_init[None], r]) for r in rand])
        group = np.repeat(np.arange(len(counts)), np.add(counts, 1))
        q, pe, re = jax.vmap(lambda s, p, r: self._solve_from(s, p, r, qpos))(
            starts, target_pos[group], target_rot[group]
        )
        ok = (pe < cfg.pos_tol) & (re < cfg.rot_tol)
        score = jnp.where(ok, jnp.linalg.norm(q - q_init, axis=-1), 1e3 + pe + 0.1 * re)
        out, lo = [], 0
        for n in counts:
            best = lo + jnp.argmin(score[lo : lo + n + 1])
            out.append(IKResult(q=q[best], pos_err=pe[best], rot_err=re[best], success=ok[best]))
            lo += n + 1
        return tuple(out)


def mink_ik(
    model: mujoco.MjModel,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    q_init: np.ndarray,
    iterations: int = 200,
    site: str = "grip_site",
) -> tuple[np.ndarray, bool]:
    """Reference IK with mink (host-side, one target): (7,) arm q and whether it converged."""
    import mink  # noqa: PLC0415 (host-side reference; not needed on the jitted path)

    robot = ctl.RobotIndex.from_model(model)
    cfg = mink.Configuration(model)
    q = np.array(model.qpos0)
    q[robot.arm_qpos] = q_init
    cfg.update(q)
    task = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=1.0)
    task.set_target(
        mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(target_rot), target_pos)
    )
    limits = [mink.ConfigurationLimit(model)]
    ok = False
    for _ in range(iterations):
        v = mink.solve_ik(cfg, [task], dt=1.0, solver="daqp", damping=1e-2, limits=limits)
        cfg.integrate_inplace(v, 1.0)
        e = task.compute_error(cfg)
        if np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3:
            ok = True
            break
    return np.array(cfg.q[robot.arm_qpos]), ok
