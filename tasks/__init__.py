"""Task scenes (MJCF) and definitions; `make(name, variant)` builds one by name.

`tasks.common` holds the arena and the Panda. Each task package registers its `Task` subclass here.
"""

from rgen_jax.task import Task
from tasks.coffee import Coffee
from tasks.coffee_preparation import CoffeePreparation
from tasks.nut_assembly import NutAssembly
from tasks.threading import Threading
from tasks.three_piece_assembly import ThreePieceAssembly

REGISTRY: dict[str, type[Task]] = {
    Threading.name: Threading,
    Coffee.name: Coffee,
    ThreePieceAssembly.name: ThreePieceAssembly,
    NutAssembly.name: NutAssembly,
    CoffeePreparation.name: CoffeePreparation,
}


def make(name: str, variant: str = "D2", **kwargs) -> Task:
    """The task `name` at reset range `variant` ("D0", "D1" or "D2")."""
    if name not in REGISTRY:
        raise ValueError(f"unknown task {name!r}; known tasks: {sorted(REGISTRY)}")
    return REGISTRY[name](variant, **kwargs)
