"""Export a demo file to another dataset format.

  python -m rgen_jax.export lerobot --dataset G.hdf5 --out DIR [--cameras agentview,...]

`lerobot`: the LeRobot dataset layout v2.1 (`rgen_jax.export.lerobot`): per episode a parquet
table (actions, proprioception, object observations, simulator states, success) and one MP4 per
camera, and the meta files. Camera frames come from the file's images, or are rendered from its
states when it stores none (generated files store none).
"""

import argparse
import json
import sys

from rgen_jax.demos import hdf5
from rgen_jax.export import lerobot


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgen_jax.export", description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)  # fmt: skip
    sub = p.add_subparsers(dest="format", required=True)
    lr = sub.add_parser("lerobot", help="LeRobot dataset (v2.1 layout)")
    lr.add_argument("--dataset", required=True, help="robomimic-format HDF5 of one task")
    lr.add_argument("--out", required=True, help="dataset directory to write")
    lr.add_argument("--cameras", default=None,
                    help="comma-separated camera streams; default: the file's images or the "
                         "task's cameras; 'none' writes no video")  # fmt: skip
    lr.add_argument("--fps", type=int, default=20)
    lr.add_argument(
        "--crf",
        type=int,
        default=lerobot.VideoConfig.crf,
        help="video quality (constant rate factor, 0-51; lower is better)",
    )
    lr.add_argument("--codec", default=lerobot.VideoConfig.codec, help="libx264 or libsvtav1")
    lr.add_argument("--episodes", type=int, default=None, help="export the first N demos only")
    lr.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    cameras = None
    if args.cameras is not None:
        cameras = () if args.cameras == "none" else tuple(c for c in args.cameras.split(",") if c)
    if not 0 <= args.crf <= 51:
        p.error(f"--crf must be within 0-51, got {args.crf}")
    if args.fps <= 0:
        p.error(f"--fps must be positive, got {args.fps}")
    if args.episodes is not None and args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    import jax  # noqa: PLC0415

    # MJX kinematics in float32 need full-precision matmuls (TF32 on GPUs perturbs poses).
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        summary = lerobot.export_lerobot(
            args.dataset, args.out, fps=args.fps, cameras=cameras, overwrite=args.overwrite,
            video=lerobot.VideoConfig(codec=args.codec, crf=args.crf), max_episodes=args.episodes,
            log=lambda s: print(s, file=sys.stderr),
        )  # fmt: skip
    except (hdf5.DatasetError, ValueError, FileExistsError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
