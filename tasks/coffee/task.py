"""MimicGen Coffee (reference/tasks.md 3), horizon 400, stages: grasp pod -> insert and close."""

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from rgen_jax.sim import contacts
from rgen_jax.sim.placement import Placement
from rgen_jax.sim.scene import ContactDeviation
from rgen_jax.task import Stage, Task

_PI = math.pi
# (machine x, y, yaw), (pod x, y) ranges per variant (tasks.md 3.2); the pod's yaw is always 0.
_RANGES = {
    "D0": (((0.0, 0.0), (-0.1, -0.1), (-_PI / 6, -_PI / 6)), ((-0.13, -0.07), (0.17, 0.23))),
    "D1": (((0.05, 0.15), (-0.2, -0.1), (-_PI / 6, _PI / 3)), ((-0.2, 0.05), (0.17, 0.3))),
    "D2": (((-0.05, 0.05), (0.1, 0.2), (2 * _PI / 3, 7 * _PI / 6)), ((-0.2, 0.05), (-0.3, -0.17))),
}
MACHINE_RADIUS = 0.158  # robosuite horizontal_radius with the cup
MACHINE_BOTTOM = -0.1105
POD_RADIUS = 0.0243
POD_HALF_HEIGHT = 0.023103
HOLDER_HALF_HEIGHT = 0.028
HOLDER_OUTER_RADIUS = 0.0295
LID_HALF_HEIGHT = 0.0095
LID_OPEN = 2 * _PI / 3  # hinge qpos at every reset
LID_CLOSED_BELOW = math.radians(15.0)  # robosuite's code uses 15 degrees (its comment says 5)


def pod_in_holder(pod: jax.Array, holder: jax.Array, lid: jax.Array) -> jax.Array:
    """robosuite pod_check from the pod's, holder's and lid's body positions: centred in the
    holder, not below its bottom, under the lid (Coffee and Coffee Preparation)."""
    centred = jnp.linalg.norm(pod[:2] - holder[:2]) <= HOLDER_OUTER_RADIUS - POD_RADIUS
    above_bottom = pod[2] - POD_HALF_HEIGHT >= holder[2] - HOLDER_HALF_HEIGHT
    under_lid = pod[2] + POD_HALF_HEIGHT <= lid[2] - LID_HALF_HEIGHT
    return centred & above_bottom & under_lid


# Deliberate departures from the geoms' mixed contact parameters (rgen_jax/sim/scene.py).
CONTACT_DEVIATIONS = (
    ContactDeviation(
        "coffee_pod_*",
        "finger?_pad_collision",
        reason="stiffer than the mix (solref 0.0055, 0.75): the 6.7 g pod squeezed at the mixed "
        "stiffness sinks about 6 mm into the pads and squirts out of the pinch; at 0.004 it holds",
        solref=(0.004, 1.0),
        solimp=(0.95, 0.99, 0.001),
    ),
    ContactDeviation(
        "coffee_machine_*", "coffee_pod_*",
        reason="MuJoCo's default stiffness (solref 0.02, solimp 0.9 0.95) instead of the mix of "
        "robosuite's machine and pod (solref 0.001 clamped to 2 dt, solimp 0.998): at that "
        "stiffness MJX at 10 iterations blows up the pod pressed under the lid (D2 CPU sample "
        "of 8: 3 succeeded, 6 unstable; at these 8 succeeded)",
        solref=(0.02, 1.0), solimp=(0.9, 0.95, 0.001),
    ),
)  # fmt: skip


class Coffee(Task):
    name = "coffee"
    instruction = "pick up the coffee pod, insert it into the coffee machine and close the lid"
    robomimic_env = "Coffee"
    robosuite_joints = {"coffee_machine_lid_main_joint0": "coffee_machine_lid_hinge"}
    mimicgen_objects = {"coffee_pod": "coffee_pod", "coffee_machine": "coffee_machine_root"}
    mimicgen_signals = {"grasp": "grasp_pod"}
    contact_deviations = CONTACT_DEVIATIONS
    scene = pathlib.Path(__file__).parent / "scene.xml"
    objects = (
        "coffee_pod",
        "coffee_machine_root",
        "coffee_machine_pod_holder_root",
        "coffee_machine_lid_main",
    )
    placed = ("coffee_machine_root", "coffee_pod")  # robosuite's sampling order
    horizon = 400
    finetune_skills = ("insert_close",)  # the paper's Table 6

    def resolve(self, model: mujoco.MjModel) -> None:
        self.pod_body = model.body("coffee_pod").id
        self.holder_body = model.body("coffee_machine_pod_holder_root").id
        self.lid_body = model.body("coffee_machine_lid_main").id
        self.machine_body = model.body("coffee_machine_root").id
        self.hinge_qpos = int(model.joint("coffee_machine_lid_hinge").qposadr[0])
        self._pod_geoms = contacts.body_geom_ids(model, "coffee_pod")

    def placements(self) -> tuple[Placement, ...]:
        machine, (pod_x, pod_y) = _RANGES[self.variant]
        return (
            Placement(
                *machine,
                z_offset=0.0,
                bottom_offset=MACHINE_BOTTOM,
                horizontal_radius=MACHINE_RADIUS,
            ),
            Placement(
                pod_x,
                pod_y,
                (0.0, 0.0),
                z_offset=0.0,
                bottom_offset=-POD_HALF_HEIGHT,
                horizontal_radius=POD_RADIUS,
            ),
        )

    def reset_joints(self, qpos: jax.Array) -> jax.Array:
        return qpos.at[self.hinge_qpos].set(LID_OPEN)

    def hinge_angle(self, d: mjx.Data) -> jax.Array:
        return d.qpos[self.hinge_qpos]

    def object_extra(self, d: mjx.Data) -> jax.Array:
        return self.hinge_angle(d)[None]

    def lid_closed(self, d: mjx.Data) -> jax.Array:
        return self.hinge_angle(d) < LID_CLOSED_BELOW

    def pod_seated(self, d: mjx.Data) -> jax.Array:
        return pod_in_holder(d.xpos[self.pod_body], d.xpos[self.holder_body], d.xpos[self.lid_body])

    def success(self, d: mjx.Data) -> jax.Array:
        return self.lid_closed(d) & self.pod_seated(d)

    def pod_grasped(self, d: mjx.Data) -> jax.Array:
        return self.grasped(d, self._pod_geoms)

    def stages(self) -> tuple[Stage, ...]:
        return (
            Stage("grasp_pod", "coffee_pod", self.pod_grasped, offset=(5, 10), approach=0.08),
            Stage("insert_close", "coffee_machine_root", None, approach=0.2),
        )
