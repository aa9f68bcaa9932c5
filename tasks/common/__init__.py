"""Shared scene parts: the table arena, the Panda, and a one-box test scene."""

import pathlib
from collections.abc import Sequence

import mujoco

from rgen_jax.sim.scene import ContactDeviation, load_scene

ASSETS = pathlib.Path(__file__).parent
BOX_SCENE = ASSETS / "box_scene.xml"


def load_model(
    path: str | pathlib.Path, deviations: Sequence[ContactDeviation] = ()
) -> mujoco.MjModel:
    """Compile an MJCF scene file, its contact pairs mixed from their geoms
    (`rgen_jax.sim.scene.load_scene`), with a clear error for a missing or malformed file."""
    return load_scene(path, deviations)


def box_scene() -> mujoco.MjModel:
    """The test scene: table, Panda and one free 4 cm box (body `box`)."""
    return load_model(BOX_SCENE)
