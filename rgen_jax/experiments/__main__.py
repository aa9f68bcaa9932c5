"""`python -m rgen_jax.experiments NAME --run RUN`: one of the paper's ablations on a finished
run directory (rgen_jax/experiments/__init__.py lists them); tables go into RUN."""

import argparse
import inspect
import json
import pathlib
import sys

from rgen_jax.experiments import EXPERIMENTS


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgen_jax.experiments", description=__doc__)
    p.add_argument("name", help=f"one of {', '.join(EXPERIMENTS)}")
    p.add_argument("--run", required=True, help="run directory made by train.py")
    p.add_argument("--episodes", type=int, help="episodes per setting (rollout experiments)")
    p.add_argument("--batch", type=int, help="environments per jitted batch")
    p.add_argument("--stage", type=int, help="the stage of pose_noise (default 1)")
    args = p.parse_args(argv)
    opts = {k: getattr(args, k) for k in ("episodes", "batch", "stage")}
    opts = {k: v for k, v in opts.items() if v is not None}
    try:
        if args.name not in EXPERIMENTS:
            raise ValueError(f"unknown experiment {args.name!r}; choose from {list(EXPERIMENTS)}")
        if not (pathlib.Path(args.run) / "config.json").exists():
            raise FileNotFoundError(f"{args.run} is no run directory (no config.json)")
        takes = set(inspect.signature(EXPERIMENTS[args.name]).parameters)
        extra = sorted(set(opts) - takes)
        if extra:
            raise ValueError(f"{args.name} takes no --{', --'.join(extra)}")
        if any(v < (0 if k == "stage" else 1) for k, v in opts.items()):
            raise ValueError("--episodes and --batch must be >= 1, --stage >= 0")
        EXPERIMENTS[args.name](args.run, **opts)
    except (ValueError, FileNotFoundError, json.JSONDecodeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
