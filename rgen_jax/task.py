"""What a task is to the rest of rgen-jax: a scene, reset ranges, a success check and stages.

`rgen_jax` never imports `tasks`; each task module subclasses `Task` and registers itself in the
`tasks` registry. Everything a `Task` computes on simulator data is a pure JAX function of one
environment (`mjx.Data`), so it runs inside `jit` and `vmap`.
"""

import abc
import dataclasses
import importlib
import pathlib
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from rgen_jax.sim import contacts
from rgen_jax.sim import placement as placement_lib
from rgen_jax.sim import scene as scene_lib
from rgen_jax.sim.env import Env, EnvConfig

PAD_GEOMS = ("finger1_pad_collision", "finger2_pad_collision")
FINGER_GEOMS = ("finger1_collision", "finger2_collision")


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage of the task (MimicGen subtask / HSP skill).

    Attributes:
      name: short label, e.g. "grasp_needle".
      reference_object: the object whose frame the stage's segment is expressed in.
      termination: `(data) -> bool` hand-crafted end of the stage (MimicGen's subtask signal);
        None for the last stage, which ends with task success.
      offset: (lo, hi) control steps added after the signal's first rising edge (MimicGen).
      approach: skill mode (SkillMimicGen): the skill takes over from the motion planner at the
        first step of the stage where grip_site is within this distance (m) of the reference
        object's frame origin; None: the stage's whole segment is the skill.
      carried: an insert whose segment skill mode and the privileged teacher carry by the held
        object (the previous stage's reference object, in the hand): the held object follows
        the source's path relative to the reference object, whatever the grasp
        (`demos.source`). MimicGen mode ignores it.
    """

    name: str
    reference_object: str
    termination: Callable[[mjx.Data], jax.Array] | None
    offset: tuple[int, int] = (5, 10)
    approach: float | None = None
    carried: bool = False


class Task(abc.ABC):
    """Base class: subclasses set the class attributes and implement the hooks.

    Args:
      variant: reset range, one of `variants` ("D0", "D1", "D2").
      env_config: simulation settings; its horizon and cameras default to the task's.
      scene: an MJCF to load instead of the task's own (same names; e.g. a variant with other
        contact parameters, for a sweep).
    """

    name: str = ""
    # What the task asks, in words (a dataset's language annotation, e.g. LeRobot's task).
    instruction: str = ""
    # The task in robomimic / MimicGen files: env_args' env_name without its variant suffix
    # ("Threading" of "Threading_D0"), and MimicGen's names of the datagen_info object poses and
    # subtask signals that differ from ours (MimicGen's name -> our body / stage).
    robomimic_env: str = ""
    mimicgen_objects: dict[str, str] = {}
    mimicgen_signals: dict[str, str] = {}
    # robosuite's joints whose names `demos.robomimic.normalise_joint` does not match to ours.
    robosuite_joints: dict[str, str] = {}
    scene: pathlib.Path
    objects: tuple[str, ...] = ()
    # Free bodies that `placements()` samples, in its order; None means `objects`. An entry of
    # None is a fixed obstacle: its placement only keeps the later ones clear of it.
    placed: tuple[str | None, ...] | None = None
    horizon: int = 400
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")
    variants: tuple[str, ...] = ("D0", "D1", "D2")
    # Contact pairs whose parameters deliberately differ from the geoms' mixing rule, each with
    # its reason (`rgen_jax.sim.scene`); every other pair gets what MuJoCo would mix.
    contact_deviations: tuple[scene_lib.ContactDeviation, ...] = ()
    # MimicGen's Three Piece Assembly and Coffee Preparation swap `agentview` and
    # `agentview_full`, so their agentview sees the whole table.
    full_table_agentview: bool = False
    # MimicGen's source selection for generation: "random", or "nearest" (uniform among the
    # `nearest_k` source demos whose reference object pose is nearest).
    source_selection: str = "random"
    nearest_k: int = 3
    # Stages whose skill the paper fine-tunes with residual RL (its Table 6), by name.
    finetune_skills: tuple[str, ...] = ()
    # The paper's Table 6: stages with second-iteration pose distillation (every stage gets
    # the first) and stages whose terminations are fine-tuned.
    distill_stages: tuple[str, ...] = ()
    finetune_terms: tuple[str, ...] = ()

    def __init__(
        self,
        variant: str = "D2",
        env_config: EnvConfig | None = None,
        scene: str | pathlib.Path | None = None,
    ):
        if variant not in self.variants:
            raise ValueError(
                f"{self.name}: unknown variant {variant!r}; choose from {self.variants}"
            )
        self.variant = variant
        if scene is not None:
            self.scene = pathlib.Path(scene)
        self.model = scene_lib.load_scene(self.scene, self.contact_deviations)
        if self.full_table_agentview:
            scene_lib.swap_camera_poses(self.model, "agentview", "agentview_full")
        self.env_config = env_config or EnvConfig(horizon=self.horizon, cameras=self.cameras)
        self._pads = [contacts.geom_ids(self.model, (g,)) for g in PAD_GEOMS]
        self._fingers = [contacts.geom_ids(self.model, (g,)) for g in FINGER_GEOMS]
        self.resolve(self.model)
        # Each stage's reference body's own geoms, padded with -1 (`references_in_hand`).
        per = [contacts.body_geom_ids(self.model, s.reference_object) for s in self.stages()]
        width = max(1, *(len(g) for g in per))
        self._ref_geoms = np.stack([np.pad(g, (0, width - len(g)), constant_values=-1)
                                    for g in per])  # fmt: skip

    # -- Hooks ------------------------------------------------------------------------------

    @abc.abstractmethod
    def resolve(self, model: mujoco.MjModel) -> None:
        """Resolve MJCF names to integer ids (called once, at construction)."""

    @abc.abstractmethod
    def placements(self) -> tuple[placement_lib.Placement, ...]:
        """The samplers of `objects`, in sampling order, for `self.variant`."""

    @abc.abstractmethod
    def success(self, d: mjx.Data) -> jax.Array:
        """() bool task success."""

    @abc.abstractmethod
    def stages(self) -> tuple[Stage, ...]:
        """The stages in execution order; the last one's termination is None (task success)."""

    # -- Shared machinery -------------------------------------------------------------------

    def free_joint_qpos(self, body: str) -> int:
        """qpos address of the free joint of `body`."""
        b = self.model.body(body)
        if b.jntnum[0] != 1 or self.model.jnt_type[b.jntadr[0]] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"{self.name}: body '{body}' has no free joint")
        return int(self.model.jnt_qposadr[b.jntadr[0]])

    def sample_objects(self, rng: jax.Array, qpos: jax.Array) -> jax.Array:
        """Write sampled object poses into `qpos` (the `Env.sample_objects` hook)."""
        placed = placement_lib.sample_placements(rng, self.placements())
        for i, body in enumerate(self.placed or self.objects):
            if body is None:
                continue
            adr = self.free_joint_qpos(body)
            qpos = qpos.at[adr : adr + 3].set(placed.pos[i])
            qpos = qpos.at[adr + 3 : adr + 7].set(placed.quat[i])
        return self.reset_joints(qpos)

    def reset_joints(self, qpos: jax.Array) -> jax.Array:
        """Set task joints (hinges, drawers) at reset; default leaves qpos as it is."""
        return qpos

    def object_extra(self, d: mjx.Data) -> jax.Array | None:
        """Task state appended to the `object` observation after the object poses (k,), or None."""
        return None

    def demonstrator(self) -> tuple[Callable, Callable]:
        """The scripted source demonstrator: `(init(rng) -> script, step(env, script, state) ->
        (action, script))`, both pure functions of one environment.

        It lives beside the task's module as `demo.py` (e.g. `tasks/coffee/demo.py`), with
        `init_script(rng)` and `script_step(task, env, script, state)`."""
        package = type(self).__module__.rpartition(".")[0]
        missing = ValueError(f"task '{self.name}' has no scripted demonstrator yet")
        if not package:
            raise missing
        try:
            demo = importlib.import_module(f"{package}.demo")
        except ModuleNotFoundError as err:
            if err.name != f"{package}.demo":
                raise
            raise missing from None
        return demo.init_script, lambda env, script, state: demo.script_step(
            self, env, script, state
        )

    def grasped(self, d: mjx.Data, obj_geoms) -> jax.Array:
        """robosuite `_check_grasp` of the Panda's two pads on `obj_geoms`."""
        return contacts.grasped(d, self._pads[0], self._pads[1], jnp.asarray(obj_geoms))

    def grasped_tolerant(self, d: mjx.Data, obj_geoms) -> jax.Array:
        """MimicGen `_check_grasp_tolerant`: `grasped`, or one pad and the other finger."""
        return contacts.grasped_tolerant(
            d, self._pads[0], self._pads[1], self._fingers[0], self._fingers[1],
            jnp.asarray(obj_geoms),
        )  # fmt: skip

    def references_in_hand(self, d: mjx.Data) -> jax.Array:
        """(K,) bool per stage: both pads touch a geom of the stage's reference body (its own
        geoms, not its children's): the object is held. A closed gripper alone says nothing:
        Coffee Preparation lifts the lid with closed fingers, holding nothing."""
        return jnp.stack([self.grasped(d, g) for g in self._ref_geoms])

    def make_env(self) -> Env:
        """The environment of this task and variant."""
        return Env(
            self.model,
            self.env_config,
            objects=self.objects,
            sample_objects=self.sample_objects,
            success=lambda m, d: self.success(d),
            object_extra=self.object_extra,
        )
