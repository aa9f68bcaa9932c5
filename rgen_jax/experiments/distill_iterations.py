"""Pose distillation by iteration (the paper's section 4.1, App. F.3's ablation): per stage the
held-out initiation-pose error of the BC predictor, of the first distillation iteration (on the
teacher's rollouts) and of the second (DAgger-style, on the student's own rollouts, for the
stages Table 6 lists), from the distill step's report (distill/report.json)."""

import json
import pathlib

from rgen_jax.experiments.tables import write_table


def distill_iterations(run, log=print) -> list[dict]:
    """Write distill_iterations.{md,csv} into the run directory; returns the rows."""
    run = pathlib.Path(run)
    path = run / "distill" / "report.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} missing: run train.py's distill step first")
    report = json.loads(path.read_text())
    task = json.loads((run / "config.json").read_text())["task"]
    rows = []
    for stage, r in report.items():
        if not isinstance(r, dict):
            continue  # wall_s
        row = {"stage": stage, "held_out_samples": r.get("held_out_samples")}
        for it in ("bc", "iteration_1", "iteration_2"):
            e = r.get(it) or {}
            # None where no held-out episode reached the stage (or the iteration did not run).
            row[f"{it}_pos_cm"] = None if e.get("pos_err_m") is None else 100 * e["pos_err_m"]
            row[f"{it}_rot_deg"] = e.get("rot_err_deg")
        rows.append(row)
    if not rows:
        raise ValueError(f"{path} reports no stage")

    def cell(row, it):
        p, r = row[f"{it}_pos_cm"], row[f"{it}_rot_deg"]
        return "-" if p is None else f"{p:.2f} cm, {r:.1f} deg"

    lines = [f"# {task}: held-out initiation-pose error by distillation iteration", "",
             "| stage | BC | iteration 1 (teacher) | iteration 2 (student) | held-out samples |",
             "|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        lines.append(
            f"| {row['stage']} | {cell(row, 'bc')} | {cell(row, 'iteration_1')} | "
            f"{cell(row, 'iteration_2')} | {row['held_out_samples']} |"
        )
    write_table(run, "distill_iterations", lines, rows, log)
    return rows
