"""Shared scene parts: the table arena, the Panda, and a one-box test scene."""

import pathlib

import mujoco

ASSETS = pathlib.Path(__file__).parent
BOX_SCENE = ASSETS / "box_scene.xml"


def load_model(path: str | pathlib.Path) -> mujoco.MjModel:
    """Compile an MJCF scene file, with a clear error for a missing or malformed file."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no scene file at {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise ValueError(f"could not compile scene {path}: {err}") from err


def box_scene() -> mujoco.MjModel:
    """The test scene: table, Panda and one free 4 cm box (body `box`)."""
    return load_model(BOX_SCENE)
