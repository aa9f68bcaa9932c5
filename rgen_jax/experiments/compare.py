"""Ablations that compare evaluated variants of one run (`pipeline.step_evaluate`, one pooled
batch per comparison, into RUN/ablation_<name>/), tabulated beside the paper's figures:

  replan        App. F.1 (Nut Assembly): per-stage success with real-time replanning (HSP +
                Replan) against without (HSP) and their ratio (the figure's top panel), and
                the pose target error where each skill began, against the privileged
                teacher's pose, with its ratio (the bottom panel).
  learned_term  App. F.2, Table 7: ReinforceGen with the hand-crafted ("oracle") termination
                against the learned termination classifier.
"""

import json
import pathlib

from rgen_jax.experiments.tables import write_table

# The paper's Table 7 (success %).
PAPER_LEARNED_TERM = {
    "nut_assembly": (85.80, 84.60),
    "threading": (82.20, 79.20),
    "three_piece_assembly": (80.40, 73.80),
    "coffee": (93.81, 92.60),
}


def _evaluate(run: pathlib.Path, name: str, variants: list[str], episodes: int,
              batch: int | None, log) -> tuple[str, dict]:  # fmt: skip
    import tasks  # noqa: PLC0415 (by name: the task registry)
    from rgen_jax import pipeline  # noqa: PLC0415 (the pipeline evaluates the run's policy)

    cfg = pipeline.load_config(run)
    r = pipeline.Run(run, cfg)
    if "reinforcegen" in variants[0] and not pipeline.fine_tuned_parts(r)["residual"]:
        raise FileNotFoundError(f"{r.models / 'residual'} missing: run train.py's finetune "
                                "step first")  # fmt: skip
    results = pipeline.step_evaluate(r, tasks.make(cfg.task, cfg.variant), variants, episodes,
                                     [0], out_dir=run / f"ablation_{name}", force=True,
                                     batch=batch, log=log)  # fmt: skip
    return cfg.task, results


def replan(run, episodes: int = 100, batch: int | None = None, log=print) -> list[dict]:
    """Per-stage success of HSP and HSP + Replan; writes replan.{md,csv} into the run."""
    run = pathlib.Path(run)
    task, res = _evaluate(run, "replan", ["hsp", "hsp_replan"], episodes, batch, log)
    rows = []
    for stage, off in res["hsp"]["stage_success"].items():
        on = res["hsp_replan"]["stage_success"][stage]
        err_off = res["hsp"]["pose_target_error"][stage]
        err_on = res["hsp_replan"]["pose_target_error"][stage]
        row = {"stage": stage, "hsp": 100 * off, "hsp_replan": 100 * on,
               "ratio": on / off if off > 0 else None}  # fmt: skip
        for key, scale in (("pos_m", 100.0), ("rot_deg", 1.0)):
            a, b = err_off[key], err_on[key]
            unit = "cm" if key == "pos_m" else "deg"
            row[f"err_{unit}_hsp"] = None if a is None else scale * a
            row[f"err_{unit}_hsp_replan"] = None if b is None else scale * b
            row[f"err_{unit}_ratio"] = b / a if a and b is not None else None
        rows.append(row)

    def fmt(x, spec=".1f"):
        return "-" if x is None else format(x, spec)

    lines = [
        f"# {task}: real-time replanning per stage (the paper's App. F.1)",
        "",
        "| stage | HSP % | HSP + Replan % | ratio | target error HSP (cm / deg) | "
        "HSP + Replan (cm / deg) | error ratio (cm / deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['stage']} | {r['hsp']:.1f} | {r['hsp_replan']:.1f} | {fmt(r['ratio'], '.2f')} "
            f"| {fmt(r['err_cm_hsp'])} / {fmt(r['err_deg_hsp'])} "
            f"| {fmt(r['err_cm_hsp_replan'])} / {fmt(r['err_deg_hsp_replan'])} "
            f"| {fmt(r['err_cm_ratio'], '.2f')} / {fmt(r['err_deg_ratio'], '.2f')} |"
        )
    lines += ["", f"{episodes} episodes per variant; task success "
              f"{100 * res['hsp']['success']:.1f} % -> {100 * res['hsp_replan']['success']:.1f} %"
              ". The target error is the connect's pose target against the privileged "
              "teacher's pose at the step each skill began (episodes that got there). The paper "
              "plots both ratios per stage of Nut Assembly (no figures in the text): success "
              "above 1 and error below 1 in every stage."]  # fmt: skip
    write_table(run, "replan", lines, rows, log)
    return rows


def learned_term(run, episodes: int = 100, batch: int | None = None, log=print) -> list[dict]:
    """ReinforceGen's success with hand-crafted and learned terminations (Table 7); writes
    learned_term.{md,csv} into the run."""
    run = pathlib.Path(run)
    variants = ["reinforcegen", "reinforcegen_learned_term"]
    task, res = _evaluate(run, "learned_term", variants, episodes, batch, log)
    paper = PAPER_LEARNED_TERM.get(task, (None, None))
    rows = [{"termination": label, "success": 100 * res[v]["success"],
             "ci95_low": 100 * res[v]["ci95"][0], "ci95_high": 100 * res[v]["ci95"][1],
             "paper": p}
            for label, v, p in zip(("oracle", "learned"), variants, paper,
                                   strict=True)]  # fmt: skip
    lines = [f"# {task}: learned against hand-crafted termination (the paper's Table 7)", "",
             "| success (%) | ours [95 % CI] | paper |", "|---|---|---|"]  # fmt: skip
    for r in rows:
        theirs = "-" if r["paper"] is None else f"{r['paper']:.2f}"
        lines.append(
            f"| {r['termination']} termination | {r['success']:.1f} "
            f"[{r['ci95_low']:.1f}, {r['ci95_high']:.1f}] | {theirs} |"
        )
    lines += ["", f"{episodes} episodes per variant ({json.dumps(variants)})."]
    write_table(run, "learned_term", lines, rows, log)
    return rows
