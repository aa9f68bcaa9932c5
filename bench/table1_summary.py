"""One JSON line for a Table 1 run (bench/table1.sh): generation statistics, the final
validation metrics of every behaviour-cloned model, each fine-tuned stage's RL figures before
and after, the evaluation table and its metadata.

python bench/table1_summary.py RUN_DIR EVAL_DIR [--log LOG] >> summary.jsonl
"""

import argparse
import json
import pathlib
import re


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run")
    p.add_argument("eval")
    p.add_argument("--log", help="the job's log: per-model training times are read from it")
    args = p.parse_args(argv)
    run, ev = pathlib.Path(args.run), pathlib.Path(args.eval)
    row = {"bench": "table1", "run": str(run)}
    row["config"] = json.loads((run / "config.json").read_text())
    stats = run / "generated.stats.json"
    if stats.exists():
        row["generate"] = json.loads(stats.read_text())
    hist = run / "models" / "history.json"
    if hist.exists():
        # Per model a list of evaluation records (step, losses, validation metrics): the last.
        row["bc_final"] = {
            name: records[-1] if records else {}
            for name, records in json.loads(hist.read_text()).items()
        }
    # Per fine-tuned stage the RL history's first row (the base policy) and last row.
    ft = {}
    for d in sorted((run / "finetune").glob("*")):
        if (d / "history.json").exists():
            ft[d.name] = json.loads((d / "history.json").read_text())
    if ft:
        row["finetune"] = {name: {"before": h[0], "after": h[-1]} for name, h in ft.items() if h}
    # Pose distillation's per-stage errors and the termination fine-tuning's report.
    for step in ("distill", "terms"):
        report = run / step / "report.json"
        if report.exists():
            row[step] = json.loads(report.read_text())
    if args.log and pathlib.Path(args.log).exists():
        text = pathlib.Path(args.log).read_text()
        times = re.findall(r"\[train\] (\S+): ([\d.]+) s$", text, re.M)
        row["bc_wall_s"] = {name: float(t) for name, t in times}
    res = ev / "results.json"
    if res.exists():
        row.update(json.loads(res.read_text()))
    print(json.dumps(row))


if __name__ == "__main__":
    main()
