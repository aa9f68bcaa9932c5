"""Collect scripted source demonstrations into a robomimic-format HDF5 file.

  python -m rgen_jax.demos --task threading --num 10 --variant D0 --out demos.hdf5

Runs the task's scripted demonstrator on a batch of environments at a time (one jitted
`vmap(scan)` per batch, cameras rendered every step), keeps the episodes that succeed (cut at
their first successful step) and writes the first `--num` of them; failures are not written.
"""

import argparse
import json
import sys

import jax

from rgen_jax import paths
from rgen_jax.demos import collect


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rgen_jax.demos",
        description=__doc__,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    p.add_argument("--task", required=True)
    p.add_argument("--variant", default="D0")
    p.add_argument("--num", type=int, default=10, help="successful demos to write")
    p.add_argument("--batch", type=int, default=16, help="episodes per jitted batch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-attempts", type=int, default=1000)
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--no-cameras",
        action="store_true",
        help="store no images (generation needs none; images can be rendered from the states)",
    )
    args = p.parse_args(argv)
    # MJX physics in float32 needs full-precision matmuls (TF32 on GPUs perturbs contacts).
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        paths.check_output(args.out, overwrite=args.overwrite)
        summary = collect.collect_dataset(
            args.task, args.out, num=args.num, variant=args.variant, batch=args.batch,
            seed=args.seed, max_attempts=args.max_attempts, cameras=not args.no_cameras,
            overwrite=args.overwrite,
        )  # fmt: skip
    except (ValueError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except collect.CollectionIncomplete as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
