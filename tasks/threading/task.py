"""MimicGen Threading (reference/tasks.md 2), horizon 400, stages: grasp needle -> thread."""

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from rgen_jax.sim import contacts
from rgen_jax.sim.placement import Placement
from rgen_jax.task import Stage, Task

# (needle x, y, yaw), (tripod x, y, yaw) ranges per variant (tasks.md 2.2).
_PI = math.pi
_RANGES = {
    "D0": (
        ((-0.2, -0.05), (0.15, 0.25), (-2 * _PI / 3, -_PI / 3)),
        ((0.0, 0.0), (-0.15, -0.15), (_PI / 2, _PI / 2)),
    ),
    "D1": (
        ((-0.2, 0.05), (0.15, 0.25), (-7 * _PI / 6, _PI / 6)),
        ((-0.1, 0.15), (-0.2, -0.1), (_PI / 6, 5 * _PI / 6)),
    ),
    "D2": (
        ((-0.2, 0.05), (-0.25, -0.15), (-7 * _PI / 6, _PI / 6)),
        ((-0.1, 0.15), (0.1, 0.2), (-5 * _PI / 6, -_PI / 6)),
    ),
}
# Needle: CompositeObject half-size (0.02, 0.08, 0.02) -> radius |(0.02, 0.08)|, bottom -0.02.
_NEEDLE_RADIUS = math.hypot(0.02, 0.08)
# Tripod: half-size (0.05, 0.05, 0.10) -> radius |(0.05, 0.05)|, bottom -0.10.
_TRIPOD_RADIUS = math.hypot(0.05, 0.05)
RING_HALF_OPENING = 0.012  # ring_size[1]: success radius around the ring centre (m)


class Threading(Task):
    name = "threading"
    instruction = "pick up the needle and thread it through the tripod's ring"
    robomimic_env = "Threading"
    mimicgen_objects = {"needle": "needle_obj", "tripod": "tripod_obj"}
    mimicgen_signals = {"grasp": "grasp_needle"}
    scene = pathlib.Path(__file__).parent / "scene.xml"
    objects = ("needle_obj", "tripod_obj")
    horizon = 400
    finetune_skills = ("thread",)  # the paper's Table 6
    cameras = ("agentview", "robot0_eye_in_hand", "sideview")

    def resolve(self, model: mujoco.MjModel) -> None:
        self.shaft_geom = int(contacts.geom_ids(model, ("needle_obj_needle",))[0])
        self.ring_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ring_center")
        self._needle_geoms = contacts.body_geom_ids(model, "needle_obj")
        self.needle_body = model.body("needle_obj").id
        self.tripod_body = model.body("tripod_obj").id

    def placements(self) -> tuple[Placement, ...]:
        needle, tripod = _RANGES[self.variant]
        return (
            Placement(*needle, z_offset=0.0, bottom_offset=-0.02, horizontal_radius=_NEEDLE_RADIUS),
            Placement(
                *tripod, z_offset=0.001, bottom_offset=-0.10, horizontal_radius=_TRIPOD_RADIUS
            ),
        )

    def shaft_to_ring(self, d: mjx.Data) -> jax.Array:
        """(3,) needle shaft centre minus ring centre, world frame (m)."""
        return d.geom_xpos[self.shaft_geom] - d.site_xpos[self.ring_site]

    def success(self, d: mjx.Data) -> jax.Array:
        """robosuite `_check_success`: shaft centre within 0.012 m of the ring centre (3-D)."""
        return jnp.linalg.norm(self.shaft_to_ring(d)) < RING_HALF_OPENING

    def needle_grasped(self, d: mjx.Data) -> jax.Array:
        return self.grasped(d, self._needle_geoms)

    def stages(self) -> tuple[Stage, ...]:
        return (
            Stage("grasp_needle", "needle_obj", self.needle_grasped, offset=(5, 10), approach=0.08),
            Stage("thread", "tripod_obj", None, approach=0.2),
        )
