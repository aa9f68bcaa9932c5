"""A Panda manipulation environment in MJX, driven the way robosuite drives it.

`Env.reset(rng) -> State` and `Env.step(state, action) -> State` act on one environment; batch
them with `rgen_jax.sim.wrappers`. One control step (20 Hz) runs `n_substeps` physics substeps in
a `lax.scan`; each substep recomputes the controller torques from the current state, as robosuite
does at 500 Hz. A scene is any MJCF that includes tasks/common/panda.xml; a task adds its object
sampler and success check through the `sample_objects` and `success` hooks.
"""

import copy
import dataclasses
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from rgen_jax import geometry
from rgen_jax.sim import controller as ctl
from rgen_jax.sim import kinematics as kin
from rgen_jax.sim import render as render_lib

OSC = "osc"
JOINT = "joint"
MIXED = "mixed"


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Simulation and episode settings; defaults are robosuite's.

    Attributes:
      n_substeps: physics substeps per control step (robosuite: 0.05 s / 0.002 s = 25).
      timestep: physics timestep (s); None keeps the MJCF's (2 ms).
      solver_iterations: constraint-solver iterations; None keeps the MJCF's.
      ls_iterations: solver line-search iterations; None keeps the MJCF's.
      cone: friction cone, "elliptic" or "pyramidal"; None keeps the MJCF's.
      init_noise: std of the Gaussian noise on the initial arm joints (rad), robosuite "default".
      horizon: control steps before an episode is truncated.
      terminate_on_success: end the episode at the first successful step.
      cameras: MJCF cameras rendered into the observation as `<camera>_image`.
      render: image size and drawn geom groups.
      max_qvel: a |qvel| above this (rad/s or m/s), or any NaN, marks the env unstable.
      controller: OSC / gripper / joint-mode gains.
    """

    n_substeps: int = 25
    timestep: float | None = None
    solver_iterations: int | None = None
    ls_iterations: int | None = None
    cone: str | None = None
    init_noise: float = 0.02
    horizon: int = 400
    terminate_on_success: bool = True
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")
    render: render_lib.RenderConfig = render_lib.RenderConfig()
    max_qvel: float = 200.0
    controller: ctl.ControllerConfig = ctl.ControllerConfig()


@struct.dataclass
class State:
    """One environment between control steps.

    Attributes:
      data: MJX physics state; positions and camera poses are current (kinematics refreshed after
        the last substep), contacts are those of the last substep.
      ctrl: controller goals and gripper ramp.
      obs: robomimic observation keys -> arrays (see `Env.observe`).
      reward: () float32, 1 on a successful step, else 0 (sparse, as robosuite).
      done: () bool, the episode ended at this step (success, horizon or instability).
      step: () int32 control steps taken in this episode.
      rng: PRNG key of this environment, for its next reset.
      info: `success` () bool, `truncated` () bool, `unstable` () bool,
        `object_pos` (n_obj, 3) and `object_quat` (n_obj, 4, w-x-y-z) privileged world poses.
    """

    data: mjx.Data
    ctrl: ctl.ControllerState
    obs: dict[str, jax.Array]
    reward: jax.Array
    done: jax.Array
    step: jax.Array
    rng: jax.Array
    info: dict[str, jax.Array]


SampleObjects = Callable[[jax.Array, jax.Array], jax.Array]
Success = Callable[[mjx.Model, mjx.Data], jax.Array]


def _apply_config(model: mujoco.MjModel, cfg: EnvConfig) -> mujoco.MjModel:
    model = copy.deepcopy(model)
    if cfg.timestep is not None:
        model.opt.timestep = cfg.timestep
    if cfg.solver_iterations is not None:
        model.opt.iterations = cfg.solver_iterations
    if cfg.ls_iterations is not None:
        model.opt.ls_iterations = cfg.ls_iterations
    if cfg.cone is not None:
        cones = {
            "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC,
            "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
        }
        if cfg.cone not in cones:
            raise ValueError(f"cone must be 'elliptic' or 'pyramidal', got {cfg.cone!r}")
        model.opt.cone = cones[cfg.cone]
    return model


class Env:
    """Panda + scene, one environment; pure functions over `State`.

    Args:
      model: compiled scene that contains the Panda (tasks/common/panda.xml).
      config: simulation settings.
      objects: names of the bodies whose poses are privileged observations (`info`, `object`).
      sample_objects: `(rng, qpos) -> qpos` that places the objects at reset; default keeps the
        MJCF's initial object poses.
      success: `(mjx_model, data) -> bool` task success; default never succeeds.
      object_extra: `(data) -> (k,) | None` task state appended to the `object` observation
        after the per-object poses (e.g. Coffee's lid hinge angle); None appends nothing.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: EnvConfig | None = None,
        *,
        objects: Sequence[str] = (),
        sample_objects: SampleObjects | None = None,
        success: Success | None = None,
        object_extra: Callable[[mjx.Data], jax.Array] | None = None,
    ):
        self.config = config or EnvConfig()
        cfg = self.config
        if cfg.n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {cfg.n_substeps}")
        self.mj_model = _apply_config(model, cfg)
        m = self.mj_model
        if m.opt.integrator not in (
            mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
            mujoco.mjtIntegrator.mjINT_EULER,
        ):
            raise ValueError("the scene's integrator must be implicitfast or Euler")
        self.mjx_model = mjx.put_model(m, impl="jax")
        self.robot = ctl.RobotIndex.from_model(m)
        self.object_names = tuple(objects)
        body_ids = []
        for name in self.object_names:
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0:
                raise ValueError(f"scene has no body '{name}' (listed in objects)")
            body_ids.append(b)
        self.object_bodies = np.array(body_ids, dtype=np.int32)
        self._sample_objects = sample_objects
        self._success = success
        self._object_extra = object_extra
        self.renderer = render_lib.Renderer(m, cfg.cameras, cfg.render) if cfg.cameras else None
        self._data0 = mjx.make_data(m, impl="jax")
        self._qpos0 = jnp.asarray(m.qpos0, jnp.float32)
        self._init_arm = jnp.asarray(ctl.INIT_QPOS, jnp.float32)
        self._init_fingers = jnp.asarray(ctl.GRIPPER_INIT_QPOS, jnp.float32)
        self._euler = m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
        self._has_sensors = m.nsensor > 0

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return float(self.mj_model.opt.timestep) * self.config.n_substeps

    @property
    def action_size(self) -> int:
        return 7

    # -- Reset ------------------------------------------------------------------------------

    def reset(self, rng: jax.Array) -> State:
        """A new episode: Panda at robosuite's init_qpos plus joint noise, objects sampled."""
        rng, rng_next = jax.random.split(rng)
        data, cs = self.reset_physics(rng)
        return self._make_state(data, cs, rng_next, jnp.zeros((), jnp.int32))

    def reset_physics(self, rng: jax.Array) -> tuple[mjx.Data, ctl.ControllerState]:
        """The physics part of `reset` (no observation, no rendering).

        The reset state has its poses but no contacts (`refresh` without them): the arm starts
        clear above the sampled objects, so every grasp and contact check reads False from it
        either way, and the first substep finds the contacts again. Leaving out the collision
        pass takes about a fifth off the compile of every program that resets a scene (a
        rollout: its start, an auto-reset)."""
        rng_arm, rng_obj = jax.random.split(rng)
        idx = self.robot
        noise = self.config.init_noise * jax.random.normal(rng_arm, (7,))
        qpos = self._qpos0.at[idx.arm_qpos].set(self._init_arm + noise)
        qpos = qpos.at[idx.finger_qpos].set(self._init_fingers)
        if self._sample_objects is not None:
            qpos = self._sample_objects(rng_obj, qpos)
        data = self._data0.replace(qpos=qpos, qvel=jnp.zeros_like(self._data0.qvel))
        data = self.refresh(data, contacts=False)
        return data, ctl.init_controller(idx, data)

    def refresh(self, data: mjx.Data, contacts: bool = True) -> mjx.Data:
        """`data` with the body, site and camera poses and (`contacts`) the contacts of its
        `qpos`: what a state is read for (observations, controller goals, grasp and success
        checks); without `contacts` the contact list stays as in `data`.

        A step recomputes everything else from qpos and qvel, and `mjx.forward` leaves
        `qacc_warmstart` alone, so skipping the dynamics (the constraint solver) changes no
        trajectory and compiles in about half the time of `mjx.forward`. A scene with sensors
        gets `mjx.forward` (its sensor data needs every stage)."""
        m = self.mjx_model
        if self._has_sensors:
            return mjx.forward(m, data)
        data = self._place(data)
        return mjx.collision(m, data) if contacts else data

    def state_at(
        self, qpos: jax.Array, qvel: jax.Array, q_init: jax.Array | None = None,
        step: jax.Array | int = 0,
    ) -> State:  # fmt: skip
        """The state of a stored `qpos`, `qvel` (a dataset's `states`): poses, contacts and the
        observation refreshed, the controller's goal at the current eef pose. `q_init` is the
        arm's nullspace target (robosuite's: the episode's initial joints); None: the current."""
        data = self.refresh(self._data0.replace(qpos=qpos, qvel=qvel))
        cs = ctl.init_controller(self.robot, data)
        if q_init is not None:
            cs = cs.replace(q_init=q_init)
        return self._make_state(data, cs, jax.random.PRNGKey(0), jnp.asarray(step, jnp.int32))

    def posed(self, qpos: jax.Array) -> mjx.Data:
        """Data with body, geom and camera poses of `qpos` (kinematics only; no dynamics).

        For rendering stored states (`obs` images of a dataset, rollout videos).
        """
        return self._place(self._data0.replace(qpos=qpos))

    def _place(self, d: mjx.Data) -> mjx.Data:
        """Body, geom, site and camera poses (and centres of mass) of `d.qpos`."""
        m = self.mjx_model
        return mjx.camlight(m, mjx.com_pos(m, kin.kinematics(m, d)))

    # -- Step -------------------------------------------------------------------------------

    def step(self, state: State, action: jax.Array, mode: str = OSC) -> State:
        """One control step.

        Args:
          state: the current state.
          action: mode "osc": (7,) robosuite OSC_POSE action in [-1, 1]: delta position (x 5 cm),
            delta axis-angle (x 0.5 rad), gripper (> 0 closes, < 0 opens, 0 holds).
            Mode "joint": (8,) absolute arm joint targets (rad) and the gripper command.
            Mode "mixed": (16,) = flag, OSC action (7,), joint action (8,); the flag (> 0.5:
            joint mode) picks per environment, so one compiled step serves environments in
            different modes under vmap (the hybrid policy's connect and skill phases).
          mode: "osc", "joint" or "mixed" (static).
        """
        data, cs = self.step_physics(state.data, state.ctrl, action, mode)
        return self._make_state(data, cs, state.rng, state.step + 1)

    def step_physics(
        self,
        data: mjx.Data,
        cs: ctl.ControllerState,
        action: jax.Array,
        mode: str = OSC,
        probe: Callable[[mjx.Data], object] | None = None,
    ):
        """The physics part of `step`: goal setting, `n_substeps` substeps, kinematics refresh.

        Returns `(data, cs)`; with a `probe`, `(data, cs, ys)` where `ys` stacks `probe(d)` of
        every substep's data along a leading axis (n_substeps, ...): what happened between
        control steps, such as each substep's contacts (`rgen_jax.sim.census`)."""
        m, idx, ccfg = self.mjx_model, self.robot, self.config.controller
        if mode == OSC:
            if action.shape != (7,):
                raise ValueError(f"osc actions are (7,), got {action.shape}")
            cs = ctl.set_osc_goal(ccfg, idx, data, cs, action[:6])
            torques_fn = ctl.osc_torques
            grip_cmd = action[-1]
        elif mode == JOINT:
            if action.shape != (8,):
                raise ValueError(
                    f"joint actions are (8,) (7 joint targets + gripper), got {action.shape}"
                )
            cs = cs.replace(joint_goal=action[:7])
            torques_fn = ctl.joint_torques
            grip_cmd = action[-1]
        elif mode == MIXED:
            if action.shape != (16,):
                raise ValueError(
                    f"mixed actions are (16,) (flag, osc (7,), joint (8,)), got {action.shape}"
                )
            use_joint = action[0] > 0.5
            osc, joint = action[1:8], action[8:16]
            cs = ctl.set_osc_goal(ccfg, idx, data, cs, osc[:6]).replace(joint_goal=joint[:7])

            def torques_fn(ccfg, m, idx, d, c):
                return jnp.where(
                    use_joint,
                    ctl.joint_torques(ccfg, m, idx, d, c),
                    ctl.osc_torques(ccfg, m, idx, d, c),
                )

            grip_cmd = jnp.where(use_joint, joint[-1], osc[-1])
        else:
            raise ValueError(f"mode must be '{OSC}', '{JOINT}' or '{MIXED}', got {mode!r}")

        def substep(carry, _):
            d, c = carry
            d = kin.fwd_position(m, d)
            if self._has_sensors:
                d = mjx.sensor_pos(m, d)
            d = mjx.fwd_velocity(m, d)
            if self._has_sensors:
                d = mjx.sensor_vel(m, d)
            c = ctl.ramp_gripper(ccfg, c, grip_cmd)
            tau = torques_fn(ccfg, m, idx, d, c)
            ctrl = d.ctrl.at[idx.arm_act].set(tau).at[idx.gripper_act].set(ctl.gripper_ctrl(idx, c))
            d = d.replace(ctrl=ctrl)
            d = mjx.fwd_actuation(m, d)
            d = mjx.fwd_acceleration(m, d)
            if d._impl.efc_J.size:
                d = mjx.solve(m, d)
            else:
                d = d.replace(qacc=d.qacc_smooth)
            if self._has_sensors:
                d = mjx.sensor_acc(m, d)
            y = None if probe is None else probe(d)  # this substep's contacts and forces
            d = mjx.euler(m, d) if self._euler else mjx.implicit(m, d)
            return (d, c), y

        (data, cs), ys = jax.lax.scan(substep, (data, cs), None, length=self.config.n_substeps)
        # Refresh positions so observations, cameras and the next goal see the current qpos.
        data = self._place(data)
        return (data, cs) if probe is None else (data, cs, ys)

    # -- Observation ------------------------------------------------------------------------

    def is_unstable(self, data: mjx.Data) -> jax.Array:
        """() bool: NaN/inf in the state or a velocity above `max_qvel`."""
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        return ~finite | (jnp.max(jnp.abs(data.qvel)) > self.config.max_qvel)

    def object_poses(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """Privileged world poses of the listed objects: (n_obj, 3) pos, (n_obj, 4) wxyz quat."""
        b = self.object_bodies
        return data.xpos[b], data.xquat[b]

    def observe(self, data: mjx.Data, render: bool = True) -> dict[str, jax.Array]:
        """robomimic observation keys for one environment.

        Keys: `robot0_eef_pos` (3,) grip_site position; `robot0_eef_quat` (4,) right_hand
        orientation, x-y-z-w; `robot0_gripper_qpos` (2,); `robot0_gripper_qvel` (2,);
        `robot0_joint_pos` (7,); `robot0_joint_vel` (7,); `object` (14 * n_obj,) per object its
        pos, quat (xyzw), and pose in the eef frame (pos, quat xyzw), as robosuite orders them;
        `<camera>_image` (H, W, 3) uint8 for every configured camera when `render`.
        """
        idx = self.robot
        eef_pos = data.site_xpos[idx.eef_site]
        eef_quat = data.xquat[idx.hand_body]
        obs = {
            "robot0_eef_pos": eef_pos,
            "robot0_eef_quat": geometry.wxyz_to_xyzw(eef_quat),
            "robot0_gripper_qpos": data.qpos[idx.finger_qpos],
            "robot0_gripper_qvel": data.qvel[idx.finger_dof],
            "robot0_joint_pos": data.qpos[idx.arm_qpos],
            "robot0_joint_vel": data.qvel[idx.arm_dof],
        }
        if len(self.object_bodies):
            pos, quat = self.object_poses(data)
            rot_eef = geometry.quat_to_mat(eef_quat)
            rel_pos = (pos - eef_pos) @ rot_eef
            rel_quat = jax.vmap(geometry.quat_mul, in_axes=(None, 0))(
                geometry.quat_conj(eef_quat), quat
            )
            per_obj = jnp.concatenate(
                [pos, geometry.wxyz_to_xyzw(quat), rel_pos, geometry.wxyz_to_xyzw(rel_quat)],
                axis=-1,
            )
            obs["object"] = per_obj.reshape(-1)
            extra = None if self._object_extra is None else self._object_extra(data)
            if extra is not None:
                obs["object"] = jnp.concatenate([obs["object"], extra])
        if render and self.renderer is not None:
            for name, image in self.renderer.render(data).items():
                obs[f"{name}_image"] = image.rgb
        return obs

    def status(self, data: mjx.Data, step: jax.Array) -> dict[str, jax.Array]:
        """Episode flags after `step` control steps: success, truncated, unstable, done."""
        success = (
            self._success(self.mjx_model, data).astype(bool)
            if self._success is not None
            else jnp.zeros((), bool)
        )
        unstable = self.is_unstable(data)
        truncated = step >= self.config.horizon
        done = truncated | unstable
        if self.config.terminate_on_success:
            done = done | success
        return {"success": success, "truncated": truncated, "unstable": unstable, "done": done}

    def make_state(
        self,
        data: mjx.Data,
        cs: ctl.ControllerState,
        rng: jax.Array,
        step: jax.Array,
        status: dict[str, jax.Array],
    ) -> State:
        """Assemble a `State`: observation (with images) of `data`, flags from `status`."""
        pos, quat = self.object_poses(data)
        info = {
            "success": status["success"],
            "truncated": status["truncated"],
            "unstable": status["unstable"],
            "object_pos": pos,
            "object_quat": quat,
        }
        return State(
            data=data,
            ctrl=cs,
            obs=self.observe(data),
            reward=status["success"].astype(jnp.float32),
            done=status["done"],
            step=step,
            rng=rng,
            info=info,
        )

    def _make_state(self, data, cs, rng, step) -> State:
        return self.make_state(data, cs, rng, step, self.status(data, step))


def mixed_action(use_joint: jax.Array, osc: jax.Array, joint: jax.Array) -> jax.Array:
    """The (16,) action of mode "mixed": joint targets (8,) where `use_joint`, else OSC (7,)."""
    return jnp.concatenate([jnp.asarray(use_joint, jnp.float32)[None], osc, joint])
