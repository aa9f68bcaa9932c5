"""Render a scene's reset from its cameras into PNGs (docs/images).

python scripts/render_scene.py tasks/common/box_scene.xml --out docs/images --prefix box
"""

import argparse
import os
import pathlib
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import tasks  # noqa: E402
from rgen_jax import paths  # noqa: E402
from rgen_jax.sim import Env, EnvConfig, RenderConfig, Renderer, save_png  # noqa: E402
from tasks.common import load_model  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("scene", help="a task name (tasks.REGISTRY) or an MJCF file with the Panda")
    p.add_argument("--variant", default="D2", help="reset range of a task")
    p.add_argument("--out", default="docs/images")
    p.add_argument("--prefix", default=None, help="file name prefix (default: scene name)")
    p.add_argument(
        "--cameras", nargs="+", default=["agentview", "robot0_eye_in_hand", "sideview", "frontview"]
    )
    p.add_argument("--size", type=int, nargs="+", default=[84, 256])
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        paths.check_output(args.out, folder=True)
        if args.scene not in tasks.REGISTRY and not pathlib.Path(args.scene).is_file():
            raise ValueError(
                f"{args.scene}: no such file, and not a task ({sorted(tasks.REGISTRY)})"
            )
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.scene in tasks.REGISTRY:
        task = tasks.make(args.scene, args.variant, env_config=EnvConfig(cameras=()))
        model, env = task.model, task.make_env()
        prefix = args.prefix or args.scene
    else:
        model = load_model(args.scene)
        env = Env(model, EnvConfig(cameras=()))
        prefix = args.prefix or pathlib.Path(args.scene).stem
    data, _ = jax.jit(env.reset_physics)(jax.random.PRNGKey(args.seed))
    for size in args.size:
        renderer = Renderer(model, tuple(args.cameras), RenderConfig(height=size, width=size))
        for name, image in jax.jit(renderer.render)(data).items():
            path = save_png(pathlib.Path(args.out) / f"{prefix}_{name}_{size}.png", image.rgb)
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
