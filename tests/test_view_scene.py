"""scripts/view_scene.py without a display: its input checks and the message it exits with."""

import importlib.util
import pathlib

import numpy as np

from rgen_jax.demos import hdf5

_PATH = pathlib.Path(__file__).parent.parent / "scripts" / "view_scene.py"
_spec = importlib.util.spec_from_file_location("view_scene", _PATH)
view_scene = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(view_scene)


def test_viewer_checks_its_input_then_says_it_needs_a_display(
    threading_d0_source, tmp_path, monkeypatch, capsys
):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    demos, env_args = hdf5.read_demos(threading_d0_source)
    other = tmp_path / "coffee.hdf5"
    hdf5.write_demos(other, demos[:1], {**env_args, "task": "coffee"})
    for argv, message in (
        (["nope"], "unknown task 'nope'"),
        (["threading", "--demo", str(threading_d0_source), "--index", "2"], "has demos 0-1"),
        (["threading", "--demo", str(other)], "holds demos of 'coffee', not 'threading'"),
        (["threading", "--demo", str(tmp_path / "absent.hdf5")], "no such file"),
        (["threading", "--variant", "D7"], "unknown variant 'D7'"),
        (["threading", "--demo", str(threading_d0_source), "--index", "1"], "no display"),
    ):
        assert view_scene.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err, (argv, err)
    states, _ = view_scene.demo_states(str(threading_d0_source), 1, "threading")
    np.testing.assert_array_equal(states, demos[1]["states"])
