"""robosuite / MimicGen Nut Assembly (reference/tasks.md 5), horizon 500.

Stages: grasp the square nut -> onto the square peg -> grasp the round nut -> onto the round peg.

Reset ranges. D0 is robosuite's NutAssembly (= MimicGen NutAssembly_D0). MimicGen defines no D1
or D2 for this task; the ReinforceGen appendix widens the nuts' x-range to (-0.15, 0.15) with y as
robosuite's, which is D2 here (pegs fixed, yaw uniform). There is no D1. Unlike robosuite, nuts
are also kept clear of the pegs (the wider x-range reaches them): each peg is a fixed obstacle in
the placement rejection, so a nut's centre stays more than its horizontal radius (0.11 m) from a
peg's axis (its handle reaches 0.085 m, plus the peg's 0.02).

Nuts start at rest on the table. robosuite places them by a `bottom_site` at z = -0.05 (the
real bottom is at -0.01) plus z_offset 0.02, so they fall about 6 cm after every reset; a nut
still in the air at a stage's start gives the planner and the privileged teacher a pose that is
6 cm off by the time the hand arrives (skill-mode generation missed every square-nut grasp that
way). Here the placement uses the real bottom and no z_offset: same x, y and yaw distribution,
no drop.

The insert stages are not `carried` (rgen_jax/task.py `Stage`): the held nut pivots in the pads
during a planned connect (seen hanging 45-90 degrees below the handle on the CPU), so a grasp
measured at the stage's start does not stay, and carrying the segment by it made the insert's
IK fail more often (2 of 4 attempts against 0 of 4) without more inserts succeeding (1 of 4).

The scripted demonstrator is `tasks/nut_assembly/demo.py`.
"""

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from rgen_jax.sim import contacts, scene
from rgen_jax.sim.placement import Placement
from rgen_jax.sim.scene import ContactDeviation
from rgen_jax.task import Stage, Task

TABLE_Z = 0.8
PEGS = {"square": (0.23, 0.10), "round": (0.23, -0.10)}
_NUT_Y = {"square": (0.11, 0.225), "round": (-0.225, -0.11)}
_NUT_X = {"D0": (-0.115, -0.11), "D2": (-0.15, 0.15)}
ON_PEG_XY = 0.03  # robosuite on_peg: |dx|, |dy| below this
ON_PEG_Z = 0.05  # and the nut below table + this
NUT_HALF_HEIGHT = 0.01  # nut boxes are 2 cm thick; the centre rests this far above the table
REACH_CLEAR = math.atanh(0.4) / 10  # 1 - tanh(10 d) < 0.6  <=>  d > 0.0424 m (hand away)


# Deliberate departures from the geoms' mixed contact parameters (rgen_jax/sim/scene.py).
CONTACT_DEVIATIONS = (
    ContactDeviation(
        "*_nut_handle",
        "finger?_pad_collision",
        reason="held by its handle 5-6 cm off its centre, the nut crept round in the pads by "
        "35-88 degrees at MuJoCo's default stiffness (2 of 4 D2 demos succeeded), by 8-30 at "
        "these (4 of 4); torsional friction 0.01 at condim 4",
        **scene.HELD_BY_HANDLE,
    ),
    scene.at_pair_defaults(
        "*_nut_*",
        "*",
        "MuJoCo's pair defaults (condim 3, friction 1, solref 0.02, solimp 0.9 0.95) for "
        "the nuts' other contacts instead of the mix of robosuite's nut (condim 4, torsional "
        "0.3, solimp 0.998): at the mix the scripted demonstrator's D2 CPU sample of 8 fell to "
        "2 (2 unstable), with these it is 7; kept until the demonstrator is retuned",
    ),
)


class NutAssembly(Task):
    name = "nut_assembly"
    instruction = "fit the square nut onto the square peg and the round nut onto the round peg"
    robomimic_env = "NutAssembly"
    contact_deviations = CONTACT_DEVIATIONS
    source_selection = "nearest"  # MimicGen's nut_assembly config: nearest, k 3
    scene = pathlib.Path(__file__).parent / "scene.xml"
    objects = ("square_nut", "round_nut")
    placed = (None, None, "square_nut", "round_nut")
    horizon = 500
    finetune_skills = ("insert_square_nut", "grasp_round_nut")  # the paper's Table 6
    distill_stages = ("grasp_square_nut", "grasp_round_nut")
    variants = ("D0", "D2")

    def resolve(self, model: mujoco.MjModel) -> None:
        self.nut_bodies = {k: model.body(f"{k}_nut").id for k in PEGS}
        self.peg_bodies = {k: model.body(f"{k}_peg").id for k in PEGS}
        self._nut_geoms = {k: contacts.body_geom_ids(model, f"{k}_nut") for k in PEGS}
        self._handle_geoms = {k: contacts.geom_ids(model, (f"{k}_nut_handle",)) for k in PEGS}
        self._eef_site = model.site("grip_site").id

    def placements(self) -> tuple[Placement, ...]:
        pegs = tuple(
            Placement((x, x), (y, y), (0.0, 0.0), z_offset=0.0, bottom_offset=0.0,
                      horizontal_radius=0.0, reference=(0.0, 0.0, TABLE_Z))
            for x, y in PEGS.values()
        )  # fmt: skip
        nuts = tuple(
            Placement(_NUT_X[self.variant], _NUT_Y[k], (0.0, 2 * math.pi), z_offset=0.0,
                      bottom_offset=-NUT_HALF_HEIGHT, horizontal_radius=0.11,
                      reference=(0.0, 0.0, TABLE_Z))
            for k in PEGS
        )  # fmt: skip
        return pegs + nuts

    def nut_grasped(self, d: mjx.Data, kind: str) -> jax.Array:
        return self.grasped(d, self._nut_geoms[kind])

    def on_peg(self, d: mjx.Data, kind: str) -> jax.Array:
        """robosuite `on_peg` and the hand-away condition of `_check_success` for one nut."""
        nut, peg = d.xpos[self.nut_bodies[kind]], d.xpos[self.peg_bodies[kind]]
        near = (jnp.abs(nut[0] - peg[0]) < ON_PEG_XY) & (jnp.abs(nut[1] - peg[1]) < ON_PEG_XY)
        low = nut[2] < TABLE_Z + ON_PEG_Z
        away = jnp.linalg.norm(d.site_xpos[self._eef_site] - nut) > REACH_CLEAR
        return near & low & away

    def success(self, d: mjx.Data) -> jax.Array:
        return self.on_peg(d, "square") & self.on_peg(d, "round")

    def stages(self) -> tuple[Stage, ...]:
        return (
            Stage("grasp_square_nut", "square_nut", lambda d: self.nut_grasped(d, "square"),
                  offset=(10, 20), approach=0.1),
            Stage("insert_square_nut", "square_peg", lambda d: self.on_peg(d, "square"),
                  offset=(10, 20), approach=0.2),
            Stage("grasp_round_nut", "round_nut", lambda d: self.nut_grasped(d, "round"),
                  offset=(10, 20), approach=0.1),
            Stage("insert_round_nut", "round_peg", None, approach=0.2),
        )  # fmt: skip
