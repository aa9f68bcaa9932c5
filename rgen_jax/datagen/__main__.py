"""Generate a large dataset from a few source demos, batched on one accelerator.

  python -m rgen_jax.datagen --task threading --source S.hdf5 --num 1000 --variant D2 \\
      --mode skill|mimicgen --out G.hdf5

`--mode mimicgen`: transformed source segments joined by interpolation, replayed open loop
(`datagen.mimicgen`). `--mode skill`: per stage a motion-planned connect segment to the
transformed initiation pose, then the transformed skill segment (`datagen.skill`); the demos
also carry `skill_info` (phase and stage of every step, initiation poses) for the HSP.

Attempts run `--batch` at a time as one jitted `vmap(scan)`; the successful episodes (cut at
their first successful step) of each batch are written at once to `G.hdf5.parts/`, so a killed
run started again with the same command resumes where it stopped (`--no-resume` discards the
parts instead) and never leaves a broken file. When `--num` demos exist they are merged into
`G.hdf5` (written under a temporary name, then renamed) and the statistics are written to
`G.stats.json`.

Generated demos store states, actions, low-dimensional observations and datagen_info; camera
images are not stored (render them from the states with `rgen_jax.sim.render` when needed).
"""

import argparse
import json
import sys

import jax

from rgen_jax.datagen import run as run_lib
from rgen_jax.demos import hdf5


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rgen_jax.datagen",
        description=__doc__,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    p.add_argument("--task", required=True)
    p.add_argument("--source", required=True, help="source demos (robomimic HDF5)")
    p.add_argument("--num", type=int, default=1000, help="successful demos to generate")
    p.add_argument("--variant", default="D2", help="reset range of the generated scenes")
    p.add_argument("--mode", choices=["skill", "mimicgen"], default="skill")
    p.add_argument(
        "--selection",
        choices=["random", "nearest"],
        help="source selection (default: the task's MimicGen setting)",
    )
    p.add_argument(
        "--action-noise",
        type=float,
        help="std of the noise on the normalised arm actions (default: MimicGen's 0.05)",
    )
    p.add_argument("--batch", type=int, default=256, help="attempts per jitted batch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-attempts", type=int, default=100_000)
    p.add_argument("--devices", type=int, help="split each batch over this many devices (all)")
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--no-resume", action="store_true", help="discard earlier parts and restart")
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        summary = run_lib.generate_dataset(
            args.task, args.source, args.out, num=args.num, variant=args.variant,
            mode=args.mode, selection=args.selection, batch=args.batch, seed=args.seed,
            max_attempts=args.max_attempts, devices=args.devices, overwrite=args.overwrite,
            resume=not args.no_resume, action_noise=args.action_noise,
        )  # fmt: skip
    except (ValueError, FileExistsError, hdf5.DatasetError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except run_lib.GenerationIncomplete as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
