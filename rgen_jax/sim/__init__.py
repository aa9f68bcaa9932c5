"""Simulation: the MJX Panda environment, its controller, cameras and batching wrappers."""

from rgen_jax.sim.controller import ControllerConfig, ControllerState, RobotIndex
from rgen_jax.sim.env import Env, EnvConfig, State
from rgen_jax.sim.render import Image, RenderConfig, Renderer, save_png
from rgen_jax.sim.wrappers import AutoResetEnv, VmapEnv

__all__ = [
    "AutoResetEnv",
    "ControllerConfig",
    "ControllerState",
    "Env",
    "EnvConfig",
    "Image",
    "RenderConfig",
    "Renderer",
    "RobotIndex",
    "State",
    "VmapEnv",
    "save_png",
]
