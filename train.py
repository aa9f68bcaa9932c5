"""Train a Hybrid Skill Policy for one task, end to end, into a run directory.

  python train.py --task threading --preset smoke        # a 2-core CPU, minutes
  python train.py --task threading                        # the paper's setting, one GPU

Steps (each skipped when its artifact exists, so a killed run resumes): scripted source demos
-> skill-mode generation -> behaviour cloning of the per-stage initiation, skill and
termination models -> distillation of the pose predictors from the privileged teacher ->
residual RL fine-tuning of the skills -> termination fine-tuning (success predictors) ->
fine-tuning again of the skills whose terminations changed -> batched evaluation of the HSP
and ReinforceGen variants; on request (`--steps distill_e2e`) end-to-end distillation of the
hybrid policy into one planner-free policy. Which stages get which fine-tuning is the paper's
Table 6 by default (`--set rl_stages=...`, `distill_stages`, `term_stages`). See
rgen_jax/pipeline/__init__.py for the run directory's layout. `--set key=value` overrides any
setting of the preset (e.g. `--set num_generate=200 --set obs=state`).
"""

import argparse
import pathlib
import sys

import jax

from rgen_jax import parallel, pipeline
from rgen_jax.demos import hdf5

STEPS = ("source", "generate", "train", "distill", "finetune", "terms", "refine", "evaluate")
# Run only when named in --steps: the end-to-end distillation (the paper's section 4.5).
OPTIONAL_STEPS = ("distill_e2e",)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--preset", default="paper", help=f"one of {sorted(pipeline.PRESETS)}")
    p.add_argument("--run", help="run directory (default runs/<task> or runs/<task>_<preset>)")
    p.add_argument("--source", help="use these source demos (robomimic HDF5) instead of scripts")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--devices", type=int, help="split generation and evaluation batches over "
                   "this many local devices (default: all)")  # fmt: skip
    p.add_argument(
        "--steps",
        help=f"comma-separated subset of the steps to run, or all ({','.join(STEPS)}); default: "
        "all, except the smoke preset's behaviour-cloning chain (source,generate,train,evaluate)"
        "; distill_e2e (end-to-end distillation of the hybrid policy) runs only when named",
    )
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        import tasks  # noqa: PLC0415 (the CLI is the composition root)

        if args.task not in tasks.REGISTRY:
            raise ValueError(f"unknown task {args.task!r}; choose from {sorted(tasks.REGISTRY)}")
        overrides = {}
        for item in args.set:
            if "=" not in item:
                raise ValueError(f"--set needs KEY=VALUE, got {item!r}")
            key, value = item.split("=", 1)
            overrides[key] = value
        overrides["task"] = args.task
        cfg = pipeline.resolve(args.preset, overrides)
        if args.steps is None:
            steps = list(pipeline.PRESET_STEPS.get(args.preset, STEPS))
        elif args.steps == "all":
            steps = list(STEPS)
        else:
            steps = [s for s in args.steps.split(",") if s]
        known = STEPS + OPTIONAL_STEPS
        if not steps or any(s not in known for s in steps):
            raise ValueError(f"--steps must be a comma-separated subset of {','.join(known)}")
        default_run = f"runs/{args.task}" + ("" if args.preset == "paper" else f"_{args.preset}")
        parallel.make_mesh(args.devices)  # validates --devices
        # Everything is checked before the run directory is written: a refused command leaves
        # nothing behind that would refuse the corrected one.
        task = tasks.make(cfg.task, cfg.variant)
        tasks.make(cfg.task, cfg.source_variant)
        pipeline.finetune_stage_ids(cfg, task)  # validates rl_stages, distill_stages, ...
        pipeline.distill_stage_ids(cfg, task)
        pipeline.term_stage_ids(cfg, task)
        run = pipeline.Run(args.run or default_run, cfg)
        if run.root.exists() and not run.root.is_dir():
            raise ValueError(f"{run.root}: exists and is not a directory (--run)")
        if args.source is not None:
            hdf5.validate(args.source, cfg.task)  # DatasetError names the file and the problem
            if pathlib.Path(args.source).resolve() == run.source.resolve():
                raise ValueError(f"--source {args.source} is the run's own source.hdf5")
        # A step run without the step before it needs what that step leaves (unless its own
        # output exists, when it is skipped).
        needs = {"generate": ("source", run.source, run.generated),
                 "train": ("generate", run.generated, run.models),
                 "distill": ("train", run.models, run.models / "pose_distilled"),
                 "finetune": ("train", run.models, run.models / "residual"),
                 "terms": ("finetune", run.models / "residual", run.models / "success"),
                 "refine": ("terms", run.models / "success", run.models / "residual_refined"),
                 "evaluate": ("train", run.models, run.eval / "results.json"),
                 "distill_e2e": ("train", run.models,
                                 run.root / "e2e" / "results.json")}  # fmt: skip
        for step, (before, needed, made) in needs.items():
            alone = step in steps and before not in steps
            if alone and not made.exists() and not needed.exists():
                raise FileNotFoundError(f"{needed} missing: run the {before} step first")
        run.write_config()
    except (ValueError, OSError) as err:  # OSError: missing, unreadable, no space or permission
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"run directory: {run.root}")
    try:
        if "source" in steps:
            pipeline.step_source(run, args.source)
        if "generate" in steps:
            pipeline.step_generate(run, devices=args.devices)
        if "train" in steps:
            pipeline.step_train(run, task)
        if "distill" in steps:
            pipeline.step_distill(run, task, devices=args.devices)
        if "finetune" in steps:
            pipeline.step_finetune(run, task, devices=args.devices)
        if "terms" in steps:
            pipeline.step_terms(run, task, devices=args.devices)
        if "refine" in steps:
            pipeline.step_finetune(run, task, devices=args.devices, refine=True)
        if "evaluate" in steps:
            pipeline.step_evaluate(run, task, devices=args.devices)
        if "distill_e2e" in steps:
            pipeline.step_distill_e2e(run, task)
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
