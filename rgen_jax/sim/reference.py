"""C MuJoCo at robosuite's settings, driven by this package's controller: the reference that the
MJX environment is checked against.

robosuite runs C MuJoCo with Euler, Newton at 100 iterations (50 line-search), its air
(density 1.2, viscosity 2e-5) and, before every 2 ms substep, `sim.forward()` and the OSC.
`ReferenceSim` does the same with C `mj_step`, computing the torques with the very functions the
MJX environment uses (`controller.osc_torques` on the C state moved into MJX), so a difference
between the two paths is a difference of the physics settings or of MJX, not of the controller.
Slow (a device transfer per substep): for tests and checks of a few hundred control steps.
"""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from rgen_jax.sim import controller as ctl

ROBOSUITE_OPTIONS = {
    "integrator": mujoco.mjtIntegrator.mjINT_EULER,
    "iterations": 100,
    "ls_iterations": 50,
    "density": 1.2,
    "viscosity": 2e-5,
    "impratio": 20.0,
    "cone": mujoco.mjtCone.mjCONE_ELLIPTIC,
}


def robosuite_model(model: mujoco.MjModel, **options) -> mujoco.MjModel:
    """A copy of `model` with robosuite's global physics options (and `options` on top)."""
    m = copy.deepcopy(model)
    for key, value in {**ROBOSUITE_OPTIONS, **options}.items():
        setattr(m.opt, key, value)
    m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    return m


class ReferenceSim:
    """One C MuJoCo environment stepped as robosuite steps it (OSC_POSE, 25 x 2 ms substeps).

    Args:
      model: the scene, with the options to simulate (see `robosuite_model`).
      config: controller gains (the MJX environment's `EnvConfig.controller`).
      n_substeps: substeps per control step.
    """

    def __init__(self, model: mujoco.MjModel, config=None, n_substeps: int = 25):
        self.model = model
        self.data = mujoco.MjData(model)
        self.config = config or ctl.ControllerConfig()
        self.n_substeps = n_substeps
        self.idx = ctl.RobotIndex.from_model(model)
        # The controller reads kinematics, the mass matrix and bias forces only: it gets them from
        # a copy without constraints, so a C state with more contacts than MJX's fixed contact
        # slots still converts.
        self._kin_model = copy.deepcopy(model)
        self._kin_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        self._kin_data = mujoco.MjData(self._kin_model)
        self._mx = mjx.put_model(self._kin_model, impl="jax")
        cfg, idx, mx = self.config, self.idx, self._mx

        def torques(d, cs):
            return ctl.osc_torques(cfg, mx, idx, d, cs), ctl.gripper_ctrl(idx, cs)

        self._torques = jax.jit(torques)
        self._goal = jax.jit(lambda d, cs, a: ctl.set_osc_goal(cfg, idx, d, cs, a))
        self._ramp = jax.jit(lambda cs, g: ctl.ramp_gripper(cfg, cs, g))
        self._template = None
        self.cs = None

    def _mjx_data(self) -> mjx.Data:
        """The current state as the controller reads it, from a constraint-free forward pass."""
        kd, km = self._kin_data, self._kin_model
        kd.qpos[:], kd.qvel[:] = self.data.qpos, self.data.qvel
        mujoco.mj_forward(km, kd)
        if self._template is None or mjx.is_sparse(self._mx):
            self._template = mjx.put_data(km, kd, impl="jax")
            return self._template
        # A whole `put_data` per substep is most of a reference step's time: the fields the
        # controller reads (`rgen_jax.sim.controller`) go into the first conversion instead.
        mass = np.zeros((km.nv, km.nv))
        mujoco.mju_sym2dense(mass, kd.M, km.M_rownnz, km.M_rowadr, km.M_colind)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        d = self._template.replace(
            qpos=f32(kd.qpos), qvel=f32(kd.qvel), site_xpos=f32(kd.site_xpos),
            site_xmat=f32(kd.site_xmat).reshape(-1, 3, 3), qfrc_bias=f32(kd.qfrc_bias),
            cdof=f32(kd.cdof), subtree_com=f32(kd.subtree_com),
        )  # fmt: skip
        return d.tree_replace({"_impl.M": f32(mass)})

    def reset(self, qpos: np.ndarray) -> None:
        """Start at `qpos` at rest; the controller's goals at the current pose."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)
        self.cs = ctl.init_controller(self.idx, self._mjx_data())

    def step(self, action: np.ndarray) -> None:
        """One control step of a (7,) OSC_POSE action."""
        action = jnp.asarray(action, jnp.float32)
        self.cs = self._goal(self._mjx_data(), self.cs, action[:6])
        idx = self.idx
        for _ in range(self.n_substeps):
            mujoco.mj_forward(self.model, self.data)
            self.cs = self._ramp(self.cs, action[6])
            tau, grip = jax.device_get(self._torques(self._mjx_data(), self.cs))
            self.data.ctrl[np.asarray(idx.arm_act)] = tau
            self.data.ctrl[np.asarray(idx.gripper_act)] = grip
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def eef(self) -> tuple[np.ndarray, np.ndarray]:
        """grip_site position (3,) and rotation (3, 3)."""
        s = int(self.idx.eef_site)
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()
