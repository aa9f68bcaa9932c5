"""The paper's Table 1 from finished runs: success (%) per variant and task, ours beside the
paper's, with each cell's 95 % interval and the overall mean over the tasks present.

python bench/table1_table.py runs/threading runs/coffee/eval_500x1 ... [--out table1.md]
"""

import argparse
import json
import pathlib

TASKS = ("nut_assembly", "threading", "three_piece_assembly", "coffee", "coffee_preparation")
HEAD = ("Nut Assem.", "Threading", "Three Piece", "Coffee", "Coffee Prep.")
ROWS = {
    "hsp_priv": ("HSP-Priv", (86.20, 54.27, 70.77, 88.12, 65.60, 72.99)),
    "reinforcegen_priv": ("ReinforceGen-Priv", (87.20, 89.40, 82.24, 97.03, 77.80, 86.66)),
    "hsp": ("HSP", (40.52, 50.20, 41.52, 55.38, 35.80, 44.68)),
    "hsp_replan": ("HSP + Replan", (78.40, 49.80, 65.80, 80.20, 60.20, 66.88)),
    "reinforcegen": ("ReinforceGen", (85.80, 82.20, 80.40, 93.81, 80.80, 84.60)),
}


def table(results: dict[str, dict]) -> str:
    """Markdown of Table 1; `results`: task -> its eval/results.json "results"."""
    lines = ["| success (%), ours (paper) | " + " | ".join(HEAD) + " | Overall |",
             "|---" * (len(HEAD) + 2) + "|"]  # fmt: skip
    for variant, (name, paper) in ROWS.items():
        cells, ours = [], []
        for task, ref in zip(TASKS, paper, strict=False):
            r = results.get(task, {}).get(variant)
            if r is None:
                cells.append(f"- ({ref:.2f})")
                continue
            ours.append(100 * r["success"])
            lo, hi = (100 * x for x in r["ci95"])
            cells.append(f"{100 * r['success']:.1f} [{lo:.1f}, {hi:.1f}] ({ref:.2f})")
        overall = f"{sum(ours) / len(ours):.1f}" if len(ours) == len(TASKS) else "-"
        cells.append(f"{overall} ({paper[-1]:.2f})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run directories (train.py --run; their eval/) or "
                   "evaluation directories (evaluate.py --out)")  # fmt: skip
    p.add_argument("--out", help="also write the table here")
    args = p.parse_args(argv)
    results = {}
    for run in map(pathlib.Path, args.runs):
        path = run / "results.json"
        if not path.exists():
            path = run / "eval" / "results.json"
        if not path.exists():
            raise SystemExit(f"error: no results.json in {run} or {run / 'eval'}: evaluate first")
        data = json.loads(path.read_text())
        results[data["meta"]["task"]] = data["results"]
    md = table(results)
    print(md, end="")
    if args.out:
        pathlib.Path(args.out).write_text(md)


if __name__ == "__main__":
    main()
