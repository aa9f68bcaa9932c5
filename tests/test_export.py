"""Datasets in and out: LeRobot export round trip, robomimic / MimicGen import, bad input."""

import json

import h5py
import numpy as np
import pytest

import tasks
from rgen_jax.demos import annotate as annotate_cli
from rgen_jax.demos import hdf5, robomimic
from rgen_jax.export import __main__ as export_cli
from rgen_jax.export import lerobot
from rgen_jax.sim import render as render_lib

# robosuite's names of the Threading scene's joints, in the order a robosuite model would list
# them here: the arm and the fingers, then the tripod before the needle (the reverse of this
# scene), so that the import has to map the state vector by name.
ROBOSUITE_JOINTS = [*(f"robot0_joint{i}" for i in range(1, 8)), "gripper0_finger_joint1",
                    "gripper0_finger_joint2", "tripod_obj_joint0", "needle_obj_joint0"]  # fmt: skip
OURS = [*(f"joint{i}" for i in range(1, 8)), "finger_joint1", "finger_joint2", "tripod_joint",
        "needle_joint"]  # fmt: skip


def _model_file(model):
    """A robosuite-style MJCF listing the joints in ROBOSUITE_JOINTS' order (what the importer
    reads of robosuite's model_file: joint names and types)."""
    types = {0: "free", 2: "slide", 3: "hinge"}
    bodies = []
    for rs, ours in zip(ROBOSUITE_JOINTS, OURS, strict=True):
        jtype = types[int(model.jnt_type[model.joint(ours).id])]
        joint = (
            f'<freejoint name="{rs}"/>'
            if jtype == "free"
            else f'<joint name="{rs}" type="{jtype}"/>'
        )
        bodies.append(f'<body name="b_{rs}">{joint}</body>')
    return f"<mujoco><worldbody>{''.join(bodies)}</worldbody></mujoco>"


def _robosuite_states(model, states):
    """This scene's [qpos, qvel] rows as robosuite's [time, qpos, qvel], ROBOSUITE_JOINTS' order."""
    q, v = states[:, : model.nq], states[:, model.nq :]
    qs, vs = [], []
    for ours in OURS:
        j = model.joint(ours)
        nq, nv = {0: (7, 6), 2: (1, 1), 3: (1, 1)}[int(model.jnt_type[j.id])]
        qs.append(q[:, model.jnt_qposadr[j.id] : model.jnt_qposadr[j.id] + nq])
        vs.append(v[:, model.jnt_dofadr[j.id] : model.jnt_dofadr[j.id] + nv])
    time = 0.05 * np.arange(len(states))[:, None]
    return np.concatenate([time, *qs, *vs], axis=1)


def write_mimicgen_file(path, demos, model, env_name="Threading_D0"):
    """Demos of this project written in MimicGen's source-demo layout: robosuite's env_args,
    states and model_file, MimicGen's datagen_info names (needle, tripod, grasp, target_pose),
    the robomimic train mask."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": env_name, "type": 1, "env_kwargs": {"control_freq": 20}}
        )
        for k, d in enumerate(demos):
            g = data.create_group(f"demo_{k}")
            g.attrs["num_samples"] = len(d["actions"])
            g.attrs["model_file"] = _model_file(model)
            g.create_dataset("actions", data=d["actions"])
            g.create_dataset("states", data=_robosuite_states(model, d["states"]))
            for key, value in d["obs"].items():
                g.create_dataset(f"obs/{key}", data=value)
            info = d["datagen_info"]
            g.create_dataset("datagen_info/eef_pose", data=info["eef_pose"])
            g.create_dataset("datagen_info/target_pose", data=info["eef_pose"])
            g.create_dataset("datagen_info/gripper_action", data=info["gripper_action"])
            for mg, ours in (("needle", "needle_obj"), ("tripod", "tripod_obj")):
                g.create_dataset(f"datagen_info/object_poses/{mg}", data=info["object_poses"][ours])
            g.create_dataset("datagen_info/subtask_term_signals/grasp",
                             data=info["subtask_term_signals"]["grasp_needle"])  # fmt: skip
        f.create_dataset("mask/train", data=[f"demo_{k}".encode() for k in range(len(demos))])


@pytest.fixture(scope="module")
def source_demos(threading_d0_source):
    return hdf5.read_demos(threading_d0_source)[0]


def test_joint_names_of_robosuite_map_onto_the_scene():
    assert robomimic.normalise_joint("needle_obj_joint0") == robomimic.normalise_joint(
        "needle_joint"
    )
    assert robomimic.normalise_joint("robot0_joint3") == "joint3"
    assert robomimic.normalise_joint("gripper0_finger_joint2") == "fingerjoint2"
    assert robomimic.normalise_joint("SquareNut_joint0") == robomimic.normalise_joint(
        "square_nut_joint"
    )
    model = tasks.make("threading", "D0").model
    qi, vi, n = robomimic.state_map(model, robomimic.joint_layout_from_xml(_model_file(model)))
    assert n == model.nq + model.nv
    row = np.arange(model.nq + model.nv, dtype=float)[None]
    mapped = _robosuite_states(model, row)[0, 1:]
    np.testing.assert_array_equal(np.concatenate([mapped[qi], mapped[vi]]), row[0])
    # MimicGen's Coffee joints (the lid's hinge named by the task's alias), one extra skipped.
    coffee = tasks.make("coffee", "D0").model
    names = [*ROBOSUITE_JOINTS[:9], "coffee_machine_joint0", "coffee_machine_lid_main_joint0",
             "coffee_pod_joint0", "cup_joint0"]  # fmt: skip
    types = ["hinge"] * 7 + ["slide"] * 2 + ["free", "hinge", "free", "hinge"]
    qi, vi, n = robomimic.state_map(coffee, list(zip(names, types, strict=True)),
                                    tasks.make("coffee", "D0").robosuite_joints)  # fmt: skip
    assert n == coffee.nq + coffee.nv + 2 and len(set(qi)) == coffee.nq
    # A file whose model lacks one of the scene's joints is refused, naming it.
    layout = robomimic.joint_layout_from_xml(_model_file(model))[:-1]
    with pytest.raises(robomimic.DatasetError, match="needle_joint"):
        robomimic.state_map(model, layout)


@pytest.mark.slow
def test_mimicgen_layout_import_recomputes_the_signals_and_replays_the_outcome(
    source_demos, tmp_path, capsys
):
    src = tmp_path / "mimicgen.hdf5"
    model = tasks.make("threading", "D0").model
    write_mimicgen_file(src, source_demos, model)
    out = tmp_path / "imported.hdf5"
    assert annotate_cli.main(["--task", "threading", "--source", str(src), "--out", str(out),
                              "--batch", "4"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["demos"] == 2 and summary["variant"] == "D0"
    report = json.loads((tmp_path / "imported.report.json").read_text())
    for entry in report["demos"]:
        # The scripted demos succeed after their last action, in the set states and open loop.
        assert entry["recorded_success"] and entry["replay_success"] and entry["reproduced"]
        assert entry["one_step_object_err_max_m"] < 1e-4
        info = entry["recorded_datagen_info"]
        assert info["signal_agreement"] == {"grasp": 1.0}
        assert info["eef_pos_err_max_m"] < 1e-5
        assert max(info["object_pos_err_max_m"].values()) < 1e-5
    demos, env_args = hdf5.read_demos(out)
    assert env_args["task"] == "threading" and env_args["variant"] == "D0"
    for ours, imported in zip(source_demos, demos, strict=True):
        np.testing.assert_allclose(imported["states"], ours["states"], atol=1e-6)
        np.testing.assert_array_equal(imported["actions"], ours["actions"])
        for name, sig in ours["datagen_info"]["subtask_term_signals"].items():
            np.testing.assert_array_equal(
                imported["datagen_info"]["subtask_term_signals"][name], sig
            )
        for key in ("robot0_eef_pos", "object"):
            np.testing.assert_allclose(imported["obs"][key], ours["obs"][key], atol=1e-5)


def test_import_refuses_bad_files_and_writes_nothing(source_demos, tmp_path, capsys):
    model = tasks.make("threading", "D0").model
    coffee = tmp_path / "coffee.hdf5"
    write_mimicgen_file(coffee, source_demos[:1], model, env_name="Coffee_D0")
    no_states = tmp_path / "no_states.hdf5"
    write_mimicgen_file(no_states, source_demos[:1], model)
    with h5py.File(no_states, "a") as f:
        del f["data/demo_0/states"]
    short = tmp_path / "short.hdf5"
    write_mimicgen_file(short, source_demos[:1], model)
    with h5py.File(short, "a") as f:
        states = f["data/demo_0/states"][()]
        del f["data/demo_0/states"]
        f["data/demo_0/states"] = states[:-3]
    for path, message in ((coffee, "of 'Coffee_D0', not of task 'threading'"),
                          (no_states, "missing 'states'"), (short, "disagree in length"),
                          (tmp_path / "absent.hdf5", "no such file")):  # fmt: skip
        out = tmp_path / f"{path.stem}_out.hdf5"
        assert annotate_cli.main(["--task", "threading", "--source", str(path),
                                  "--out", str(out)]) == 2  # fmt: skip
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err, err
        assert not out.exists() and not out.with_name(out.stem + ".report.json").exists()


@pytest.mark.slow
def test_lerobot_export_round_trips_tables_meta_and_frames(
    threading_d0_source, source_demos, tmp_path, capsys
):
    out = tmp_path / "lerobot"
    assert export_cli.main(["lerobot", "--dataset", str(threading_d0_source), "--out", str(out),
                            "--cameras", "agentview"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    lengths = [len(d["actions"]) for d in source_demos]
    assert summary["episodes"] == 2 and summary["frames"] == sum(lengths)
    assert summary["rendered"] == ["agentview"]
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["fps"] == 20
    assert info["total_episodes"] == 2 and info["total_frames"] == sum(lengths)
    assert info["total_videos"] == 2 and info["splits"] == {"train": "0:2"}
    feats = info["features"]
    assert feats["action"]["shape"] == [7] and feats["observation.state"]["shape"] == [9]
    assert feats["observation.images.agentview"]["shape"] == [84, 84, 3]
    assert feats["observation.images.agentview"]["dtype"] == "video"
    episodes = [
        json.loads(line)
        for line in (out / "meta" / "episodes.jsonl").read_text().split("\n")
        if line
    ]
    assert [e["length"] for e in episodes] == lengths
    tasks_meta = json.loads((out / "meta" / "tasks.jsonl").read_text())
    assert tasks_meta == {"task_index": 0, "task": tasks.make("threading", "D0").instruction}
    stats = [
        json.loads(line)
        for line in (out / "meta" / "episodes_stats.jsonl").read_text().split("\n")
        if line
    ]
    assert len(stats) == 2

    env = tasks.make("threading", "D0").make_env()  # the task's cameras, agentview among them
    rendered = render_lib.StateRenderer(env, chunk=64)
    start = 0
    for k, demo in enumerate(source_demos):
        ep = lerobot.read_episode(out, k)
        cols, n = ep["columns"], lengths[k]
        np.testing.assert_array_equal(cols["action"], demo["actions"])
        np.testing.assert_array_equal(cols["observation.sim_state"], demo["states"])
        proprio = np.concatenate([demo["obs"][key] for key, _ in lerobot.PROPRIO], axis=1)
        np.testing.assert_array_equal(cols["observation.state"], proprio)
        np.testing.assert_array_equal(cols["observation.environment_state"], demo["obs"]["object"])
        np.testing.assert_array_equal(cols["frame_index"], np.arange(n))
        np.testing.assert_array_equal(cols["index"], start + np.arange(n))
        np.testing.assert_allclose(cols["timestamp"], np.arange(n) / 20, atol=1e-6)
        assert (cols["episode_index"] == k).all() and (cols["task_index"] == 0).all()
        # Success after the last action only (the demo is cut at its first success).
        assert cols["next.done"][-1] and not cols["next.done"][:-1].any()
        assert cols["next.success"][-1]
        np.testing.assert_array_equal(stats[k]["stats"]["action"]["max"], demo["actions"].max(0))
        frames = ep["videos"]["observation.images.agentview"]
        assert frames.shape == (n, 84, 84, 3)
        err = np.abs(frames.astype(int) - rendered(demo["states"])["agentview"].astype(int))
        assert err.mean() < 4.0  # H.264 at crf 18 with 4:2:0 chroma: edges differ most
        start += n

    # An existing output is kept; an output over the dataset is refused.
    assert export_cli.main(["lerobot", "--dataset", str(threading_d0_source),
                            "--out", str(out)]) == 2  # fmt: skip
    assert "exists" in capsys.readouterr().err
    assert (out / "meta" / "info.json").exists()


def test_export_refuses_bad_files_and_writes_nothing(threading_d0_source, tmp_path, capsys):
    demos, env_args = hdf5.read_demos(threading_d0_source)
    no_key, short = tmp_path / "no_key.hdf5", tmp_path / "short.hdf5"
    for path in (no_key, short):
        hdf5.write_demos(path, demos[:1], env_args)
    with h5py.File(no_key, "a") as f:
        del f["data/demo_0/obs/robot0_eef_pos"]
    with h5py.File(short, "a") as f:
        actions = f["data/demo_0/actions"][()]
        del f["data/demo_0/actions"]
        f["data/demo_0/actions"] = actions[:-2]
    out = tmp_path / "out"
    for path, message, extra in (
        (no_key, "missing 'obs/robot0_eef_pos'", []),
        (short, "num_samples", []),
        (tmp_path / "nope.hdf5", "no such file", []),
        (threading_d0_source, "scene has no camera 'nocam'", ["--cameras", "nocam"]),
        (threading_d0_source, "video encoder 'nope' is not", ["--codec", "nope"]),
    ):
        assert export_cli.main(["lerobot", "--dataset", str(path), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err, err
        assert not out.exists() and not (tmp_path / "out.tmp").exists()
    with pytest.raises(SystemExit):
        export_cli.main(["lerobot", "--dataset", str(short), "--out", str(out), "--crf", "70"])
    assert "--crf must be within 0-51" in capsys.readouterr().err


def test_export_takes_the_files_own_images(threading_d0_source, tmp_path, capsys):
    demos, env_args = hdf5.read_demos(threading_d0_source)
    demo = demos[0]
    n = len(demo["actions"])
    # Smooth frames (a colour ramp over time) that H.264 keeps within a level or two.
    ramp = np.linspace(0, 255, n)[:, None, None, None]
    frames = np.broadcast_to(ramp * np.array([1.0, 0.5, 0.25]), (n, 84, 84, 3)).astype(np.uint8)
    demo["obs"]["agentview_image"] = frames
    stored = tmp_path / "with_images.hdf5"
    hdf5.write_demos(stored, [demo], {**env_args, "cameras": ["agentview"]})
    out = tmp_path / "lerobot"
    assert export_cli.main(["lerobot", "--dataset", str(stored), "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cameras"] == ["agentview"] and summary["rendered"] == []
    decoded = lerobot.read_episode(out, 0)["videos"]["observation.images.agentview"]
    assert decoded.shape == frames.shape
    assert np.abs(decoded.astype(int) - frames.astype(int)).max() <= 3
