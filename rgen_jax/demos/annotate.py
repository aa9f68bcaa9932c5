"""Bring an existing robomimic / MimicGen HDF5 of one of the tasks into this project's format.

  python -m rgen_jax.demos.annotate --task threading --source human.hdf5 [--out O.hdf5]

Replays every demo's states in the task's MJX scene, recomputes the datagen_info (object and eef
poses, subtask signals) and observations, and reports per demo whether replaying its actions
open loop reproduces the recorded outcome (`rgen_jax.demos.robomimic`). Writes `--out` (default
`<source>_annotated.hdf5`) and `<out>.report.json`; prints the summary.
"""

import argparse
import json
import pathlib
import sys

from rgen_jax.demos import robomimic


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgen_jax.demos.annotate", description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)  # fmt: skip
    p.add_argument("--task", required=True)
    p.add_argument("--source", required=True, help="robomimic / MimicGen HDF5")
    p.add_argument("--out", default=None, help="default: <source>_annotated.hdf5")
    p.add_argument(
        "--variant",
        default=None,
        help="reset range; default: the file's env_name suffix (_D0), else D0",
    )
    p.add_argument("--batch", type=int, default=16, help="replayed demos per compiled batch")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    source = pathlib.Path(args.source)
    out = pathlib.Path(args.out) if args.out else source.with_name(source.stem + "_annotated.hdf5")
    import jax  # noqa: PLC0415

    # MJX physics in float32 needs full-precision matmuls (TF32 on GPUs perturbs contacts).
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        report = robomimic.annotate(
            args.task, source, out, variant=args.variant, batch=args.batch,
            overwrite=args.overwrite, log=lambda s: print(s, file=sys.stderr),
        )  # fmt: skip
    except (robomimic.DatasetError, ValueError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(report["summary"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
