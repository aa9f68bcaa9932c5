"""Self-describing Orbax checkpoints of HSP models.

One checkpoint directory per model kind ("pose", "skill", "term") holds the K stage models'
states stacked on axis 0 (`nnx.split(model)` state: parameters and normalisation statistics)
and, as JSON, everything needed to rebuild their graph: the `NetConfig`, the kind, the number of
stages and the low-dimensional input size. `load_models` therefore rebuilds the policy's models
from the directory alone.
"""

import dataclasses
import pathlib

import jax
import orbax.checkpoint as ocp
from flax import nnx

from rgen_jax.policy import networks as nets


def manager(path: pathlib.Path) -> ocp.CheckpointManager:
    """An orbax manager at `path` keeping the latest step only."""
    # Orbax needs absolute paths (a relative one fails asynchronously, in a thread).
    return ocp.CheckpointManager(
        path.absolute(), options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True)
    )


def save_stage_models(path, models: list[nets.HSPNet], extra: dict | None = None) -> None:
    """Save K models of one kind (same architecture) as one checkpoint at `path`."""
    path = pathlib.Path(path)
    states = [nnx.split(m)[1] for m in models]
    stacked = jax.tree.map(lambda *x: jax.numpy.stack(x), *states)
    m0 = models[0]
    meta = {
        "kind": m0.kind,
        "n_stages": len(models),
        "lowdim_size": int(m0.in_mean[...].shape[0]),
        "net_config": dataclasses.asdict(m0.cfg),
        **(extra or {}),
    }
    with manager(path) as mgr:
        mgr.save(
            0,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(stacked), meta=ocp.args.JsonSave(meta)
            ),
        )
        mgr.wait_until_finished()


def _net_config(d: dict) -> nets.NetConfig:
    return nets.NetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def load_stage_models(path) -> tuple[nnx.GraphDef, nnx.State, nets.NetConfig, dict]:
    """(graphdef, stacked state (K, ...), net config, metadata) from `save_stage_models`."""
    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    with manager(path) as mgr:
        step = mgr.latest_step()
        if step is None:
            raise FileNotFoundError(f"no finished checkpoint in {path}")
        meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        cfg = _net_config(meta["net_config"])
        abstract = nnx.eval_shape(
            lambda: nets.HSPNet(meta["kind"], cfg, meta["lowdim_size"], nnx.Rngs(0))
        )
        graphdef, state = nnx.split(abstract)
        k = meta["n_stages"]
        target = jax.tree.map(lambda x: jax.ShapeDtypeStruct((k, *x.shape), x.dtype), state)
        restored = mgr.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))
        )["state"]
    return graphdef, restored, cfg, meta


def stage_model(graphdef: nnx.GraphDef, stacked: nnx.State, k: int) -> nets.HSPNet:
    """The k-th stage's model as a module."""
    return nnx.merge(graphdef, jax.tree.map(lambda x: x[k], stacked))
