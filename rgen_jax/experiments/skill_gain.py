"""Table 2 of the paper: what residual RL gives each fine-tuned skill.

Per fine-tuned stage, the first and the last evaluation of its fine-tuning (finetune/<stage>/
history.json: deterministic episodes from the stage's start states, the base skill at 0
environment steps, the BC skill plus its residual at the end; refine/<stage>/ supersedes the
end where the skill was fine-tuned again with fine-tuned terminations): success rate and mean
steps of the successful episodes. The paper's row averages over the stages the success-rate
gain (percentage points) and the efficiency gain (fewer steps, % of the base's).
"""

import json
import pathlib

from rgen_jax.experiments.tables import write_table

# The paper's Table 2 (improvement in %, averaged over each task's fine-tuned stages).
PAPER_SKILL_GAIN = {
    "nut_assembly": {"success": 4.62, "efficiency": 8.43},
    "threading": {"success": 65.73, "efficiency": 16.39},
    "three_piece_assembly": {"success": 10.55, "efficiency": 10.18},
    "coffee": {"success": 16.74, "efficiency": 3.97},
}


def _history(path: pathlib.Path) -> list[dict]:
    rows = json.loads(path.read_text())
    if not rows:
        raise ValueError(f"{path} holds no evaluation")
    return rows


def stage_rows(run: pathlib.Path) -> list[dict]:
    """One row per fine-tuned stage: base and fine-tuned success and steps, the gains."""
    rows = []
    for hist in sorted((run / "finetune").glob("*/history.json")):
        stage = hist.parent.name
        base = _history(hist)[0]
        refined = run / "refine" / stage / "history.json"
        final = _history(refined if refined.exists() else hist)[-1]
        b_steps, f_steps = base["steps_success"], final["steps_success"]
        efficiency = None
        if base["success"] > 0 and final["success"] > 0 and b_steps > 0:
            efficiency = 100.0 * (b_steps - f_steps) / b_steps
        rows.append({
            "stage": stage,
            "base_success": 100.0 * base["success"],
            "finetuned_success": 100.0 * final["success"],
            "success_gain": 100.0 * (final["success"] - base["success"]),
            "base_steps": b_steps if base["success"] > 0 else None,
            "finetuned_steps": f_steps if final["success"] > 0 else None,
            "efficiency_gain": efficiency,
            "env_steps": final["env_steps"],
            "refined": refined.exists(),
        })  # fmt: skip
    if not rows:
        raise FileNotFoundError(f"{run / 'finetune'} has no fine-tuned stage: run train.py's "
                                "finetune step first")  # fmt: skip
    return rows


def _fmt(x, digits=1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def skill_gain(run: str | pathlib.Path, log=print) -> dict:
    """Write skill_gain.md and skill_gain.csv into the run directory; returns the table."""
    run = pathlib.Path(run)
    task = json.loads((run / "config.json").read_text())["task"]
    rows = stage_rows(run)
    effs = [r["efficiency_gain"] for r in rows if r["efficiency_gain"] is not None]
    mean = {
        "success": sum(r["success_gain"] for r in rows) / len(rows),
        "efficiency": sum(effs) / len(effs) if effs else None,
    }
    paper = PAPER_SKILL_GAIN.get(task)
    lines = [f"# {task}: skill fine-tuning gain (the paper's Table 2)", "",
             "| stage | success % before -> after | steps (success) before -> after | "
             "env steps | refined |", "|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['stage']} | {_fmt(r['base_success'])} -> "
                     f"{_fmt(r['finetuned_success'])} | {_fmt(r['base_steps'], 0)} -> "
                     f"{_fmt(r['finetuned_steps'], 0)} | {r['env_steps']} | "
                     f"{'yes' if r['refined'] else 'no'} |")  # fmt: skip
    ours = f"{_fmt(mean['success'], 2)} / {_fmt(mean['efficiency'], 2)}"
    theirs = "-" if paper is None else f"{paper['success']:.2f} / {paper['efficiency']:.2f}"
    lines += ["", "| improvement (%), success / efficiency | ours | paper |", "|---|---|---|",
              f"| mean over the fine-tuned stages | {ours} | {theirs} |"]  # fmt: skip
    write_table(run, "skill_gain", lines, rows, log)
    return {"task": task, "stages": rows, "mean": mean, "paper": paper}
