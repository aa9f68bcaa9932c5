"""robomimic-format HDF5 demonstrations: write atomically, read back, validate with clear errors.

Layout (robomimic + MimicGen's datagen_info):
  data.attrs["env_args"]    JSON: task, variant, simulator settings
  data.attrs["total"]       total number of samples
  data/demo_<k>.attrs["num_samples"] = T
  data/demo_<k>/actions                     (T, 7)  OSC_POSE actions
  data/demo_<k>/states                      (T, nq + nv) flattened qpos, qvel
  data/demo_<k>/obs/<key>                   (T, ...) robomimic observation keys
  data/demo_<k>/datagen_info/eef_pose       (T, 4, 4) grip_site pose, world frame
  data/demo_<k>/datagen_info/object_poses/<name>          (T, 4, 4)
  data/demo_<k>/datagen_info/gripper_action               (T, 1)
  data/demo_<k>/datagen_info/subtask_term_signals/<name>  (T,) 0/1
  data/demo_<k>/skill_info/...              (generated skill-mode demos only) phase (T,) 0 connect
                                            / 1 skill, stage (T,), init_pose (K, 4, 4)

`record_step` builds that per-step record on the device; the scripted collection and both
generation modes share it.
"""

import json
import os
import pathlib

import h5py
import jax.numpy as jnp
import numpy as np

from rgen_jax import geometry

REQUIRED_ENV_ARGS = ("task", "variant")


def record_step(task, env, state, action) -> dict:
    """What a dataset stores of one step: obs, action, flat state, datagen_info (robomimic)."""
    d = state.data
    eef = geometry.pose_matrix(
        d.site_xpos[env.robot.eef_site], d.site_xmat[env.robot.eef_site].reshape(3, 3)
    )
    bodies = dict(zip(env.object_names, (int(b) for b in env.object_bodies), strict=True))
    # Stage reference objects that are no observed object (fixed pegs) are recorded too, as
    # MimicGen's get_object_poses does: generation transforms segments by their poses.
    for s in task.stages():
        bodies.setdefault(s.reference_object, task.model.body(s.reference_object).id)
    objects = {name: geometry.pose_matrix(d.xpos[b], d.xmat[b].reshape(3, 3))
               for name, b in bodies.items()}  # fmt: skip
    signals = {
        s.name: (s.termination(d) if s.termination is not None else task.success(d))
        for s in task.stages()
    }
    return {
        "obs": state.obs,
        "actions": action,
        "states": jnp.concatenate([d.qpos, d.qvel]),
        "datagen_info": {
            "eef_pose": eef,
            "object_poses": objects,
            "gripper_action": action[-1:],
            "subtask_term_signals": signals,
        },
    }


def scene_args(task, config) -> dict:
    """The env_args every file of this project starts with: the task, its variant and stages,
    the episode and camera settings of `config` (an `EnvConfig`) and the simulator's options."""
    m = task.model
    return {
        "task": task.name,
        "variant": task.variant,
        "horizon": task.horizon,
        "cameras": list(config.cameras),
        "image_size": [config.render.height, config.render.width],
        "objects": list(task.objects),
        "stages": [
            {
                "name": s.name,
                "reference_object": s.reference_object,
                "offset": list(s.offset),
                "has_termination": s.termination is not None,
            }
            for s in task.stages()
        ],  # fmt: skip
        "sim": {
            "timestep": float(m.opt.timestep),
            "n_substeps": config.n_substeps,
            "solver_iterations": int(m.opt.iterations),
            "cone": "elliptic" if int(m.opt.cone) == 1 else "pyramidal",
            "impratio": float(m.opt.impratio),
        },
    }


class DatasetError(ValueError):
    """A demonstration file that is missing, truncated or laid out wrongly."""


def write_demos(
    path: str | pathlib.Path, demos: list[dict], env_args: dict, overwrite: bool = False
) -> pathlib.Path:
    """Write demos (each a dict with actions, states, obs, datagen_info) to `path`.

    The file is written under a temporary name and renamed, so a killed writer never leaves a
    half-written file at `path`. An existing `path` is kept unless `overwrite`.
    """
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
    missing = [k for k in REQUIRED_ENV_ARGS if k not in env_args]
    if missing:
        raise ValueError(f"env_args lacks {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    total = 0
    with h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        for k, demo in enumerate(demos):
            g = data.create_group(f"demo_{k}")
            n = len(demo["actions"])
            g.attrs["num_samples"] = n
            total += n
            g.create_dataset("actions", data=np.asarray(demo["actions"], np.float32))
            g.create_dataset("states", data=np.asarray(demo["states"], np.float32))
            for key, value in demo["obs"].items():
                arr = np.asarray(value)
                kw = {"compression": "gzip", "compression_opts": 4} if arr.ndim == 4 else {}
                g.create_dataset(f"obs/{key}", data=arr, **kw)
            info = demo["datagen_info"]
            g.create_dataset("datagen_info/eef_pose", data=np.asarray(info["eef_pose"]))
            g.create_dataset("datagen_info/gripper_action", data=np.asarray(info["gripper_action"]))
            for name, pose in info["object_poses"].items():
                g.create_dataset(f"datagen_info/object_poses/{name}", data=np.asarray(pose))
            for name, sig in info["subtask_term_signals"].items():
                g.create_dataset(
                    f"datagen_info/subtask_term_signals/{name}", data=np.asarray(sig, np.int64)
                )
            for name, value in demo.get("skill_info", {}).items():
                g.create_dataset(f"skill_info/{name}", data=np.asarray(value))
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(env_args)
    os.replace(tmp, path)
    return path


def _require(group, key, where):
    if key not in group:
        raise DatasetError(f"{where}: missing '{key}'")
    return group[key]


def validate(path: str | pathlib.Path, task: str | None = None) -> dict:
    """Check layout and shapes (and, given `task`, that the file holds that task's demos);
    return env_args. Raises DatasetError naming the first problem."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory, not an HDF5 file")
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(
            f"{path}: not a readable HDF5 file (truncated or not HDF5?): {err}"
        ) from err
    with f:
        data = _require(f, "data", str(path))
        if "env_args" not in data.attrs:
            raise DatasetError(f"{path}: data.attrs has no 'env_args'")
        try:
            env_args = json.loads(data.attrs["env_args"])
        except json.JSONDecodeError as err:
            raise DatasetError(f"{path}: data.attrs['env_args'] is not JSON: {err}") from err
        for key in REQUIRED_ENV_ARGS:
            if key not in env_args:
                raise DatasetError(f"{path}: env_args lacks '{key}'")
        if task is not None and env_args["task"] != task:
            raise DatasetError(f"{path} holds demos of {env_args['task']!r}, not {task!r}")
        demos = [k for k in data if k.startswith("demo_")]
        if not demos:
            raise DatasetError(f"{path}: no demo_<k> groups under data/")
        for name in demos:
            g = data[name]
            where = f"{path}:data/{name}"
            n = int(g.attrs.get("num_samples", -1))
            actions = _require(g, "actions", where)
            if actions.ndim != 2 or actions.shape[1] != 7:
                raise DatasetError(f"{where}/actions: expected (T, 7), got {actions.shape}")
            if n != actions.shape[0]:
                raise DatasetError(
                    f"{where}: num_samples {n} but actions has {actions.shape[0]} rows"
                )

            def check_len(ds, label, where=where, n=n):
                if ds.shape[0] != n:
                    raise DatasetError(f"{where}/{label}: {ds.shape[0]} rows, expected {n}")

            check_len(_require(g, "states", where), "states")
            obs = _require(g, "obs", where)
            for key in obs:
                check_len(obs[key], f"obs/{key}")
                if key.endswith("_image") and (obs[key].ndim != 4 or obs[key].shape[-1] != 3):
                    raise DatasetError(
                        f"{where}/obs/{key}: expected (T, H, W, 3) images, got {obs[key].shape}"
                    )
            info = _require(g, "datagen_info", where)
            eef = _require(info, "eef_pose", where + "/datagen_info")
            check_len(eef, "datagen_info/eef_pose")
            if eef.shape[1:] != (4, 4):
                raise DatasetError(f"{where}/datagen_info/eef_pose: expected (T, 4, 4)")
            check_len(_require(info, "gripper_action", where), "datagen_info/gripper_action")
            for sub in ("object_poses", "subtask_term_signals"):
                for key, ds in _require(info, sub, where + "/datagen_info").items():
                    check_len(ds, f"datagen_info/{sub}/{key}")
            if "skill_info" in g:
                for key in ("phase", "stage"):
                    check_len(
                        _require(g["skill_info"], key, where + "/skill_info"), f"skill_info/{key}"
                    )
        return env_args


def demo_names(group) -> list[str]:
    """The `demo_<k>` keys of a robomimic `data` group, in numeric order."""
    return sorted((k for k in group if k.startswith("demo_")), key=lambda s: int(s[5:]))


def _load(group) -> dict:
    return {k: _load(v) if isinstance(v, h5py.Group) else v[()] for k, v in group.items()}


def iter_demos(path: str | pathlib.Path):
    """Validate, then yield `(name, demo)` one demo at a time (numpy arrays, the dict layout of
    `write_demos`): a file with camera images need not fit in memory."""
    validate(path)
    yield from _iter_valid(path)


def _iter_valid(path):
    with h5py.File(path, "r") as f:
        for name in demo_names(f["data"]):
            yield name, _load(f["data"][name])


def read_demos(path: str | pathlib.Path, task: str | None = None) -> tuple[list[dict], dict]:
    """Validate (`validate`, with `task`), then load every demo into numpy arrays (same dict
    layout as `write_demos`)."""
    env_args = validate(path, task)
    return [demo for _, demo in _iter_valid(path)], env_args
