"""MimicGen Three Piece Assembly (reference/tasks.md 4), horizon 500.

Stages: grasp piece_1 -> insert it into the base's hole -> grasp piece_2 -> place it on piece_1.

The scripted demonstrator is `tasks/three_piece_assembly/demo.py`.
"""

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
_XY = (-0.22, 0.22)
# (x, y, yaw) ranges of base, piece_1, piece_2 per variant (tasks.md 4.2).
_RANGES = {
    "D0": (((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)),
           (_XY, _XY, (_PI / 2, _PI / 2)),
           (_XY, _XY, (_PI / 2, _PI / 2))),
    "D1": ((_XY, _XY, (0.0, 0.0)),
           (_XY, _XY, (_PI / 2, _PI / 2)),
           (_XY, _XY, (_PI / 2, _PI / 2))),
    "D2": ((_XY, _XY, (-_PI / 4, _PI / 4)),
           (_XY, _XY, (0.0, _PI)),
           (_XY, _XY, (0.0, _PI))),
}  # fmt: skip
# Half-heights (bottom offsets) and horizontal radii (tasks.md 4.1).
_HALF_Z = {"base": 0.019, "piece_1": 0.051, "piece_2": 0.08}
_RADIUS = {"base": 0.134, "piece_1": 0.072, "piece_2": 0.085}
XY_TOLERANCE = 0.02  # piece-over-piece xy distance of the success checks (m)
PIECE_2_HEIGHT = 4 * 0.02  # target height of piece_2 above the base's centre (m)
Z_TOLERANCE = 0.02


# Deliberate departures from the geoms' mixed contact parameters (rgen_jax/sim/scene.py).
CONTACT_DEVIATIONS = (
    ContactDeviation(
        "piece_1_ridge",
        "finger?_pad_collision",
        reason="torsional friction (condim 4; robosuite's pieces and pads mix to condim 3): with "
        "condim 3 piece_1 swung about the pads' axis while carried and reached the hole tilted "
        "7-25 degrees, jamming between the bars in 3 of 16 D2 demos",
        condim=4,
    ),
    ContactDeviation(
        "piece_2_knob",
        "finger?_pad_collision",
        reason="as piece_1's ridge: piece_2 held by its knob swings about the pads' axis",
        condim=4,
    ),
)


class ThreePieceAssembly(Task):
    name = "three_piece_assembly"
    instruction = "insert the first piece into the base, then the second piece onto the first"
    robomimic_env = "ThreePieceAssembly"
    contact_deviations = CONTACT_DEVIATIONS
    full_table_agentview = True
    scene = pathlib.Path(__file__).parent / "scene.xml"
    objects = ("base", "piece_1", "piece_2")
    horizon = 500
    finetune_skills = ("insert_1", "place_2")  # the paper's Table 6
    finetune_terms = ("grasp_1", "insert_1", "grasp_2", "place_2")
    cameras = ("agentview", "robot0_eye_in_hand")

    def resolve(self, model: mujoco.MjModel) -> None:
        self.base_body = model.body("base").id
        self.piece_1_body = model.body("piece_1").id
        self.piece_2_body = model.body("piece_2").id
        self._piece_1_geoms = contacts.body_geom_ids(model, "piece_1")
        self._piece_2_geoms = contacts.body_geom_ids(model, "piece_2")

    def placements(self) -> tuple[Placement, ...]:
        return tuple(
            Placement(
                *ranges,
                z_offset=0.001,
                bottom_offset=-_HALF_Z[name],
                horizontal_radius=_RADIUS[name],
            )  # fmt: skip
            for name, ranges in zip(self.objects, _RANGES[self.variant], strict=True)
        )

    def piece_1_grasped(self, d: mjx.Data) -> jax.Array:
        return self.grasped(d, self._piece_1_geoms)

    def piece_2_grasped(self, d: mjx.Data) -> jax.Array:
        return self.grasped(d, self._piece_2_geoms)

    def first_piece_assembled(self, d: mjx.Data) -> jax.Array:
        """piece_1 within 2 cm (xy) of the base's centre and not held."""
        b, p1 = d.xpos[self.base_body], d.xpos[self.piece_1_body]
        near = jnp.linalg.norm(p1[:2] - b[:2]) < XY_TOLERANCE
        return near & ~self.piece_1_grasped(d)

    def success(self, d: mjx.Data) -> jax.Array:
        """MimicGen `_check_success`: piece_1 assembled, piece_2 within 2 cm (xy) of piece_1, at
        the base's height + 0.08 within 2 cm, and not held."""
        b, p1, p2 = (d.xpos[i] for i in (self.base_body, self.piece_1_body, self.piece_2_body))
        over = jnp.linalg.norm(p1[:2] - p2[:2]) < XY_TOLERANCE
        height = jnp.abs(p2[2] - (b[2] + PIECE_2_HEIGHT)) < Z_TOLERANCE
        return self.first_piece_assembled(d) & over & height & ~self.piece_2_grasped(d)

    def stages(self) -> tuple[Stage, ...]:
        return (
            Stage("grasp_1", "piece_1", self.piece_1_grasped, offset=(5, 10), approach=0.08),
            Stage("insert_1", "base", self.first_piece_assembled, offset=(5, 10), approach=0.2),
            Stage("grasp_2", "piece_2", self.piece_2_grasped, offset=(5, 10), approach=0.08),
            Stage("place_2", "piece_1", None, approach=0.2),
        )
