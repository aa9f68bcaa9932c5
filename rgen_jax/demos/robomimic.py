"""Existing robomimic / MimicGen HDF5 demos of one of the tasks, brought into this project's format.

A file in robomimic's layout (MimicGen's released source demos, one's own teleoperated demos)
holds per demo `actions` (T, 7) OSC_POSE actions and `states`: robosuite's flattened simulator
state, `[time, qpos, qvel]` (1 + nq + nv), or this project's `[qpos, qvel]`. When the demo
carries robosuite's `model_file` (its MJCF), the qpos / qvel entries are matched to this scene's
joints by name (robosuite's `robot0_` / `gripper0_` prefixes and `_joint0` / `_obj` suffixes
dropped, as this scene's `_joint`; so `needle_obj_joint0` is `needle_joint`); otherwise the
layout must be this scene's.

`annotate` replays every demo in the MJX scene in one compiled program, two ways at once:
  - state replay: each recorded state set in the scene (kinematics and contacts) gives this
    project's datagen_info (object and eef poses, subtask signals, `hdf5.record_step`) and
    observations; one physics step from it with the recorded action gives the recorded outcome
    (task success after the last action) and the one-step prediction error of MJX;
  - open-loop replay: the recorded actions from the first state, as a policy would act: whether
    MJX reproduces the recorded outcome, and how far the objects drift.
It writes the demos in this project's layout (recomputed datagen_info and low-dimensional obs,
the file's images copied) and a per-demo report (`<out>.report.json`), and compares the
recomputed signals and poses with the file's own datagen_info where it has one (MimicGen's names
mapped by `Task.mimicgen_objects` / `mimicgen_signals`).
"""

import dataclasses
import json
import pathlib
import re
import time
import xml.etree.ElementTree as ET

import h5py
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from rgen_jax.demos import hdf5
from rgen_jax.sim.wrappers import batched_scan

DatasetError = hdf5.DatasetError
_SIZES = {"free": (7, 6), "ball": (4, 3), "slide": (1, 1), "hinge": (1, 1)}


def normalise_joint(name: str) -> str:
    """A joint name without robosuite's prefixes and suffixes, lower case, no underscores."""
    name = re.sub(r"^(robot\d+_|gripper\d+_|mount\d+_)", "", name.lower())
    name = re.sub(r"_joint0?$", "", name)
    name = re.sub(r"_obj$", "", name)
    return name.replace("_", "")


def joint_layout_from_xml(xml: str) -> list[tuple[str, str]]:
    """(name, type) of every joint of an MJCF, in MuJoCo's order (document order of the bodies).

    Joint defaults of classes are not resolved: a joint without `type` is a hinge, as in
    robosuite's models."""
    root = ET.fromstring(xml)
    world = root.find("worldbody")
    if world is None:
        raise DatasetError("model_file has no <worldbody>")
    joints = []
    for el in world.iter():
        if el.tag == "freejoint":
            joints.append((el.get("name", ""), "free"))
        elif el.tag == "joint":
            joints.append((el.get("name", ""), el.get("type", "hinge")))
    return joints


def state_map(model: mujoco.MjModel, file_joints: list[tuple[str, str]], aliases=None):
    """Index arrays (qpos_idx, qvel_idx) into a file's `[qpos, qvel]` giving this model's qpos and
    qvel, and the file's vector width, matching joints by `normalise_joint` (a file joint named
    in `aliases` as this scene's joint of that name). The file's other joints are skipped.
    Raises DatasetError naming the scene's joints the file lacks."""
    aliases = aliases or {}
    adr_q, adr_v, where = 0, 0, {}
    for name, jtype in file_joints:
        if jtype not in _SIZES:
            raise DatasetError(f"model_file: joint '{name}' has unknown type '{jtype}'")
        nq, nv = _SIZES[jtype]
        key = normalise_joint(aliases.get(name, name))
        if key in where:
            raise DatasetError(f"model_file: joints '{where[key][3]}' and '{name}' have one name")
        where[key] = (adr_q, adr_v, jtype, name)
        adr_q, adr_v = adr_q + nq, adr_v + nv
    types = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}
    qpos_idx, qvel_idx, missing = np.zeros(model.nq, int), np.zeros(model.nv, int), []
    for j in range(model.njnt):
        ours = model.joint(j).name
        key = normalise_joint(ours)
        if key not in where:
            missing.append(ours)
            continue
        fq, fv, ftype, fname = where[key]
        jtype = types[int(model.jnt_type[j])]
        if ftype != jtype:
            raise DatasetError(f"model_file: joint '{fname}' is {ftype}, this scene's '{ours}' "
                               f"is {jtype}")  # fmt: skip
        nq, nv = _SIZES[jtype]
        q0, v0 = model.jnt_qposadr[j], model.jnt_dofadr[j]
        qpos_idx[q0 : q0 + nq] = np.arange(fq, fq + nq)
        qvel_idx[v0 : v0 + nv] = adr_q + np.arange(fv, fv + nv)
    if missing:
        raise DatasetError(f"model_file has no joint for this scene's {missing} (its joints: "
                           f"{[n for n, _ in file_joints]})")  # fmt: skip
    return qpos_idx, qvel_idx, adr_q + adr_v


@dataclasses.dataclass
class Demo:
    """One demo of a foreign file: states in this scene's `[qpos, qvel]` layout."""

    name: str
    actions: np.ndarray
    states: np.ndarray
    images: dict
    datagen_info: dict | None


def _task_of(env_args: dict, path) -> tuple[str | None, str | None]:
    """(robomimic env name, variant) of a file's env_args: robomimic's env_name ("Threading_D0")
    or this project's task / variant."""
    if "env_name" in env_args:
        base, _, variant = str(env_args["env_name"]).rpartition("_")
        if re.fullmatch(r"D\d", variant):
            return base, variant
        return str(env_args["env_name"]), None
    if "task" in env_args:
        return None, env_args.get("variant")
    raise DatasetError(f"{path}: env_args has neither 'env_name' (robomimic) nor 'task'")


def read_foreign(path: str | pathlib.Path, task) -> tuple[list[Demo], dict]:
    """Read and check a robomimic-layout file of `task`; returns (demos, env_args).

    Raises DatasetError naming the first problem: no file, not HDF5, missing keys, lengths that
    disagree, a state width this scene cannot read, a file of another task."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(f"{path}: not a readable HDF5 file: {err}") from err
    model = task.model
    width = model.nq + model.nv
    with f:
        if "data" not in f:
            raise DatasetError(f"{path}: missing 'data'")
        data = f["data"]
        try:
            env_args = json.loads(data.attrs["env_args"]) if "env_args" in data.attrs else {}
        except json.JSONDecodeError as err:
            raise DatasetError(f"{path}: data.attrs['env_args'] is not JSON: {err}") from err
        env_name, _ = _task_of(env_args, path) if env_args else (None, None)
        if env_args.get("task", task.name) != task.name or (
            env_name is not None and env_name != task.robomimic_env
        ):
            theirs = env_args.get("task") or env_args.get("env_name")
            raise DatasetError(f"{path}: a demo file of '{theirs}', not of task '{task.name}' "
                               f"('{task.robomimic_env}')")  # fmt: skip
        names = hdf5.demo_names(data)
        if not names:
            raise DatasetError(f"{path}: no demo_<k> groups under data/")
        demos = []
        for name in names:
            g, where = data[name], f"{path}:data/{name}"
            for key in ("actions", "states"):
                if key not in g:
                    raise DatasetError(f"{where}: missing '{key}'")
            actions, states = np.asarray(g["actions"], np.float32), np.asarray(g["states"])
            if actions.ndim != 2 or actions.shape[1] != 7 or len(actions) == 0:
                raise DatasetError(f"{where}/actions: expected (T, 7), got {actions.shape}")
            if states.ndim != 2 or len(states) != len(actions):
                raise DatasetError(f"{where}: states {states.shape} and actions {actions.shape} "
                                   "disagree in length")  # fmt: skip
            if "model_file" in g.attrs:
                layout = joint_layout_from_xml(g.attrs["model_file"])
                qi, vi, n = state_map(model, layout, task.robosuite_joints)
                if states.shape[1] not in (n, n + 1):
                    raise DatasetError(f"{where}/states: {states.shape[1]} columns, its model_file "
                                       f"has {n} (qpos, qvel) entries")  # fmt: skip
                flat = states[:, states.shape[1] - n :]
                states = np.concatenate([flat[:, qi], flat[:, vi]], axis=1)
            elif states.shape[1] == width + 1:
                states = states[:, 1:]  # robosuite's leading simulation time
            elif states.shape[1] != width:
                raise DatasetError(f"{where}/states: {states.shape[1]} columns; this scene needs "
                                   f"{width} (qpos, qvel) or {width + 1} (time first), or a "
                                   "model_file to map them")  # fmt: skip
            images = {}
            if "obs" in g:
                for key in g["obs"]:
                    if key.endswith("_image"):
                        if len(g["obs"][key]) != len(actions):
                            raise DatasetError(f"{where}/obs/{key}: {len(g['obs'][key])} rows, "
                                               f"expected {len(actions)}")  # fmt: skip
                        images[key] = np.asarray(g["obs"][key])
            info = None
            if "datagen_info" in g:
                info = {k: _load(v) for k, v in g["datagen_info"].items()}
                for key, value in _flat(info):
                    if len(value) != len(actions):
                        raise DatasetError(f"{where}/datagen_info/{key}: {len(value)} rows, "
                                           f"expected {len(actions)}")  # fmt: skip
            demos.append(Demo(name, actions, states.astype(np.float32), images, info))
    return demos, env_args


def _load(v):
    return {k: _load(x) for k, x in v.items()} if isinstance(v, h5py.Group) else v[()]


def _flat(tree, prefix=""):
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", v


def make_replay_fn(task, env):
    """jit over demos of one scan over steps (`batched_scan`): `(states (B, T, nq+nv),
    actions (B, T, 7), open_loop (B,)) -> (records of the set states, success after each step,
    object positions after each step (B, T, n_obj, 3), unstable)`. A row with `open_loop`
    steps from its own previous state (from the first recorded state on); otherwise from each
    recorded state."""
    nq = env.mj_model.nq

    def set_state(s, q_init):
        return env.state_at(s[:nq], s[nq:], q_init=q_init)

    def body(carry, x):
        state, q_init, open_loop = carry
        s, a = x
        recorded = set_state(s, q_init)
        record = hdf5.record_step(task, env, recorded, a)
        # A state resets the simulator, not what the actions so far left in the controller
        # (the gripper's ramp) and the solver's warm start: both carry over.
        data = recorded.data.replace(qacc_warmstart=state.data.qacc_warmstart)
        teacher = recorded.replace(data=data, ctrl=state.ctrl)
        start = jax.tree.map(lambda c, r: jnp.where(open_loop, c, r), state, teacher)
        nxt = env.step(start, a)
        obj = env.object_poses(nxt.data)[0]
        return (nxt, q_init, open_loop), (record, nxt.info["success"], obj, nxt.info["unstable"])

    def first(states, open_loop):
        q_init = states[0, :nq][env.robot.arm_qpos]
        return set_state(states[0], q_init), q_init, open_loop

    def episodes(states, actions, open_loop):
        carry = jax.vmap(first)(states, open_loop)
        return batched_scan(body, carry, (states, actions), xs_batched=True)[1]

    return jax.jit(episodes)


def _compare(recorded: dict, ours: dict, task) -> dict:
    """Agreement of a file's datagen_info with the recomputed one (names mapped from MimicGen's)."""
    out = {}
    if "eef_pose" in recorded:
        out["eef_pos_err_max_m"] = float(np.abs(recorded["eef_pose"][:, :3, 3]
                                                - ours["eef_pose"][:, :3, 3]).max())  # fmt: skip
    poses = recorded.get("object_poses", {})
    errs = {}
    for name, pose in poses.items():
        mine = task.mimicgen_objects.get(name, name)
        if mine in ours["object_poses"]:
            errs[name] = float(np.abs(pose[:, :3, 3] - ours["object_poses"][mine][:, :3, 3]).max())
    if errs:
        out["object_pos_err_max_m"] = errs
    agree = {}
    for name, sig in recorded.get("subtask_term_signals", {}).items():
        mine = task.mimicgen_signals.get(name, name)
        if mine in ours["subtask_term_signals"]:
            theirs = np.asarray(sig).astype(bool)
            agree[name] = float(np.mean(theirs == ours["subtask_term_signals"][mine].astype(bool)))
    if agree:
        out["signal_agreement"] = agree
    return out


def annotate(
    task_name: str,
    source: str | pathlib.Path,
    out: str | pathlib.Path,
    *,
    variant: str | None = None,
    batch: int = 16,
    overwrite: bool = False,
    log=print,
) -> dict:
    """Replay `source` (robomimic / MimicGen layout) in task `task_name`'s MJX scene and write its
    demos in this project's layout to `out`, the per-demo report to `<out>.report.json`; returns
    the report. Bad input raises DatasetError / ValueError / FileExistsError before anything is
    written."""
    import tasks as task_registry  # noqa: PLC0415 (by name: the task registry)
    from rgen_jax.sim import EnvConfig  # noqa: PLC0415
    from rgen_jax.sim import render as render_lib  # noqa: PLC0415

    t0 = time.perf_counter()
    source, out = pathlib.Path(source), pathlib.Path(out)
    report_path = out.with_name(out.stem + ".report.json")
    if source.resolve() == out.resolve():
        raise ValueError(f"--out {out} is the source file")
    for p in (out, report_path):
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; pass overwrite=True (--overwrite) to replace it")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    probe = task_registry.make(task_name, "D0" if variant is None else variant)
    demos, env_args = read_foreign(source, probe)
    variant = variant or (_task_of(env_args, source)[1] if env_args else None) or "D0"
    cfg = EnvConfig(horizon=probe.horizon, cameras=(), terminate_on_success=False)
    task = task_registry.make(task_name, variant, env_config=cfg)
    env = task.make_env()
    replay = make_replay_fn(task, env)
    # One program: every demo padded to the longest (the padding repeats the last state with a
    # zero action and is cut off after), batches padded to `batch` rows.
    horizon = max(len(d.actions) for d in demos)
    rows = [(d, False) for d in demos] + [(d, True) for d in demos]
    results = []
    for i in range(0, len(rows), batch):
        part = rows[i : i + batch]
        part = part + [part[-1]] * (batch - len(part))
        s = np.stack([_pad(d.states, horizon, edge=True) for d, _ in part])
        a = np.stack([_pad(d.actions, horizon, edge=False) for d, _ in part])
        res = jax.device_get(replay(s, a, np.array([o for _, o in part])))
        results += [jax.tree.map(lambda x, j=j: np.asarray(x[j]), res)
                    for j in range(len(rows[i : i + batch]))]  # fmt: skip
        if log is not None:
            log(f"[annotate] replayed {min(i + batch, len(rows))}/{len(rows)} rows "
                f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    per_demo, written = [], []
    for k, d in enumerate(demos):
        n = len(d.actions)
        (rec, succ, obj, unst), (_, succ_ol, obj_ol, unst_ol) = results[k], results[len(demos) + k]
        rec = jax.tree.map(lambda x, n=n: x[:n], rec)
        # Recorded object positions: the set states' (the record's object poses, this scene's).
        recorded_obj = np.stack([rec["datagen_info"]["object_poses"][b][:, :3, 3]
                                 for b in env.object_names], axis=1)  # fmt: skip
        one_step = np.linalg.norm(obj[: n - 1] - recorded_obj[1:], axis=-1) if n > 1 else None
        drift = np.linalg.norm(obj_ol[: n - 1] - recorded_obj[1:], axis=-1) if n > 1 else None
        recorded_success = bool(succ[:n].any())
        replay_success = bool(succ_ol[:n].any())
        entry = {
            "demo": d.name,
            "steps": n,
            "recorded_success": recorded_success,
            "replay_success": replay_success,
            "reproduced": recorded_success == replay_success,
            "unstable": bool(unst[:n].any() or unst_ol[:n].any()),
            "one_step_object_err_max_m": None if one_step is None else float(one_step.max()),
            "open_loop_object_err_final_m": None if drift is None else float(drift[-1].max()),
        }
        if d.datagen_info is not None:
            entry["recorded_datagen_info"] = _compare(d.datagen_info, rec["datagen_info"], task)
        per_demo.append(entry)
        demo = {"actions": d.actions, "states": d.states, "obs": {**rec["obs"], **d.images},
                "datagen_info": rec["datagen_info"]}  # fmt: skip
        written.append(demo)
    cameras = sorted(k[: -len("_image")] for k in demos[0].images)
    size = next(iter(demos[0].images.values())).shape[1:3] if demos[0].images else (84, 84)
    summary = {
        "source": str(source),
        "task": task.name,
        "variant": variant,
        "demos": len(demos),
        "recorded_success": sum(e["recorded_success"] for e in per_demo),
        "replay_success": sum(e["replay_success"] for e in per_demo),
        "reproduced": sum(e["reproduced"] for e in per_demo),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    render = render_lib.RenderConfig(height=int(size[0]), width=int(size[1]))
    out_args = {
        **hdf5.scene_args(task, dataclasses.replace(cfg, cameras=tuple(cameras), render=render)),
        "imported": {**summary, "source_env_args": env_args},
    }
    hdf5.write_demos(out, written, out_args, overwrite=overwrite)
    report = {"summary": summary, "demos": per_demo}
    report_path.write_text(json.dumps(report, indent=2))
    return report


def _pad(x: np.ndarray, n: int, edge: bool) -> np.ndarray:
    pad = n - len(x)
    if pad == 0:
        return x
    fill = np.repeat(x[-1:], pad, axis=0) if edge else np.zeros((pad, *x.shape[1:]), x.dtype)
    return np.concatenate([x, fill])
