"""Fine-tune one stage's skill with residual RL: resumable host loop around `loop.Trainer`.

`finetune_stage` trains until `steps` environment steps, one jitted chunk per iteration; every
`eval_every` steps it evaluates the deterministic policy (base + residual) from fresh start
states and appends a row to the stage's history; every `checkpoint_every` chunks it saves the
whole training state (agent, optimiser, replay buffer, environments, key) with orbax, so a
killed run resumes from its last checkpoint with the same buffer and step counter. Its
directory holds:

  <dir>/starts.npz          the start states (saved before training; reused on resume)
  <dir>/state/              orbax checkpoint of the training state (latest only)
  <dir>/history.json        one row per evaluation (success, return, Q, residual norm, ...)
  <dir>/curves.png          those rows against environment steps
"""

import dataclasses
import json
import pathlib
import time

import jax
import numpy as np
import orbax.checkpoint as ocp
import tqdm

from rgen_jax.policy import checkpoint
from rgen_jax.rl import drq as drq_lib
from rgen_jax.rl import loop as loop_lib


@dataclasses.dataclass(frozen=True)
class FinetuneConfig:
    """Attributes:
    steps: environment steps of training (all environments; paper: 2M).
    eval_every: environment steps between evaluations.
    eval_envs: episodes per evaluation (fresh start states, deterministic policy).
    checkpoint_every: chunks between checkpoints of the whole training state.
    seed: seed of the agent's initialisation and of the loop.
    """

    steps: int = 2_000_000
    eval_every: int = 100_000
    eval_envs: int = 256
    checkpoint_every: int = 20
    seed: int = 0

    def validate(self) -> None:
        for name in ("steps", "eval_every", "eval_envs", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


def _nonempty(tree) -> dict:
    """The tree's leaves that hold data, by leaf index (orbax refuses zero-size arrays, such
    as MJX's activation state in a scene without actuator dynamics)."""
    return {str(i): x for i, x in enumerate(jax.tree.leaves(tree)) if x.size}


def save_state(path: pathlib.Path, ls: loop_lib.LoopState, history: list[dict]) -> None:
    """Checkpoint the training state and the history (step = environment steps)."""
    with checkpoint.manager(path) as mgr:
        mgr.save(
            int(ls.env_steps),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_nonempty(ls)),
                history=ocp.args.JsonSave({"rows": history}),
            ),
        )
        mgr.wait_until_finished()


def restore_state(path: pathlib.Path, abstract: loop_lib.LoopState):
    """(state, history) of the latest checkpoint at `path`, or None if there is none;
    `abstract` is the state's shape (`jax.eval_shape` of `Trainer.init`)."""
    if not path.exists():
        return None
    with checkpoint.manager(path) as mgr:
        step = mgr.latest_step()
        if step is None:
            return None
        out = mgr.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(_nonempty(abstract)),
                history=ocp.args.JsonRestore(),
            ),
        )
    leaves, treedef = jax.tree.flatten(abstract)
    saved = out["state"]
    full = [saved[str(i)] if x.size else jax.numpy.zeros(x.shape, x.dtype)
            for i, x in enumerate(leaves)]  # fmt: skip
    return jax.tree.unflatten(treedef, full), out["history"]["rows"]


def finetune_stage(
    env: loop_lib.ResidualEnv,
    agent_config: drq_lib.DrQConfig,
    loop_config: loop_lib.LoopConfig,
    config: FinetuneConfig,
    out_dir: str | pathlib.Path,
    lowdim_size: int,
    in_mean=None,
    in_std=None,
    log=print,
    progress: bool = True,
    init_agent: drq_lib.AgentState | None = None,
) -> tuple[drq_lib.DrQ, drq_lib.AgentState, list[dict]]:
    """Train a residual on `env` into `out_dir` (resuming a checkpoint there); returns the
    agent, its final state and the evaluation history. `in_mean` / `in_std` normalise the
    low-dimensional inputs (the base model's statistics). `init_agent`: start from this agent
    state (a earlier fine-tuning's, `final_agent`) instead of a fresh one; the replay starts
    empty either way."""
    config.validate()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng_agent, rng_loop, rng_eval = jax.random.split(jax.random.PRNGKey(config.seed), 3)
    agent, agent_state = drq_lib.make(agent_config, lowdim_size, rng_agent, in_mean, in_std)
    if init_agent is not None:
        agent_state = init_agent
    trainer = loop_lib.Trainer(env, agent, loop_config)
    abstract = jax.eval_shape(trainer.init, rng_loop, agent_state)
    restored = restore_state(out / "state", abstract)
    if restored is None:
        ls, history = trainer.init(rng_loop, agent_state), []
    else:
        ls, history = restored
        log(f"resumed at {int(ls.env_steps)} environment steps ({len(history)} evaluations)")
    per_chunk = loop_config.chunk * loop_config.num_envs

    def evaluate(ls, recent):
        ev = jax.device_get(
            trainer.evaluate(ls.agent, rng_eval, num_envs=config.eval_envs, residual=True)
        )
        row = {"env_steps": int(ls.env_steps), **{k: float(v) for k, v in ev.items()}, **recent}
        history.append(row)
        log(json.dumps(row))

    if not history:  # the base policy's figures (the residual starts at zero)
        evaluate(ls, {})
    bar = tqdm.tqdm(
        total=config.steps, initial=min(int(ls.env_steps), config.steps), unit="step",
        unit_scale=True, disable=not progress, desc="finetune",
    )  # fmt: skip
    sums, chunks, t0, next_eval = None, 0, time.perf_counter(), history[-1]["env_steps"]
    next_eval += config.eval_every
    while int(ls.env_steps) < config.steps:
        ls, m = trainer.run_chunk(ls)
        m = jax.device_get(m)
        chunks += 1
        sums = m if sums is None else {k: sums[k] + m[k] for k in m}
        rate = chunks * per_chunk / (time.perf_counter() - t0)
        ep = max(float(m["episodes"]), 1.0)
        bar.update(per_chunk)
        bar.set_postfix(steps_s=f"{rate:.0f}", success=f"{float(m['successes']) / ep:.2f}")
        steps = int(ls.env_steps)
        if steps >= next_eval or steps >= config.steps:
            n = max(float(sums["episodes"]), 1.0)
            recent = {
                "train_success": float(sums["successes"]) / n,
                "train_failure": float(sums["failures"]) / n,
                "return": float(sums["returns"]) / n,
                "reward": float(sums["reward"]) / chunks,
                "q": float(sums["q"]) / chunks,
                "critic_loss": float(sums["critic_loss"]) / chunks,
                "explore_residual_norm": float(sums["residual_norm"]) / chunks,
                "std": float(m["std"]),
                "steps_per_s": rate,
            }
            evaluate(ls, recent)
            sums, next_eval = None, next_eval + config.eval_every
            chunks, t0 = 0, time.perf_counter()
            # A checkpoint at every evaluation too, so that a resumed run keeps its history.
            save_state(out / "state", ls, history)
        elif chunks % config.checkpoint_every == 0:
            save_state(out / "state", ls, history)
    bar.close()
    save_state(out / "state", ls, history)
    (out / "history.json").write_text(json.dumps(history, indent=2))
    plot_history(out / "curves.png", history)
    return agent, ls.agent, history


def final_agent(
    out_dir, env: loop_lib.ResidualEnv, agent_config: drq_lib.DrQConfig,
    loop_config: loop_lib.LoopConfig, lowdim_size: int, in_mean=None, in_std=None,
) -> drq_lib.AgentState:  # fmt: skip
    """The agent state (actor, critic, targets, optimisers) of a finished `finetune_stage`
    in `out_dir`, for training on from it."""
    agent, agent_state = drq_lib.make(agent_config, lowdim_size, jax.random.PRNGKey(0),
                                      in_mean, in_std)  # fmt: skip
    trainer = loop_lib.Trainer(env, agent, loop_config)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), agent_state)
    restored = restore_state(pathlib.Path(out_dir) / "state", abstract)
    if restored is None:
        raise FileNotFoundError(f"no fine-tuning checkpoint in {out_dir}/state")
    return restored[0].agent


def plot_history(path: str | pathlib.Path, history: list[dict]) -> pathlib.Path:
    """Success (evaluation and training), episode return, Q and residual norm against env
    steps."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    steps = np.asarray([r["env_steps"] for r in history])
    panels = (
        ("success", ("success", "train_success")),
        ("episode return", ("return",)),
        ("Q", ("q",)),
        ("residual norm", ("residual_norm", "explore_residual_norm")),
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3))
    for ax, (title, keys) in zip(axes, panels, strict=True):
        for key in keys:
            pts = [(s, r[key]) for s, r in zip(steps, history, strict=True) if key in r]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker=".", label=key)
        ax.set_title(title)
        ax.set_xlabel("environment steps")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


# -- Deployed residuals --------------------------------------------------------------------------


def save_residuals(
    path, agent_config: drq_lib.DrQConfig, lowdim_size: int, stacked, meta: dict | None = None
) -> None:
    """Save K stages' deployed residuals (`drq.Deployed` stacked on axis 0) at `path`, with the
    agent's config, so that `load_residuals` rebuilds them alone."""
    path = pathlib.Path(path)
    info = {
        "agent_config": dataclasses.asdict(agent_config),
        "lowdim_size": lowdim_size,
        "n_stages": int(jax.tree.leaves(stacked)[0].shape[0]),
        **(meta or {}),
    }
    with checkpoint.manager(path) as mgr:
        mgr.save(
            0,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(stacked), meta=ocp.args.JsonSave(info)
            ),
        )
        mgr.wait_until_finished()


def load_residuals(path) -> tuple[drq_lib.DrQ, drq_lib.Deployed, dict]:
    """(agent, stacked deployed residuals (K, ...), metadata) from `save_residuals`."""
    path = pathlib.Path(path)
    with checkpoint.manager(path) as mgr:
        step = mgr.latest_step()
        if step is None:
            raise FileNotFoundError(f"no finished residual checkpoint in {path}")
        meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        raw = meta["agent_config"]
        cfg = drq_lib.DrQConfig(**{k: tuple(v) if isinstance(v, list) else v
                                   for k, v in raw.items()})  # fmt: skip
        agent, state = drq_lib.make(cfg, meta["lowdim_size"], jax.random.PRNGKey(0))
        one = drq_lib.deployed(state)
        k = meta["n_stages"]
        target = jax.tree.map(lambda x: jax.ShapeDtypeStruct((k, *x.shape), x.dtype), one)
        stacked = mgr.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))
        )["state"]
    return agent, stacked, meta
