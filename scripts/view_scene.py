"""The MuJoCo viewer on a task scene at one of its resets, or a demo's states replayed in it.

  python scripts/view_scene.py threading --variant D2 [--seed 3]
  python scripts/view_scene.py threading --demo G.hdf5 --index 3 [--loop]

The scene is the task's C MuJoCo model (what the MJX scene is built from); a reset is the
environment's own (`Env.reset` of `--seed`). A demo is replayed at its control rate (20 Hz) by
setting each stored state. The viewer is MuJoCo's passive viewer: it needs a display (on Linux
`$DISPLAY` or `$WAYLAND_DISPLAY`; on macOS run it with `mjpython`); without one the script says so
and exits with status 2 (`scripts/demo_gif.py` writes a GIF instead).
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import h5py  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

import tasks  # noqa: E402
from rgen_jax.demos import hdf5  # noqa: E402
from rgen_jax.sim import EnvConfig  # noqa: E402


class ViewerError(ValueError):
    """Input the viewer cannot show, or no display to show it on."""


def display_problem() -> str | None:
    """Why no viewer window can open here (Linux without a display), or None."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return ("no display ($DISPLAY and $WAYLAND_DISPLAY are unset): run it on a desktop or "
                "over `ssh -X`, or write a GIF with scripts/demo_gif.py")  # fmt: skip
    return None


def demo_states(path: str, index: int, task_name: str) -> tuple[np.ndarray, dict]:
    """(T, nq + nv) stored states of demo `index` of `path` and the file's env_args."""
    env_args = hdf5.validate(path, task_name)
    with h5py.File(path, "r") as f:
        names = hdf5.demo_names(f["data"])
        if not 0 <= index < len(names):
            raise ViewerError(f"--index {index}: {path} has demos 0-{len(names) - 1}")
        return np.asarray(f["data"][names[index]]["states"]), env_args


def reset_qpos(task, seed: int) -> np.ndarray:
    """qpos of the environment's reset for `seed` (the arm's noise and the objects' placement)."""
    env = task.make_env()
    return np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(seed)).data.qpos)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="scripts/view_scene.py", description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)  # fmt: skip
    p.add_argument("task", help=f"one of {sorted(tasks.REGISTRY)}")
    p.add_argument("--variant", default="D2", help="reset range (ignored with --demo)")
    p.add_argument("--seed", type=int, default=0, help="the reset's seed")
    p.add_argument("--demo", default=None, help="an HDF5 of this task to replay")
    p.add_argument("--index", type=int, default=0, help="which demo of --demo (0-based)")
    p.add_argument("--loop", action="store_true", help="replay the demo until the window closes")
    args = p.parse_args(argv)
    try:
        if args.task not in tasks.REGISTRY:
            raise ViewerError(f"unknown task '{args.task}'; choose from {sorted(tasks.REGISTRY)}")
        states, variant = None, args.variant
        if args.demo is not None:
            states, env_args = demo_states(args.demo, args.index, args.task)
            variant = env_args["variant"]
        task = tasks.make(args.task, variant, env_config=EnvConfig(cameras=()))
        problem = display_problem()
        if problem:
            raise ViewerError(problem)
    except (ViewerError, hdf5.DatasetError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import mujoco.viewer  # noqa: PLC0415 (needs a display: imported once one is known)

    env = task.make_env()
    model = env.mj_model
    data = mujoco.MjData(model)
    nq = model.nq
    if states is None:
        data.qpos[:] = reset_qpos(task, args.seed)
        mujoco.mj_forward(model, data)
    try:
        viewer = mujoco.viewer.launch_passive(model, data)
    except RuntimeError as err:  # macOS without mjpython, a display that refuses OpenGL
        print(f"error: the viewer did not start: {err}", file=sys.stderr)
        return 2
    with viewer:
        while viewer.is_running():
            if states is None:
                viewer.sync()
                time.sleep(0.05)
                continue
            for row in states:
                if not viewer.is_running():
                    break
                data.qpos[:], data.qvel[:] = row[:nq], row[nq : nq + model.nv]
                mujoco.mj_forward(model, data)
                viewer.sync()
                time.sleep(env.dt)
            if not args.loop:
                while viewer.is_running():
                    viewer.sync()
                    time.sleep(0.05)
    return 0


if __name__ == "__main__":
    sys.exit(main())
