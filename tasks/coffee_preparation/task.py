"""MimicGen Coffee Preparation (reference/tasks.md 6), horizon 800, five stages:
grasp the mug -> place it on the machine's drip plate and open the lid -> open the drawer ->
grasp the pod -> insert the pod and close the lid.

Reset ranges. D0 and D1 are MimicGen's CoffeePreparation_D0/D1 (the drawer is fixed in both; the
pod lies in the drawer at (x, y) relative to the drawer bottom's centre, rotated with it). No
public source defines a D2 (SkillGen evaluates one without stating its bounds). Here D2 is D1
widened: every sampled D1 range of the machine and the mug (x, y and the machine's yaw) grows
to 1.5 times its width about its centre, the mug's yaw stays uniform, and the drawer and the pod
in it stay as in D1. (Coffee's own D2 keeps D1's widths and moves the machine to the robot's
left; done here, that would put the machine on the mug's range.)

| variant | machine x | machine y | machine yaw | mug x | mug y |
|---|---|---|---|---|---|
| D0 | -0.15 | -0.25 | -pi/6 | (0.05, 0.20) | (0.05, 0.25) |
| D1 | (-0.25, -0.15) | (-0.30, -0.25) | (-pi/6, pi/6) | (-0.15, 0.20) | (0.05, 0.25) |
| D2 | (-0.275, -0.125) | (-0.3125, -0.2375) | (-pi/4, pi/4) | (-0.2375, 0.2875) | (0.0, 0.30) |

Mug yaw: 0 at D0, uniform at D1 and D2. Success (robosuite): the lid closed (hinge < 15 deg),
the pod seated in the holder (Coffee's check) and the mug placed: upright within about 2.6 deg
and touching the machine's drip plate (`coffee_machine_base_g0`). The drawer is not checked.

The scripted demonstrator is `tasks/coffee_preparation/demo.py`.
"""

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from rgen_jax.sim import contacts, scene
from rgen_jax.sim.placement import Placement, sample_placements
from rgen_jax.sim.scene import ContactDeviation
from rgen_jax.task import Stage, Task
from tasks.coffee import task as coffee

_PI = math.pi
TABLE_Z = 0.8
DRAWER_POSE = (0.15, -0.35, _PI)  # fixed at every variant (tasks.md 6.2)
DRAWER_RADIUS = 0.15
DRAWER_BOTTOM_CENTRE = (0.15, -0.30)  # world x, y of the drawer bottom's centre (drawer closed)
POD_Z = 0.859 + coffee.POD_HALF_HEIGHT + 0.001  # on the drawer bottom's top (0.859), 1 mm up
_POD_XY = ((-0.03, 0.03), (-0.05, 0.03))  # relative to the drawer bottom, in the drawer's frame
MACHINE_RADIUS = 0.148  # robosuite horizontal_radius without the cup
MUG_RADIUS = 0.0353
MUG_BOTTOM = -0.0386
MUG_UPRIGHT = 1e-3  # 1 - (mug z axis)_z below this: tilt below about 2.6 degrees
LID_OPENED = 2.08  # stage 2's hinge angle (rad)
DRAWER_OPENED = -0.19  # stage 3's slide position (m; opening is negative)


def _widen(r, f=1.5):
    c, h = (r[0] + r[1]) / 2, (r[1] - r[0]) / 2 * f
    return (c - h, c + h)


_D1 = {
    "machine": ((-0.25, -0.15), (-0.30, -0.25), (-_PI / 6, _PI / 6)),
    "mug": ((-0.15, 0.20), (0.05, 0.25), (0.0, 2 * _PI)),
}
RANGES = {
    "D0": {
        "machine": ((-0.15, -0.15), (-0.25, -0.25), (-_PI / 6, -_PI / 6)),
        "mug": ((0.05, 0.20), (0.05, 0.25), (0.0, 0.0)),
    },
    "D1": _D1,
    "D2": {
        "machine": tuple(_widen(r) for r in _D1["machine"]),
        "mug": (_widen(_D1["mug"][0]), _widen(_D1["mug"][1]), _D1["mug"][2]),
    },
}


# Deliberate departures from the geoms' mixed contact parameters (rgen_jax/sim/scene.py): the
# pod's as Coffee's, and the mug's pad contacts stiffer still.
CONTACT_DEVIATIONS = coffee.CONTACT_DEVIATIONS + (
    ContactDeviation(
        "mug_*",
        "finger?_pad_collision",
        reason="held by its handle 6.3 cm from its axis, the 11.6 g mug turns the grip: at the "
        "mixed stiffness it crept round in the pads by up to 80 degrees while carried; at these "
        "by at most 12 degrees before it is set down; torsional friction (condim 4) at 0.01, "
        "as the pod's (the mug's own friction 1 1 1 would make it 1 m)",
        **scene.HELD_BY_HANDLE,
    ),
    scene.at_pair_defaults(
        "mug_*",
        "*",
        "MuJoCo's pair defaults (condim 3, friction 1, solref 0.02, solimp 0.9 0.95, no "
        "margin) for the mug's other contacts instead of the mix of robosuite's mug (friction "
        "1 1 1, solref 0.001, solimp 0.998, margin 0.001): at the mix the mug spun up and was "
        "launched at the start of D2 episodes (CPU sample of 8: none succeeded)",
        margin=0.0,
    ),
)


class CoffeePreparation(Task):
    name = "coffee_preparation"
    instruction = (
        "put the mug under the coffee machine and open its lid, open the drawer, take the pod "
        "from it, insert the pod and close the lid"
    )
    robomimic_env = "CoffeePreparation"
    robosuite_joints = {
        "coffee_machine_lid_main_joint0": "coffee_machine_lid_hinge",
        "CabinetObject_goal_slidey": "goal_slidey",
    }
    mimicgen_objects = {
        "coffee_pod": "coffee_pod",
        "coffee_machine": "coffee_machine_root",
        "drawer": "drawer",
        "mug": "mug",
    }
    mimicgen_signals = {
        "mug_grasp": "grasp_mug",
        "mug_place": "place_mug_open_lid",
        "drawer_open": "open_drawer",
        "pod_grasp": "grasp_pod",
    }
    contact_deviations = CONTACT_DEVIATIONS
    full_table_agentview = True
    scene = pathlib.Path(__file__).parent / "scene.xml"
    objects = (
        "mug",
        "coffee_pod",
        "coffee_machine_root",
        "coffee_machine_pod_holder_root",
        "coffee_machine_lid_main",
        "drawer_link",
    )
    placed = (None, "coffee_machine_root", "mug")  # robosuite's order; the pod goes in the drawer
    horizon = 800
    # The paper's Table 6.
    finetune_skills = ("place_mug_open_lid", "open_drawer", "grasp_pod", "insert_close")

    def resolve(self, model: mujoco.MjModel) -> None:
        self.mug_body = model.body("mug").id
        self.pod_body = model.body("coffee_pod").id
        self.holder_body = model.body("coffee_machine_pod_holder_root").id
        self.machine_body = model.body("coffee_machine_root").id
        self.drawer_link_body = model.body("drawer_link").id
        self.lid_body = model.body("coffee_machine_lid_main").id
        self.hinge_qpos = int(model.joint("coffee_machine_lid_hinge").qposadr[0])
        self.drawer_qpos = int(model.joint("goal_slidey").qposadr[0])
        self._mug_geoms = contacts.body_geom_ids(model, "mug")
        self._pod_geoms = contacts.body_geom_ids(model, "coffee_pod")
        self._plate = contacts.geom_ids(model, ("coffee_machine_base_g0",))

    def placements(self) -> tuple[Placement, ...]:
        ranges = RANGES[self.variant]
        (mx, my, myaw), (ux, uy, uyaw) = ranges["machine"], ranges["mug"]
        x, y, _ = DRAWER_POSE
        ref = (0.0, 0.0, TABLE_Z)
        return (
            Placement((x, x), (y, y), (0.0, 0.0), z_offset=0.0, bottom_offset=0.0,
                      horizontal_radius=DRAWER_RADIUS, reference=ref),
            Placement(mx, my, myaw, z_offset=0.0, bottom_offset=coffee.MACHINE_BOTTOM,
                      horizontal_radius=MACHINE_RADIUS, reference=ref),
            Placement(ux, uy, uyaw, z_offset=0.0, bottom_offset=MUG_BOTTOM,
                      horizontal_radius=MUG_RADIUS, reference=ref),
        )  # fmt: skip

    def sample_objects(self, rng: jax.Array, qpos: jax.Array) -> jax.Array:
        """Drawer, machine and mug as robosuite samples them; then the pod, in the drawer."""
        rng_rest, rng_pod = jax.random.split(rng)
        qpos = super().sample_objects(rng_rest, qpos)
        pod = sample_placements(
            rng_pod,
            (Placement(*_POD_XY, (0.0, 0.0), z_offset=0.0, bottom_offset=0.0,
                       horizontal_radius=0.0, reference=(0.0, 0.0, 0.0)),),
        )  # fmt: skip
        # The drawer's frame is turned by pi: (x, y) in it is (-x, -y) in the world.
        cx, cy = DRAWER_BOTTOM_CENTRE
        pos = jnp.array([cx - pod.pos[0, 0], cy - pod.pos[0, 1], POD_Z])
        adr = self.free_joint_qpos("coffee_pod")
        qpos = qpos.at[adr : adr + 3].set(pos)
        return qpos.at[adr + 3 : adr + 7].set(jnp.array([0.0, 0.0, 0.0, 1.0]))  # yaw pi

    def reset_joints(self, qpos: jax.Array) -> jax.Array:
        return qpos.at[self.hinge_qpos].set(0.0).at[self.drawer_qpos].set(0.0)

    def hinge_angle(self, d: mjx.Data) -> jax.Array:
        return d.qpos[self.hinge_qpos]

    def drawer_position(self, d: mjx.Data) -> jax.Array:
        return d.qpos[self.drawer_qpos]

    def object_extra(self, d: mjx.Data) -> jax.Array:
        return jnp.stack([self.hinge_angle(d), self.drawer_position(d)])

    def lid_closed(self, d: mjx.Data) -> jax.Array:
        return self.hinge_angle(d) < coffee.LID_CLOSED_BELOW

    def pod_seated(self, d: mjx.Data) -> jax.Array:
        return coffee.pod_in_holder(
            d.xpos[self.pod_body], d.xpos[self.holder_body], d.xpos[self.lid_body]
        )

    def mug_placed(self, d: mjx.Data) -> jax.Array:
        """robosuite `_check_mug_placement`: upright and touching the drip plate."""
        upright = 1.0 - d.xmat[self.mug_body].reshape(3, 3)[2, 2] < MUG_UPRIGHT
        return upright & contacts.in_contact(d, self._plate, self._mug_geoms)

    def mug_grasped(self, d: mjx.Data) -> jax.Array:
        """MimicGen's mug-grasp signal: the tolerant check (a pad and the other finger count)."""
        return self.grasped_tolerant(d, self._mug_geoms)

    def pod_grasped(self, d: mjx.Data) -> jax.Array:
        return self.grasped(d, self._pod_geoms)

    def mug_placed_lid_open(self, d: mjx.Data) -> jax.Array:
        return self.mug_placed(d) & (self.hinge_angle(d) > LID_OPENED)

    def drawer_open(self, d: mjx.Data) -> jax.Array:
        return self.drawer_position(d) < DRAWER_OPENED

    def success(self, d: mjx.Data) -> jax.Array:
        return self.lid_closed(d) & self.pod_seated(d) & self.mug_placed(d)

    def stages(self) -> tuple[Stage, ...]:
        return (
            Stage("grasp_mug", "mug", self.mug_grasped, offset=(5, 10), approach=0.1),
            Stage("place_mug_open_lid", "coffee_machine_root", self.mug_placed_lid_open,
                  offset=(5, 10), approach=0.25),
            # The handle is about 0.26 m from the drawer's frame origin.
            Stage("open_drawer", "drawer", self.drawer_open, offset=(5, 10), approach=0.32),
            Stage("grasp_pod", "coffee_pod", self.pod_grasped, offset=(5, 10), approach=0.08),
            Stage("insert_close", "coffee_machine_root", None, approach=0.2),
        )  # fmt: skip
