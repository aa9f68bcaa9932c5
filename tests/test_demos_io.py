"""robomimic HDF5: round trip, clear errors for broken files, and CLI input errors."""

import json

import h5py
import numpy as np
import pytest

from rgen_jax.demos import __main__ as collect_cli
from rgen_jax.demos import hdf5

_T = 6


def _demo(rng, t=_T):
    return {
        "actions": rng.uniform(-1, 1, (t, 7)).astype(np.float32),
        "states": rng.normal(size=(t, 31)).astype(np.float32),
        "obs": {
            "robot0_eef_pos": rng.normal(size=(t, 3)).astype(np.float32),
            "agentview_image": rng.integers(0, 255, (t, 84, 84, 3), dtype=np.uint8),
            "robot0_eye_in_hand_image": rng.integers(0, 255, (t, 84, 84, 3), dtype=np.uint8),
        },
        "datagen_info": {
            "eef_pose": np.tile(np.eye(4), (t, 1, 1)),
            "object_poses": {"needle_obj": np.tile(np.eye(4), (t, 1, 1))},
            "gripper_action": rng.choice([-1.0, 1.0], (t, 1)),
            "subtask_term_signals": {"grasp_needle": (np.arange(t) > 2).astype(np.int64)},
        },
    }


_ENV_ARGS = {"task": "threading", "variant": "D0", "sim": {"timestep": 0.002}}


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    demos = [_demo(rng), _demo(rng, t=4)]
    path = hdf5.write_demos(tmp_path / "d.hdf5", demos, _ENV_ARGS)
    back, env_args = hdf5.read_demos(path)
    assert env_args == _ENV_ARGS
    assert len(back) == 2 and not (tmp_path / "d.hdf5.tmp").exists()
    for a, b in zip(demos, back, strict=True):
        np.testing.assert_array_equal(a["actions"], b["actions"])
        np.testing.assert_array_equal(a["obs"]["agentview_image"], b["obs"]["agentview_image"])
        np.testing.assert_array_equal(
            a["datagen_info"]["subtask_term_signals"]["grasp_needle"],
            b["datagen_info"]["subtask_term_signals"]["grasp_needle"],
        )
    with h5py.File(path) as f:
        assert f["data"].attrs["total"] == _T + 4
        assert f["data/demo_1"].attrs["num_samples"] == 4
    with pytest.raises(FileExistsError):
        hdf5.write_demos(path, demos, _ENV_ARGS)


def test_truncated_and_mislabelled_files_are_explained(tmp_path):
    rng = np.random.default_rng(1)
    path = hdf5.write_demos(tmp_path / "d.hdf5", [_demo(rng)], _ENV_ARGS)
    raw = path.read_bytes()
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(raw[: len(raw) // 3])
    with pytest.raises(hdf5.DatasetError, match="truncated"):
        hdf5.validate(cut)
    with pytest.raises(hdf5.DatasetError, match="no such file"):
        hdf5.validate(tmp_path / "nope.hdf5")

    def broken(edit):
        p = tmp_path / f"b{np.random.default_rng().integers(1 << 30)}.hdf5"
        p.write_bytes(raw)
        with h5py.File(p, "a") as f:
            edit(f)
        return p

    cases = {
        "missing 'actions'": lambda f: f.move("data/demo_0/actions", "data/demo_0/acts"),
        "obs/robot0_eef_pos: 5 rows, expected 6": lambda f: (
            f.__delitem__("data/demo_0/obs/robot0_eef_pos"),
            f.create_dataset("data/demo_0/obs/robot0_eef_pos", data=np.zeros((5, 3))),
        ),
        "env_args lacks 'variant'": lambda f: f["data"].attrs.__setitem__(
            "env_args", json.dumps({"task": "threading"})
        ),
        "num_samples 9": lambda f: f["data/demo_0"].attrs.__setitem__("num_samples", 9),
        "no demo_<k> groups": lambda f: f.move("data/demo_0", "data/episode_0"),
    }
    for message, edit in cases.items():
        with pytest.raises(hdf5.DatasetError, match=message.replace("(", r"\(")):
            hdf5.validate(broken(edit))


def test_collect_cli_rejects_bad_input_and_keeps_existing_output(tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    out.write_bytes(b"keep me")
    assert collect_cli.main(["--task", "threading", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert collect_cli.main(["--task", "sewing", "--out", str(tmp_path / "x.hdf5")]) == 2
    assert "unknown task 'sewing'" in capsys.readouterr().err
    assert (
        collect_cli.main(["--task", "coffee", "--variant", "D9", "--out", str(tmp_path / "y.hdf5")])
        == 2
    )
    assert "unknown variant 'D9'" in capsys.readouterr().err
    argv = ["--task", "coffee", "--num", "0", "--out", str(tmp_path / "z.hdf5")]
    assert collect_cli.main(argv) == 2
    assert "must be >= 1" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in ("x.hdf5", "y.hdf5", "z.hdf5"))
