"""GIF of one scripted demo: the given cameras side by side, every other control step.

python scripts/demo_gif.py --task coffee --variant D2 --seed 0 --out docs/images/coffee_demo_d2.gif
"""

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import imageio.v3 as iio  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

import tasks  # noqa: E402
from rgen_jax import paths  # noqa: E402
from rgen_jax.demos import collect  # noqa: E402
from rgen_jax.sim import render  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", required=True, choices=sorted(tasks.REGISTRY))
    p.add_argument("--variant", default="D2")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cameras", nargs="+", default=["agentview", "robot0_eye_in_hand"])
    p.add_argument("--size", type=int, default=128, help="image side (pixels)")
    p.add_argument("--every", type=int, default=2, help="keep every n-th step")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        paths.check_output(args.out, overwrite=True)
        task = tasks.make(args.task, args.variant)
        names = [task.model.camera(i).name for i in range(task.model.ncam)]
        unknown = sorted(set(args.cameras) - set(names))
        if unknown:
            raise ValueError(f"--cameras {unknown} are not cameras of {args.task} ({names})")
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    jax.config.update("jax_default_matmul_precision", "highest")
    task.env_config = dataclasses.replace(
        task.env_config,
        cameras=tuple(args.cameras),
        render=render.RenderConfig(height=args.size, width=args.size),
        terminate_on_success=False,
    )
    env = task.make_env()
    episode = collect.make_episode_fn(task, env)
    records, success, _ = jax.device_get(
        episode(jax.random.split(jax.random.PRNGKey(args.seed), 1))
    )
    success = np.asarray(success[0])
    end = int(np.argmax(success)) + 10 if success.any() else len(success)
    frames = np.concatenate(
        [np.asarray(records["obs"][f"{c}_image"][0, :end]) for c in args.cameras], axis=2
    )[:: args.every]
    iio.imwrite(args.out, frames, duration=100, loop=0)
    print(f"{args.out}: {len(frames)} frames, success={bool(success.any())} at step {end - 10}")
    return 0 if success.any() else 1


if __name__ == "__main__":
    sys.exit(main())
