"""Generation success rate and speed of one task and mode, compile time kept apart.

Compiles the batch function ahead of time, then runs `--batches` batches of `--batch` attempts
through `rgen_jax.datagen`'s own loop (`generate`) inside `--lock`, so parallel jobs on one GPU
compile together but never share the card while timed. Prints one JSON line (appended to --out):

  {"bench": "gen", "task": ..., "mode": ..., "success_rate": ..., "stage_success": {...},
   "compile_s": ..., "batch_wall_s": [...], "demos_per_s": ..., "program_temp_gib": ...,
   "peak_gib": ..., "projected_s_to_1000": ...}

projected_s_to_1000 = compile_s + (batches needed for 1000 kept demos at the measured rate) x
the mean batch time: an extrapolation, labelled as such; `--num 1000` measures it directly.

  python bench/gen_rates.py --task threading --mode skill --source S.hdf5 --batch 512 --batches 2
"""

import argparse
import math
import os
import pathlib
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
from _lock import timed_section  # noqa: E402
from sim_throughput import _emit, _peak_gb  # noqa: E402

from rgen_jax.datagen import run as gen  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--mode", choices=["skill", "mimicgen"], required=True)
    p.add_argument("--source", required=True)
    p.add_argument("--variant", default="D2")
    p.add_argument("--selection", choices=["random", "nearest"], help="default: the task's")
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--batches", type=int, default=1, help="at most this many batches")
    p.add_argument("--num", type=int, help="stop at this many kept demos (default: run all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work", default="/tmp/rgen_gen_rates", help="scratch folder for the parts")
    p.add_argument("--lock", help="flock this file around the timed batches (parallel jobs)")
    p.add_argument("--out", help="append the JSON line to this file")
    args = p.parse_args(argv)
    if args.batch < 1 or args.batches < 1:
        p.error("--batch and --batches must be >= 1")
    jax.config.update("jax_default_matmul_precision", "highest")
    task, demos, sources, config = gen.prepare(
        args.task, args.variant, args.source, args.mode, args.selection, args.seed
    )
    run_batch = gen.make_batch_fn(task, sources, args.mode, config)  # one device
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.batch)
    t0 = time.perf_counter()
    compiled = jax.jit(run_batch).lower(keys).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    parts = pathlib.Path(args.work) / f"{args.task}_{args.mode}_{args.variant}.parts"
    shutil.rmtree(parts, ignore_errors=True)
    with timed_section(args.lock):
        stats = gen.generate(
            task, sources, config, parts, mode=args.mode,
            num=args.num or args.batch * args.batches + 1, batch=args.batch, seed=args.seed,
            max_attempts=args.batch * args.batches, run_batch=compiled,
        )  # fmt: skip
    walls = [gen.read_part(f)[1]["batch_stats"]["wall_s"] for f in sorted(parts.glob("*.hdf5"))]
    shutil.rmtree(parts, ignore_errors=True)
    kept_per_batch = stats["kept"] / len(walls)
    mean_wall = sum(walls) / len(walls)
    _emit(
        {
            "bench": "gen",
            "task": args.task,
            "mode": args.mode,
            "variant": args.variant,
            "selection": config.selection,
            "per_stage_selection": config.per_stage_selection,
            "source_demos": len(demos),
            "batch": args.batch,
            "batches": len(walls),
            "compile_s": round(compile_s, 1),
            "batch_wall_s": [round(w, 2) for w in walls],
            **{k: stats[k] for k in ("attempts", "successes", "unstable", "kept")},
            "success_rate": stats["success_rate"],
            "stage_success": stats["stage_success"],
            "plan_success": stats.get("plan_success"),
            "unstable_at": stats.get("unstable_at"),
            "attempts_per_s": stats["attempts"] / sum(walls),
            "demos_per_s": stats["kept"] / sum(walls),
            # XLA's plan for the batch program (any device), and the device's peak in use
            # over the whole run (a GPU; None where the backend keeps no such count).
            "program_temp_gib": round(mem.temp_size_in_bytes / 2**30, 2),
            "program_out_gib": round(mem.output_size_in_bytes / 2**30, 2),
            "peak_gib": None if (peak := _peak_gb()) is None else round(peak, 2),
            "projected_s_to_1000": (
                compile_s + math.ceil(1000 / kept_per_batch) * mean_wall if stats["kept"] else None
            ),
        },
        args.out,
    )


if __name__ == "__main__":
    main()
