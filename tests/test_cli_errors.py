"""Every command's bad paths: one `error:` line naming the path and the problem, exit 2, and
nothing created or changed (the working folder's tree compared before and after).

Each case runs the command in a subprocess from a scratch folder that holds the inputs below;
a new command joins `CASES`."""

import json
import os
import pathlib
import subprocess
import sys

import h5py
import numpy as np
import pytest

from rgen_jax.demos import hdf5

ROOT = pathlib.Path(__file__).resolve().parent.parent
TRAIN = [sys.executable, str(ROOT / "train.py")]
EVALUATE = [sys.executable, str(ROOT / "evaluate.py")]
DATAGEN = [sys.executable, "-m", "rgen_jax.datagen"]
EXPORT = [sys.executable, "-m", "rgen_jax.export", "lerobot"]
DEMOS = [sys.executable, "-m", "rgen_jax.demos"]
ANNOTATE = [sys.executable, "-m", "rgen_jax.demos.annotate"]
EXPERIMENTS = [sys.executable, "-m", "rgen_jax.experiments"]
SCRIPTS = ROOT / "scripts"

# (id, argv, words the error line must hold). Inputs in the scratch folder: notes.txt (not
# HDF5), afile (a regular file), adir/ (an empty folder), coffee.hdf5 (a valid file of another
# task), layout.hdf5 (HDF5 of another layout), made.hdf5 (an existing output), run_other/ (a run
# directory made with other settings). Unreadable and unwritable paths are left out: the tests
# may run as root, who reads and writes everything; a path under a file stands in for a write
# that fails.
CASES = [
    ("train-source-missing", [*TRAIN, "--task", "threading", "--source", "missing.hdf5",
                              "--run", "R"], ["missing.hdf5", "no such file"]),
    ("train-source-not-hdf5", [*TRAIN, "--task", "threading", "--source", "notes.txt",
                               "--run", "R"], ["notes.txt", "not a readable HDF5 file"]),
    ("train-source-a-folder", [*TRAIN, "--task", "threading", "--source", "adir",
                               "--run", "R"], ["adir", "is a directory"]),
    ("train-source-other-task", [*TRAIN, "--task", "threading", "--source", "coffee.hdf5",
                                 "--run", "R"], ["coffee.hdf5", "demos of 'coffee'"]),
    ("train-run-a-file", [*TRAIN, "--task", "threading", "--run", "afile"],
     ["afile", "not a directory"]),
    ("train-run-other-settings", [*TRAIN, "--task", "threading", "--preset", "smoke",
                                  "--run", "run_other"], ["run_other", "other settings"]),
    ("train-source-other-layout", [*TRAIN, "--task", "threading", "--source", "layout.hdf5",
                                   "--run", "R"], ["layout.hdf5", "missing 'data'"]),
    ("train-unknown-task", [*TRAIN, "--task", "sewing", "--run", "R"], ["sewing"]),
    ("evaluate-run-missing", [*EVALUATE, "--run", "R"], ["R", "not a run directory"]),
    ("evaluate-run-a-file", [*EVALUATE, "--run", "afile"], ["afile", "not a run directory"]),
    ("datagen-source-missing", [*DATAGEN, "--task", "threading", "--source", "missing.hdf5",
                                "--out", "g.hdf5"], ["missing.hdf5", "no such file"]),
    ("datagen-source-not-hdf5", [*DATAGEN, "--task", "threading", "--source", "notes.txt",
                                 "--out", "g.hdf5"], ["notes.txt", "not a readable HDF5"]),
    ("datagen-source-other-task", [*DATAGEN, "--task", "threading", "--source", "coffee.hdf5",
                                   "--out", "g.hdf5"], ["coffee.hdf5", "demos of 'coffee'"]),
    ("datagen-output-exists", [*DATAGEN, "--task", "coffee", "--source", "coffee.hdf5",
                               "--out", "made.hdf5"], ["made.hdf5", "exists"]),
    ("datagen-source-other-layout", [*DATAGEN, "--task", "threading", "--source", "layout.hdf5",
                                     "--out", "g.hdf5"], ["layout.hdf5", "missing 'data'"]),
    ("export-dataset-missing", [*EXPORT, "--dataset", "missing.hdf5", "--out", "L"],
     ["missing.hdf5", "no such file"]),
    ("export-dataset-not-hdf5", [*EXPORT, "--dataset", "notes.txt", "--out", "L"],
     ["notes.txt", "not a readable HDF5"]),
    ("demos-output-exists", [*DEMOS, "--task", "threading", "--out", "made.hdf5"],
     ["made.hdf5", "exists"]),
    ("annotate-source-missing", [*ANNOTATE, "--task", "threading", "--source", "missing.hdf5"],
     ["missing.hdf5", "no such file"]),
    ("experiments-run-missing", [*EXPERIMENTS, "skill_gain", "--run", "R"],
     ["R", "run directory"]),
    ("train-run-under-a-file", [*TRAIN, "--task", "threading", "--run", "afile/R"],
     ["afile/R", "Not a directory"]),
    ("demos-output-under-a-file", [*DEMOS, "--task", "threading", "--out", "afile/d.hdf5"],
     ["afile", "not a directory"]),
    ("export-output-a-file", [*EXPORT, "--dataset", "coffee.hdf5", "--out", "afile"],
     ["afile"]),
    ("view-scene-demo-missing", [sys.executable, str(SCRIPTS / "view_scene.py"), "threading",
                                 "--demo", "missing.hdf5"], ["missing.hdf5", "no such file"]),
    ("demo-gif-output-under-a-file", [sys.executable, str(SCRIPTS / "demo_gif.py"), "--task",
                                      "threading", "--out", "afile/x.gif"],
     ["afile", "not a directory"]),
    ("render-scene-missing-mjcf", [sys.executable, str(SCRIPTS / "render_scene.py"),
                                   "missing.xml", "--out", "img"], ["missing.xml", "no such file"]),
    ("render-scene-output-a-file", [sys.executable, str(SCRIPTS / "render_scene.py"),
                                    "threading", "--out", "afile"], ["afile", "not a directory"]),
]  # fmt: skip


def _tree(root: pathlib.Path) -> dict:
    """Every file and folder under `root` with its size and modification time."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.stat()
        out[str(p.relative_to(root))] = (p.is_dir(), st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    (root / "notes.txt").write_text("not an HDF5 file\n")
    (root / "afile").write_text("a regular file\n")
    (root / "adir").mkdir()
    (root / "made.hdf5").write_bytes(b"an output that exists")
    with h5py.File(root / "layout.hdf5", "w") as f:
        f.create_group("observations")
    n = 3
    demo = {
        "actions": np.zeros((n, 7)),
        "states": np.zeros((n, 4)),
        "obs": {"robot0_eef_pos": np.zeros((n, 3))},
        "datagen_info": {"eef_pose": np.tile(np.eye(4), (n, 1, 1)),
                         "gripper_action": np.zeros((n, 1)),
                         "object_poses": {"coffee_pod": np.tile(np.eye(4), (n, 1, 1))},
                         "subtask_term_signals": {"grasp_pod": np.zeros(n)}},
    }  # fmt: skip
    hdf5.write_demos(root / "coffee.hdf5", [demo], {"task": "coffee", "variant": "D0"})
    (root / "run_other").mkdir()
    (root / "run_other" / "config.json").write_text(json.dumps({"task": "threading", "seed": 7}))
    return root


@pytest.mark.slow
@pytest.mark.parametrize("argv,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_one_error_line_exit_2_nothing_written(scratch, argv, words):
    before = _tree(scratch)
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.run(argv, check=False, cwd=scratch, env=env, capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert all(w in errors[0] for w in words), errors[0]
    assert _tree(scratch) == before
