"""robosuite's OSC_POSE controller and PandaGripper, in JAX (reference/tasks.md 1.4-1.5).

One control step (20 Hz) sets a goal from the 7-D action; every physics substep (500 Hz) then
recomputes arm torques from the current state and ramps the gripper target, as robosuite does.
A second mode tracks absolute joint-position targets (for the motion planner) through the same
substep loop. Everything acts on one environment; batch with `jax.vmap`.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from rgen_jax import geometry

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
ARM_ACTUATORS = tuple(f"torq_j{i}" for i in range(1, 8))
GRIPPER_ACTUATORS = ("gripper_finger_j1", "gripper_finger_j2")
EEF_SITE = "grip_site"
HAND_BODY = "right_hand"

# robosuite Panda init_qpos = [0, pi/16, 0, -pi/2 - pi/3, 0, pi - 0.2, pi/4].
INIT_QPOS = (0.0, np.pi / 16, 0.0, -np.pi / 2 - np.pi / 3, 0.0, np.pi - 0.2, np.pi / 4)
GRIPPER_INIT_QPOS = (0.020833, -0.020833)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains and scales; defaults are robosuite's osc_pose.json and PandaGripper.

    Attributes:
      kp: OSC stiffness on all 6 task-space dimensions.
      damping_ratio: OSC damping ratio (kd = 2 sqrt(kp) * ratio).
      max_delta_pos: metres per control step at |action| = 1.
      max_delta_rot: radians (axis-angle) per control step at |action| = 1.
      nullspace_kp: joint stiffness of the nullspace pull to the initial posture.
      gripper_speed: change of the normalised gripper target per physics substep.
      joint_kp: stiffness of the joint-position mode (kd = 2 sqrt(kp), critical).
    """

    kp: float = 150.0
    damping_ratio: float = 1.0
    max_delta_pos: float = 0.05
    max_delta_rot: float = 0.5
    nullspace_kp: float = 10.0
    gripper_speed: float = 0.01
    joint_kp: float = 150.0


@struct.dataclass
class RobotIndex:
    """Integer indices of the Panda in a compiled scene, resolved once from MJCF names.

    Attributes:
      arm_qpos: (7,) qpos addresses of joint1..7.
      arm_dof: (7,) dof addresses of joint1..7.
      finger_qpos: (2,) qpos addresses of the finger slides.
      finger_dof: (2,) dof addresses of the finger slides.
      arm_act: (7,) actuator ids of the arm torque motors.
      gripper_act: (2,) actuator ids of the finger position servos.
      gripper_ctrl_bias: (2,) midpoint of the finger ctrlrange (m).
      gripper_ctrl_weight: (2,) half-width of the finger ctrlrange (m).
      eef_site: id of `grip_site`, the controlled end-effector frame.
      hand_body: id of `right_hand`, whose orientation robomimic reports as eef_quat.
      root_body: id of the arm's kinematic-tree root (for Jacobians).
    """

    arm_qpos: np.ndarray = struct.field(pytree_node=False)
    arm_dof: np.ndarray = struct.field(pytree_node=False)
    finger_qpos: np.ndarray = struct.field(pytree_node=False)
    finger_dof: np.ndarray = struct.field(pytree_node=False)
    arm_act: np.ndarray = struct.field(pytree_node=False)
    gripper_act: np.ndarray = struct.field(pytree_node=False)
    gripper_ctrl_bias: np.ndarray = struct.field(pytree_node=False)
    gripper_ctrl_weight: np.ndarray = struct.field(pytree_node=False)
    eef_site: int = struct.field(pytree_node=False)
    hand_body: int = struct.field(pytree_node=False)
    root_body: int = struct.field(pytree_node=False)

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> "RobotIndex":
        def ids(kind, names):
            out = []
            for name in names:
                i = mujoco.mj_name2id(model, kind, name)
                if i < 0:
                    raise ValueError(
                        f"scene has no {kind.name.removeprefix('mjOBJ_').lower()} "
                        f"'{name}': is the Panda (tasks/common/panda.xml) included?"
                    )
                out.append(i)
            return np.array(out, dtype=np.int32)

        arm_j = ids(mujoco.mjtObj.mjOBJ_JOINT, ARM_JOINTS)
        fin_j = ids(mujoco.mjtObj.mjOBJ_JOINT, FINGER_JOINTS)
        grip_a = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, GRIPPER_ACTUATORS)
        rng = model.actuator_ctrlrange[grip_a]
        site = int(ids(mujoco.mjtObj.mjOBJ_SITE, (EEF_SITE,))[0])
        return cls(
            arm_qpos=model.jnt_qposadr[arm_j].astype(np.int32),
            arm_dof=model.jnt_dofadr[arm_j].astype(np.int32),
            finger_qpos=model.jnt_qposadr[fin_j].astype(np.int32),
            finger_dof=model.jnt_dofadr[fin_j].astype(np.int32),
            arm_act=ids(mujoco.mjtObj.mjOBJ_ACTUATOR, ARM_ACTUATORS),
            gripper_act=grip_a,
            gripper_ctrl_bias=0.5 * (rng[:, 1] + rng[:, 0]),
            gripper_ctrl_weight=0.5 * (rng[:, 1] - rng[:, 0]),
            eef_site=site,
            hand_body=int(ids(mujoco.mjtObj.mjOBJ_BODY, (HAND_BODY,))[0]),
            root_body=int(model.body_rootid[model.site_bodyid[site]]),
        )


@struct.dataclass
class ControllerState:
    """What the controller carries between substeps and control steps.

    Attributes:
      goal_pos: (3,) world position goal of grip_site (m), set once per control step.
      goal_rot: (3, 3) world orientation goal of grip_site.
      joint_goal: (7,) joint-position goal (rad) of the joint mode.
      gripper_target: (2,) robosuite's normalised finger targets in [-1, 1]; -1/+1 map onto the
        ends of each finger's ctrlrange (finger 1 closes towards -1, finger 2 towards +1).
      q_init: (7,) posture the OSC nullspace term pulls towards (the reset configuration).
    """

    goal_pos: jax.Array
    goal_rot: jax.Array
    joint_goal: jax.Array
    gripper_target: jax.Array
    q_init: jax.Array


def init_controller(idx: RobotIndex, d: mjx.Data) -> ControllerState:
    """Controller state at reset: goal at the current eef pose, gripper target 0 (robosuite)."""
    q = d.qpos[idx.arm_qpos]
    return ControllerState(
        goal_pos=d.site_xpos[idx.eef_site],
        goal_rot=d.site_xmat[idx.eef_site].reshape(3, 3),
        joint_goal=q,
        gripper_target=jnp.zeros(2),
        q_init=q,
    )


def eef_jacobian(idx: RobotIndex, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Position and rotation Jacobians (3, 7) of grip_site w.r.t. the arm joints (world frame).

    Requires `d` after kinematics and com_pos. The arm joints are all ancestors of the site.
    """
    cdof = d.cdof[idx.arm_dof]
    offset = d.site_xpos[idx.eef_site] - d.subtree_com[idx.root_body]
    jacp = cdof[:, 3:] + jnp.cross(cdof[:, :3], offset)
    jacr = cdof[:, :3]
    return jacp.T, jacr.T


def _arm_mass_matrix(m: mjx.Model, idx: RobotIndex, d: mjx.Data) -> jax.Array:
    full = mjx.full_m(m, d)
    return full[jnp.ix_(idx.arm_dof, idx.arm_dof)]


def set_osc_goal(
    cfg: ControllerConfig, idx: RobotIndex, d: mjx.Data, cs: ControllerState, arm_action: jax.Array
) -> ControllerState:
    """robosuite `OSC.set_goal` with control_delta: goal = current eef pose + scaled delta.

    A zero rotation delta sets the goal to the current orientation (robosuite 1.5); robosuite
    1.4.1 keeps the previous orientation goal then. The scripted demonstrators are tuned to this
    one (README, deviations from robosuite)."""
    a = jnp.clip(arm_action, -1.0, 1.0)
    dpos = a[:3] * cfg.max_delta_pos
    drot = a[3:6] * cfg.max_delta_rot
    rot = d.site_xmat[idx.eef_site].reshape(3, 3)
    return cs.replace(
        goal_pos=d.site_xpos[idx.eef_site] + dpos,
        goal_rot=geometry.axis_angle_to_mat(drot) @ rot,
    )


def osc_torques(
    cfg: ControllerConfig, m: mjx.Model, idx: RobotIndex, d: mjx.Data, cs: ControllerState
) -> jax.Array:
    """robosuite `OSC.run_controller` (uncoupled position/orientation) -> (7,) joint torques.

    Requires `d` after fwd_position and fwd_velocity (mass matrix, Jacobian terms, qfrc_bias).
    """
    kp = cfg.kp
    kd = 2.0 * jnp.sqrt(kp) * cfg.damping_ratio
    jacp, jacr = eef_jacobian(idx, d)
    jac = jnp.concatenate([jacp, jacr], axis=0)
    qd = d.qvel[idx.arm_dof]
    q = d.qpos[idx.arm_qpos]
    pos = d.site_xpos[idx.eef_site]
    rot = d.site_xmat[idx.eef_site].reshape(3, 3)

    force = kp * (cs.goal_pos - pos) - kd * (jacp @ qd)
    torque = kp * geometry.orientation_error(cs.goal_rot, rot) - kd * (jacr @ qd)

    mass = _arm_mass_matrix(m, idx, d)
    mass_inv = jnp.linalg.inv(mass)
    lam_pos = jnp.linalg.pinv(jacp @ mass_inv @ jacp.T)
    lam_ori = jnp.linalg.pinv(jacr @ mass_inv @ jacr.T)
    lam_full = jnp.linalg.pinv(jac @ mass_inv @ jac.T)
    wrench = jnp.concatenate([lam_pos @ force, lam_ori @ torque])

    # Nullspace pull to the initial posture (robosuite control_utils.nullspace_torques).
    jbar = mass_inv @ jac.T @ lam_full
    nullspace = jnp.eye(7) - jbar @ jac
    kv = 2.0 * jnp.sqrt(cfg.nullspace_kp)
    pose_torques = mass @ (cfg.nullspace_kp * (cs.q_init - q) - kv * qd)

    bias = d.qfrc_bias[idx.arm_dof]
    return jac.T @ wrench + bias + nullspace.T @ pose_torques


def joint_torques(
    cfg: ControllerConfig, m: mjx.Model, idx: RobotIndex, d: mjx.Data, cs: ControllerState
) -> jax.Array:
    """Joint-position mode: critically damped PD through the mass matrix plus bias compensation."""
    kd = 2.0 * jnp.sqrt(cfg.joint_kp)
    q = d.qpos[idx.arm_qpos]
    qd = d.qvel[idx.arm_dof]
    mass = _arm_mass_matrix(m, idx, d)
    acc = cfg.joint_kp * (cs.joint_goal - q) - kd * qd
    return mass @ acc + d.qfrc_bias[idx.arm_dof]


def ramp_gripper(cfg: ControllerConfig, cs: ControllerState, command: jax.Array) -> ControllerState:
    """PandaGripper.format_action: move the targets by -/+speed * sign(command), clip to [-1, 1]."""
    step = jnp.array([-1.0, 1.0]) * cfg.gripper_speed * jnp.sign(command)
    return cs.replace(gripper_target=jnp.clip(cs.gripper_target + step, -1.0, 1.0))


def gripper_ctrl(idx: RobotIndex, cs: ControllerState) -> jax.Array:
    """Normalised finger targets -> finger actuator ctrl (m)."""
    return idx.gripper_ctrl_bias + idx.gripper_ctrl_weight * cs.gripper_target


def target_pose_to_action(
    cfg: ControllerConfig,
    pos: jax.Array,
    rot: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
) -> jax.Array:
    """MimicGen's `target_pose_to_action`: the (6,) normalised OSC arm action towards a target.

    delta_pos / max_delta_pos and axis-angle(R_target R_current^T) / max_delta_rot, clipped to
    [-1, 1]. `pos`, `rot` are the current grip_site pose (world frame).
    """
    dpos = (target_pos - pos) / cfg.max_delta_pos
    drot = geometry.mat_to_axis_angle(target_rot @ rot.T) / cfg.max_delta_rot
    return jnp.clip(jnp.concatenate([dpos, drot]), -1.0, 1.0)
