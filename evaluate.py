"""Batched evaluation of a trained run's HSP variants: success with a confidence interval,
per-stage success, mean steps, as markdown, CSV and JSON, plus a few rollout GIFs.
`e2e_<source>` evaluates the end-to-end policy distilled from that variant's trajectories
(`train.py --steps distill_e2e`) without a planner, into OUT/e2e/.

  python evaluate.py --run runs/threading --variants hsp_priv,hsp,hsp_replan --episodes 500 \\
      --seeds 3
  python evaluate.py --run runs/threading --variants e2e_reinforcegen_priv,e2e_hsp_priv
"""

import argparse
import pathlib
import sys
import time

import jax

from rgen_jax import parallel, pipeline
from rgen_jax.pipeline import distill_e2e
from rgen_jax.policy import hsp as hsp_lib


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--run", required=True, help="run directory made by train.py")
    p.add_argument("--variants", help="comma-separated, from "
                   f"{','.join(hsp_lib.VARIANTS)} (default: the run's)")  # fmt: skip
    p.add_argument("--episodes", type=int, default=500, help="episodes per seed")
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (0, 1, ...)")
    p.add_argument("--batch", type=int, help="environments per jitted batch, pooled over "
                   "variants and seeds (default: the run's eval_batch)")  # fmt: skip
    p.add_argument("--devices", type=int, help="split the batch over this many devices (all)")
    p.add_argument("--out", help="output directory (default RUN/eval_<episodes>x<seeds>)")
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        import tasks  # noqa: PLC0415

        cfg = pipeline.load_config(args.run)
        run = pipeline.Run(args.run, cfg)
        variants = [v for v in (args.variants or ",".join(cfg.variants)).split(",") if v]
        e2e = [v.removeprefix("e2e_") for v in variants if v.startswith("e2e_")]
        variants = [v for v in variants if not v.startswith("e2e_")]
        bad = [v for v in variants + e2e if v not in hsp_lib.VARIANTS]
        if bad or not (variants or e2e):
            choices = sorted(hsp_lib.VARIANTS) + [f"e2e_{v}" for v in sorted(hsp_lib.VARIANTS)]
            raise ValueError(f"unknown variants {bad}; choose from {choices}")
        for v in e2e:
            if not (run.models / f"e2e_{v}").exists():
                raise FileNotFoundError(f"{run.models / f'e2e_{v}'} missing: run train.py "
                                        "--steps distill_e2e first")  # fmt: skip
        if args.episodes < 1 or args.seeds < 1:
            raise ValueError("--episodes and --seeds must be >= 1")
        if args.batch is not None and args.batch < 1:
            raise ValueError("--batch must be >= 1")
        parallel.make_mesh(args.devices)  # validates --devices
        for kind in ("pose", "skill", "term") if variants else ():
            if not (run.models / kind).exists():
                raise FileNotFoundError(f"{run.models / kind} missing: run train.py first")
        finetuned = [v for v in variants if v in hsp_lib.FINETUNED_VARIANTS]
        if finetuned and not (run.models / "residual").exists():
            raise FileNotFoundError(
                f"{', '.join(finetuned)} need fine-tuned skills ({run.models / 'residual'} "
                "missing): run train.py's finetune step first"
            )
        task = tasks.make(cfg.task, cfg.variant)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = args.out or f"{args.run}/eval_{args.episodes}x{args.seeds}"
    seeds = list(range(args.seeds))
    if variants:
        pipeline.step_evaluate(run, task, variants, args.episodes, seeds, out_dir=out,
                               force=True, devices=args.devices, batch=args.batch)  # fmt: skip
    if e2e:
        t0, results = time.perf_counter(), {}
        for v in e2e:
            results[v] = distill_e2e.evaluate_variant(run, task, v, args.episodes, seeds,
                                                      args.batch)  # fmt: skip
        meta = distill_e2e.meta(run, time.perf_counter() - t0)
        distill_e2e.write_results(results, pathlib.Path(out) / "e2e", meta)
        print((pathlib.Path(out) / "e2e" / "results.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
