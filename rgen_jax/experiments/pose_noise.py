"""The figure of the paper's section 4.1: how the skill after a connect segment fails as the
initiation pose it starts from gets noisier (App. E.1's noise: position and axis-angle each plus
N(0, sigma^2)), by default on Nut Assembly's second stage. HSP-Priv (the privileged teacher's
poses) runs with the noise on that stage's pose alone; every sigma is one variant of one pooled
batch (a `Mode` per environment), so a single compiled rollout serves the whole sweep."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from rgen_jax.experiments.tables import write_table
from rgen_jax.policy import evaluation
from rgen_jax.policy import hsp as hsp_lib

SIGMAS = (0.0, 0.005, 0.01, 0.02, 0.04, 0.08)


def noise_mode(sigmas: np.ndarray, stage: int) -> hsp_lib.Mode:
    """HSP-Priv per environment with the noise scale `sigmas` (B,) on `stage`'s pose."""
    flags = hsp_lib.VARIANTS["hsp_priv"]
    return hsp_lib.modes([dict(flags, pose_noise=float(s), noise_stage=stage) for s in sigmas])


def sweep(policy, models, rollout, sigmas, stage: int, episodes: int, batch: int, seed=0):
    """Per sigma: episodes that reached `stage`, the share of those whose `stage` then
    terminated, and task success; the jobs of all sigmas pooled into batches of `batch`."""
    jobs = [(s, i) for i in range(episodes) for s in sigmas]
    keys = np.asarray(evaluation.episode_keys(seed, 0, episodes))
    done, success = [], []
    for start in range(0, len(jobs), batch):
        chunk = jobs[start : start + batch]
        padded = chunk + [chunk[-1]] * (batch - len(chunk))
        md = noise_mode(np.asarray([s for s, _ in padded]), stage)
        h = jax.device_get(rollout(models, md, jnp.asarray(keys[[i for _, i in padded]]))[0])
        done.append(np.asarray(h.stage_done)[: len(chunk)])
        success.append(np.asarray(h.success)[: len(chunk)])
    done, success = np.concatenate(done), np.concatenate(success)
    sig = np.asarray([s for s, _ in jobs])
    rows = []
    for s in sigmas:
        m = sig == s
        reached = done[m, stage - 1] if stage > 0 else np.ones(m.sum(), bool)
        n = int(reached.sum())
        rows.append({"sigma": float(s), "episodes": int(m.sum()), "reached": n,
                     "stage_success": float(done[m, stage][reached].mean()) if n else None,
                     "task_success": float(success[m].mean())})  # fmt: skip
    return rows


def pose_noise(run, stage: int = 1, episodes: int = 100, batch: int | None = None,
               sigmas=SIGMAS, log=print) -> list[dict]:  # fmt: skip
    """Run the sweep on the run's models (`batch` environments per call, default the run's
    eval_batch); write pose_noise.{md,csv,png} into the run."""
    import tasks  # noqa: PLC0415 (by name: the task registry)
    from rgen_jax import pipeline  # noqa: PLC0415 (the pipeline rebuilds the run's policy)

    run = pathlib.Path(run)
    cfg = pipeline.load_config(run)
    task = tasks.make(cfg.task, cfg.variant)
    if not 0 <= stage < len(task.stages()):
        raise ValueError(f"--stage must be in 0..{len(task.stages()) - 1} for {cfg.task}")
    r = pipeline.Run(run, cfg)
    # The evaluation's compiled rollout (the run's horizon, batch, record slots): every Mode
    # carries the noise fields, so within one process this sweep compiles nothing new.
    policy, rollout, shared_batch = pipeline.shared_rollout(r, task, None, batch=batch)[:3]
    models = pipeline.load_models(r, policy)
    rows = sweep(policy, models, rollout, sigmas, stage, episodes, shared_batch, cfg.seed)
    name = task.stages()[stage].name
    lines = [f"# {cfg.task} {cfg.variant}: initiation-pose noise on stage {stage} ({name}), "
             "HSP-Priv", "",
             "| sigma | episodes | reached the stage | stage success % | task success % |",
             "|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        st = "-" if r["stage_success"] is None else f"{100 * r['stage_success']:.1f}"
        lines.append(
            f"| {r['sigma']:g} | {r['episodes']} | {r['reached']} | {st} | "
            f"{100 * r['task_success']:.1f} |"
        )
    lines += [
        "",
        "The paper (section 4.1, figure) shows the stage's success dropping sharply "
        "with the noise on Nut Assembly's second stage; it publishes no figures.",
    ]
    write_table(run, "pose_noise", lines, rows, log)
    _plot(run / "pose_noise.png", rows, f"{cfg.task}: stage {stage} ({name})")
    return rows


def _plot(path, rows, title) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    xs = [r["sigma"] for r in rows if r["stage_success"] is not None]
    ys = [100 * r["stage_success"] for r in rows if r["stage_success"] is not None]
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot(xs, ys, "o-")
    ax.set(xlabel="initiation-pose noise sigma", ylabel="stage success (%)", title=title,
           ylim=(0, 100))  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
