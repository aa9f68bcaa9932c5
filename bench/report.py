"""Turn benchmark JSON lines into the Markdown tables of docs/benchmarks.md.

python bench/report.py docs/bench/*.jsonl
"""

import json
import sys


def _fmt(v, digits=1):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:,.{digits}f}"
    return str(v)


def main(paths):
    rows = [json.loads(line) for p in paths for line in open(p) if line.strip()]
    sim = [r for r in rows if r.get("bench") == "sim" and "error" not in r]
    if sim:
        print(
            "| card | date | batch | substeps x dt | solver it. | cameras | control steps/s "
            "| compile s | call mem GB | unstable envs |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in sim:
            cams = "2 x 84x84" if r["render"] else "none"
            dt = f"{r['substeps']} x {r['timestep'] * 1e3:g} ms"
            print(
                f"| {r['device']} | {r['date']} | {r['batch']} | {dt} | {r['solver_iterations']} "
                f"| {cams} | {r['steps_per_s']:,.0f} | {_fmt(r['compile_s'])} "
                f"| {_fmt(r.get('call_mem_gb', r.get('peak_mem_gb')), 2)} "
                f"| {r.get('unstable_envs', '-')} |"
            )
        print()
    ren = [r for r in rows if r.get("bench") == "render"]
    if ren:
        print("| card | date | batch | cameras | env-frames/s | compile s | call mem GB |")
        print("|---|---|---|---|---|---|---|")
        for r in ren:
            print(
                f"| {r['device']} | {r['date']} | {r['batch']} | {r['cameras']} x {r['size']}px "
                f"| {r['env_frames_per_s']:,.0f} | {_fmt(r['compile_s'])} "
                f"| {_fmt(r.get('call_mem_gb'), 2)} |"
            )
        print()
    fid = [r for r in rows if r.get("bench") == "fidelity"]
    if fid:
        print(
            "| card | date | batch | substeps x dt | pos err mm (mean / p95) "
            "| rot err deg (mean / p95) | resting box drift mm (max) | unstable |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for r in fid:
            dt = f"{r['substeps']} x {r['timestep'] * 1e3:g} ms"
            print(
                f"| {r['device']} | {r['date']} | {r['batch']} | {dt} "
                f"| {r['pos_err_mm_mean']:.2f} / {r['pos_err_mm_p95']:.2f} "
                f"| {r['rot_err_deg_mean']:.2f} / {r['rot_err_deg_p95']:.2f} "
                f"| {r['box_dz_mm_max']:.2f} | {r['unstable']} |"
            )
        print()
    stab = [r for r in rows if r.get("bench") == "stability"]
    if stab:
        print(
            "| card | date | batch | steps | substeps x dt | solver it. | unstable fraction "
            "| NaN envs | fastest joint at blow-up |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for r in stab:
            dt = f"{r['substeps']} x {r['timestep'] * 1e3:g} ms"
            joints = ", ".join(f"{k}: {v}" for k, v in r["fastest_joint_at_blowup"].items()) or "-"
            print(
                f"| {r['device']} | {r['date']} | {r['batch']} | {r['steps']} | {dt} "
                f"| {r['solver_iterations']} | {r['unstable_frac']:.4f} | {r['nan_envs']} "
                f"| {joints} |"
            )
        print()
    demo = [r for r in rows if r.get("bench", "demo") == "demo" and "success_rate" in r]
    if demo:
        print(
            "| card | date | task | variant | episodes | success | per stage | unstable "
            "| failed episodes' final phase | substeps x dt, solver it., cone | setting |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in demo:
            sim = r["sim"]
            stages = ", ".join(f"{k} {v:.1%}" for k, v in r["stage_rates"].items())
            phases = ", ".join(f"{k}: {v}" for k, v in r["failed_final_phase"].items()) or "-"
            print(
                f"| {r['device']} | {r['date']} | {r['task']} | {r['variant']} | {r['episodes']} "
                f"| {r['success_rate']:.1%} | {stages} | {r['unstable_rate']:.1%} | {phases} "
                f"| {sim['n_substeps']} x {sim['timestep'] * 1e3:g} ms, "
                f"{sim['solver_iterations']}, {sim['cone']} | {r.get('tag') or '-'} |"
            )
        print()
    gen = [r for r in rows if r.get("bench") == "gen"]
    if gen:
        print(
            "| card | date | task | mode | variant | batch x batches | success | per stage "
            "| plan success | unstable | compile s | s per batch | demos/s | projected s to 1000 |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r in gen:
            stages = ", ".join(f"{k} {v:.1%}" for k, v in r["stage_success"].items())
            plans = ", ".join(f"{v:.1%}" for v in (r.get("plan_success") or {}).values()) or "-"
            walls = ", ".join(f"{w:.1f}" for w in r["batch_wall_s"])
            print(
                f"| {r['device']} | {r['date']} | {r['task']} | {r['mode']} | {r['variant']} "
                f"| {r['batch']} x {r['batches']} | {r['success_rate']:.1%} | {stages} | {plans} "
                f"| {r['unstable']} / {r['attempts']} | {r['compile_s']:.0f} | {walls} "
                f"| {r['demos_per_s']:.2f} | {_fmt(r['projected_s_to_1000'], 0)} |"
            )

    prof = [r for r in rows if r.get("bench") == "step_profile"]
    if prof:
        print()
        print(
            "| card | date | scene | batch | solver, it., ls it., cone | setting | contacts / efc "
            "| kinematics ms | collision ms | constraints ms | solver ms | mjx.step ms "
            "| control step ms | control steps/s |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r in prof:
            ms = r["ms"]
            setting = ", ".join(
                x for x in (r.get("xla_flags", "").replace("--xla_gpu_", ""),
                            "unrolled linesearch" if r.get("unrolled_linesearch") else "")
                if x
            ) or "default"  # fmt: skip
            print(
                f"| {r['device']} | {r['date']} | {r['scene']} | {r['batch']} "
                f"| {r['solver']}, {r['solver_iterations']}, {r['ls_iterations']}, {r['cone']} "
                f"| {setting} | {r['ncon']} / {r['nefc']} | {ms['kinematics_inertia']:.1f} "
                f"| {ms['collision']:.1f} | {ms['make_constraint']:.1f} | {ms['solver']:.1f} "
                f"| {ms['mjx_step']:.1f} | {ms['control_step']:.0f} "
                f"| {r['control_steps_per_s']:,.0f} |"
            )


if __name__ == "__main__":
    main(sys.argv[1:])
