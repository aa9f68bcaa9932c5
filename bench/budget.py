"""The compiled cost of every program the GPU spends its time in, at the paper's shapes, and a
check of it against the checked-in table `docs/bench/budget.json`.

Each program is compiled, not run: XLA's `cost_analysis()` (flops, bytes accessed) and
`memory_analysis()` (argument, output and temporary bytes) of the compiled program, plus the
contact slots and constraint rows of each scene. XLA counts a loop's body once, whatever its trip
count, so a figure is the cost of one pass through every loop body (one substep of a control step,
one solver iteration, one planner iteration): a bigger body shows, more iterations do not.

  python bench/budget.py                     # compile every program, print one JSON line each
  python bench/budget.py --check             # and exit 1 if a figure rose > 20 % above the table
  python bench/budget.py --update            # write the table (a commit of its own, saying why)
  python bench/budget.py --markdown          # the table beside its GPU figures, for the docs
  python bench/budget.py --programs step/threading --time 5 --out r.jsonl   # GPU: time calls

Programs (the preset `paper` of rgen_jax/pipeline/config.py; every task-dependent one on
Threading):
  step/<task>   one control step of `AutoResetEnv` at 4096 environments, no cameras (5 tasks);
  generate      one skill-mode generation batch at `gen_batch` (2304) from 10 source demos;
  rl            one residual-RL chunk (`Trainer.run_chunk`) at `rl_envs` with `rl_updates`
                updates of `rl_batch` per iteration, image observations;
  eval          the evaluation rollout (`evaluation.make_rollout`) at `eval_batch`, every
                variant, image observations;
  bc/<kind>     one behaviour-cloning update of the pose, skill and termination models.
The source demos are synthetic (every pose the identity, `SOURCE_STEPS` steps per stage): only
their shapes enter a compiled program. On a CPU the programs compile at LLVM -O0
(`jax_disable_most_optimizations`): XLA's HLO passes, which decide both analyses, run as at -O2,
and the figures are the same (checked: step/threading), at two thirds of the compile time.
"""

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import pathlib
import sys
import time

import rgen_jax  # noqa: F401 (sets XLA's CPU flags before JAX starts)

ROOT = pathlib.Path(__file__).resolve().parent.parent
TABLE = ROOT / "docs" / "bench" / "budget.json"
TASKS = ("threading", "coffee", "three_piece_assembly", "nut_assembly", "coffee_preparation")
# Longest compile first, so that two workers finish together.
PROGRAMS = ("eval", "generate", "rl", *(f"step/{t}" for t in TASKS), "bc/skill", "bc/pose",
            "bc/term")  # fmt: skip
CHECKED = ("flops", "bytes_accessed", "temp_bytes")
TOLERANCE = 0.20
STEP_BATCH = 4096
SOURCE_DEMOS = 10
SOURCE_STEPS = 120
BC_ROWS = 65536  # training-set rows of one model kind (1000 demos of Threading: about 60k)


# -- The programs -------------------------------------------------------------------------------


def _abstract(tree):
    import jax  # noqa: PLC0415

    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree)


def synthetic_sources(task, n: int = SOURCE_DEMOS, steps: int = SOURCE_STEPS):
    """`n` source demos of `steps` steps per stage, every pose the identity: the shapes of
    `demos.source.task_sources`, without collecting demos."""
    import jax.numpy as jnp  # noqa: PLC0415

    from rgen_jax.demos import source as src_lib  # noqa: PLC0415

    k = len(task.stages())
    eye = jnp.eye(4)
    return src_lib.SourceSegments(
        T_world_eef=jnp.broadcast_to(eye, (n, k, steps, 4, 4)),
        gripper=-jnp.ones((n, k, steps)),
        length=jnp.full((n, k), steps, jnp.int32),
        T_world_obj=jnp.broadcast_to(eye, (n, k, 4, 4)),
        start=jnp.zeros((n, k), jnp.int32),
        T_eef_held=jnp.broadcast_to(eye, (n, k, 4, 4)),
        carried=jnp.asarray([s.carried for s in task.stages()]),
    )


def untrained_policy(cfg, task):
    """(HSP, Models) of the run settings `cfg` with freshly initialised models and every part
    present (zero residuals, success predictors off): the evaluation program's shapes."""
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415
    from flax import nnx  # noqa: PLC0415

    from rgen_jax import pipeline  # noqa: PLC0415
    from rgen_jax.pipeline import runtime  # noqa: PLC0415
    from rgen_jax.policy import hsp as hsp_lib  # noqa: PLC0415
    from rgen_jax.policy import networks as nets  # noqa: PLC0415

    ncfg = pipeline.net_config(cfg, task)
    cams = task.cameras if ncfg.cameras else ()
    task.env_config = dataclasses.replace(task.env_config, cameras=cams, terminate_on_success=False)
    env = task.make_env()
    obs = jax.eval_shape(lambda key: env.reset(key).obs, jax.random.PRNGKey(0))
    size = jax.eval_shape(lambda o: nets.lowdim_vector(o, ncfg.lowdim), obs).shape[0]
    n_stages = len(task.stages())
    graphdefs, states = {}, {}
    for kind in (nets.POSE, nets.SKILL, nets.TERM):
        models = [nets.HSPNet(kind, ncfg, size, nnx.Rngs(k)) for k in range(n_stages)]
        graphdefs[kind], states[kind] = nnx.split(models[0])[0], runtime.stack_models(models)
    policy = hsp_lib.HSP(task, env, synthetic_sources(task), graphdefs, ncfg)
    models = hsp_lib.Models(pose=states["pose"], skill=states["skill"], term=states["term"])
    policy.residual, zero = runtime.zero_residuals(cfg, policy, models)
    template = runtime.success_models(cfg, policy)
    policy.graphdefs[nets.SUCCESS] = nnx.split(template[0])[0]
    models = models.replace(residual=zero, pose_ft=models.pose, term_ft=models.term,
                            success=runtime.stack_models(template),
                            success_on=jnp.zeros(n_stages, bool))  # fmt: skip
    return policy, models


def scene_counts(data) -> dict:
    """Contact slots and constraint rows of one environment's (or a batch's) MJX data."""
    return {"contact_slots": int(data._impl.contact.dist.shape[-1]),
            "constraint_rows": int(data._impl.efc_J.shape[-2])}  # fmt: skip


def build_step(task_name: str, batch: int, concrete: bool):
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    import tasks  # noqa: PLC0415
    from rgen_jax.sim import AutoResetEnv, Env, EnvConfig  # noqa: PLC0415
    from tasks.common import box_scene  # noqa: PLC0415

    cfg = EnvConfig(cameras=(), horizon=10**9, terminate_on_success=False)
    if task_name == "box":  # the test scene, as the tests' `env` fixture builds it
        env = Env(box_scene(), EnvConfig(cameras=(), horizon=1000), objects=("box",))
    else:
        env = tasks.make(task_name, "D2", env_config=cfg).make_env()
    venv = AutoResetEnv(env, batch)
    key = jax.random.PRNGKey(0)
    state = jax.jit(venv.reset)(key) if concrete else jax.eval_shape(venv.reset, key)
    action = jnp.zeros((batch, 7))
    args = (state, action if concrete else _abstract(action))
    return jax.jit(venv.step), args, {"batch": batch, **scene_counts(state.data)}


def build_generate(cfg, concrete: bool):
    import jax  # noqa: PLC0415

    import tasks  # noqa: PLC0415
    from rgen_jax.datagen import run as gen  # noqa: PLC0415
    from rgen_jax.datagen import skill  # noqa: PLC0415

    task = tasks.make(cfg.task, cfg.variant)
    task.env_config = dataclasses.replace(task.env_config, cameras=(), terminate_on_success=False)
    config = skill.SkillGenConfig(selection=task.source_selection, nearest_k=task.nearest_k,
                                  action_noise=cfg.action_noise)  # fmt: skip
    fn = gen.make_batch_fn(task, synthetic_sources(task), "skill", config)
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.gen_batch)
    shapes = {"batch": cfg.gen_batch, "sources": SOURCE_DEMOS, "source_steps": SOURCE_STEPS}
    return jax.jit(fn), (keys if concrete else _abstract(keys),), shapes


def build_eval(cfg, concrete: bool):
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    import tasks  # noqa: PLC0415
    from rgen_jax.policy import evaluation  # noqa: PLC0415
    from rgen_jax.policy import hsp as hsp_lib  # noqa: PLC0415

    task = tasks.make(cfg.task, cfg.variant)
    policy, models = untrained_policy(cfg, task)
    horizon = cfg.horizon or task.horizon
    trace = cfg.videos * len(cfg.variants)
    rollout = evaluation.make_rollout(policy, horizon, trace=trace, record=cfg.record_slots)
    n = cfg.eval_batch
    md = hsp_lib.modes([hsp_lib.VARIANTS[cfg.variants[i % len(cfg.variants)]] for i in range(n)])
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    capture = jnp.asarray(-1, jnp.int32)
    args = (models, md, keys, capture)
    if not concrete:
        args = _abstract(args)
    fn = jax.jit(rollout)
    return fn, args, {"batch": n, "horizon": horizon, "variants": len(cfg.variants)}


def build_rl(cfg, concrete: bool):
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    import tasks  # noqa: PLC0415
    from rgen_jax.pipeline import config as config_lib  # noqa: PLC0415
    from rgen_jax.pipeline import runtime  # noqa: PLC0415
    from rgen_jax.rl import drq, loop, skill  # noqa: PLC0415

    task = tasks.make(cfg.task, cfg.variant)
    policy, models = untrained_policy(cfg, task)
    stage = config_lib.finetune_stage_ids(cfg, task)[0]
    pool = cfg.rl_pool
    # Start states from fresh resets: only their shapes matter to the compiled program (the
    # fine-tuning step draws them from HSP rollouts).
    keys = jax.random.split(jax.random.PRNGKey(0), pool)

    def start(key):
        s = policy.env.reset(key)
        return skill.Starts(env=s, hsp=policy.init(key, s))

    if concrete:
        starts = jax.jit(jax.vmap(start))(keys)
    else:  # zeros of the same shapes: rendering 2048 resets would cost minutes on a CPU
        starts = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype),
                              jax.eval_shape(jax.vmap(start), keys))  # fmt: skip
    budget = 2 * SOURCE_STEPS
    env = skill.skill_env(policy, models, stage, starts, budget)
    agent_cfg, loop_cfg, _ = config_lib.rl_configs(cfg, policy.net_config)
    stats = runtime.skill_stats(policy, models)[stage]
    agent, agent_state = drq.make(agent_cfg, int(stats[0].shape[0]), jax.random.PRNGKey(1),
                                  *stats)  # fmt: skip
    trainer = loop.Trainer(env, agent, loop_cfg)
    key = jax.random.PRNGKey(2)
    ls = trainer.init(key, agent_state) if concrete else jax.eval_shape(trainer.init, key,
                                                                       agent_state)  # fmt: skip
    shapes = {"envs": cfg.rl_envs, "batch": cfg.rl_batch, "updates": cfg.rl_updates,
              "capacity": cfg.rl_capacity, "chunk": cfg.rl_chunk, "pool": pool,
              "stage": task.stages()[stage].name}  # fmt: skip
    return trainer.run_chunk, (ls,), shapes


def build_bc(cfg, kind: str, concrete: bool):
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415
    from flax import nnx  # noqa: PLC0415

    import tasks  # noqa: PLC0415
    from rgen_jax import pipeline  # noqa: PLC0415
    from rgen_jax.pipeline import steps  # noqa: PLC0415
    from rgen_jax.policy import bc  # noqa: PLC0415
    from rgen_jax.policy import networks as nets  # noqa: PLC0415

    task = tasks.make(cfg.task, cfg.variant)
    ncfg = pipeline.net_config(cfg, task)
    task.env_config = dataclasses.replace(task.env_config, cameras=task.cameras if ncfg.cameras
                                          else (), terminate_on_success=False)  # fmt: skip
    env = task.make_env()
    obs = jax.eval_shape(lambda key: env.reset(key).obs, jax.random.PRNGKey(0))
    size = jax.eval_shape(lambda o: nets.lowdim_vector(o, ncfg.lowdim), obs).shape[0]
    rows = BC_ROWS
    # The training set as shapes unless it is run: 64k rows of three cameras are 4 GB.
    make = jnp.zeros if concrete else jax.ShapeDtypeStruct
    data = {"obs": {k: make((rows, *obs[k].shape), obs[k].dtype)
                    for k in ncfg.cameras + ncfg.lowdim}}  # fmt: skip
    target = {nets.POSE: ("T_init", (rows, 4, 4), jnp.float32),
              nets.SKILL: ("action", (rows, 7), jnp.float32),
              nets.TERM: ("label", (rows,), jnp.bool_)}[kind]  # fmt: skip
    data[target[0]] = make(*target[1:])
    model = nets.HSPNet(kind, ncfg, size, nnx.Rngs(0))
    graphdef, params, stats = nnx.split(model, nnx.Param, nets.Stat)
    bcfg = steps.bc_config(cfg, cfg.bc_steps, cfg.seed, bool(ncfg.cameras))
    program = bc._Program(graphdef, bc.make_loss(kind, ncfg), tuple(ncfg.cameras), bcfg.batch_size,
                          bcfg.log_every, bcfg.lr, bcfg.weight_decay, bcfg.grad_clip,
                          bcfg.augment_pad)  # fmt: skip
    carry = (params, program.optimizer().init(params))
    args = (carry, jax.random.PRNGKey(0), stats, jnp.int32(rows), {}, jnp.float32(1.0))
    if not concrete:
        args = _abstract(args)
    args = (*args[:3], data, *args[3:])
    fn = jax.jit(lambda *a: bc._one_step(program, *a))
    return fn, args, {"batch": bcfg.batch_size, "rows": rows}


def build(name: str, concrete: bool = False, batch: int = STEP_BATCH):
    """(jitted function, its arguments (abstract unless `concrete`), sizes) of program `name`;
    `batch`: the environments of a `step/<scene>` program ("step/box": the test scene)."""
    from rgen_jax import pipeline  # noqa: PLC0415

    cfg = pipeline.resolve("paper", {})
    if name.startswith("step/"):
        return build_step(name.split("/", 1)[1], batch, concrete)
    if name.startswith("bc/"):
        return build_bc(cfg, name.split("/", 1)[1], concrete)
    builders = {"generate": build_generate, "eval": build_eval, "rl": build_rl}
    return builders[name](cfg, concrete)


# -- Measuring ----------------------------------------------------------------------------------


def analyse(compiled) -> dict:
    """The figures the budget keeps of one compiled program."""
    cost = compiled.cost_analysis() or {}
    if isinstance(cost, list):  # older JAX: one dict per program
        cost = cost[0] if cost else {}
    mem = compiled.memory_analysis()
    return {
        "flops": float(cost.get("flops", 0.0)),
        "bytes_accessed": float(cost.get("bytes accessed", 0.0)),
        "argument_bytes": int(mem.argument_size_in_bytes),
        "output_bytes": int(mem.output_size_in_bytes),
        "temp_bytes": int(mem.temp_size_in_bytes),
    }


def measure(name: str, time_calls: int = 0, **build_args) -> dict:
    """Compile program `name` and analyse it; with `time_calls`, also run it that many times
    after a first call (on real inputs) and record the mean wall time per call. JAX's settings
    are restored afterwards."""
    import jax  # noqa: PLC0415

    fast = jax.default_backend() == "cpu" and not time_calls
    opts = jax.config.values
    old = (opts["jax_disable_most_optimizations"], opts["jax_default_matmul_precision"])
    jax.config.update("jax_disable_most_optimizations", fast or old[0])
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        t0 = time.perf_counter()
        fn, args, shapes = build(name, concrete=bool(time_calls), **build_args)
        t1 = time.perf_counter()
        lowered = fn.lower(*args)
        t2 = time.perf_counter()
        compiled = lowered.compile()
        t3 = time.perf_counter()
        # A bounded job that is cut off while timing keeps what it learnt.
        print(f"budget: {name} compiled in {t3 - t2:.0f} s", file=sys.stderr, flush=True)
    finally:
        jax.config.update("jax_disable_most_optimizations", old[0])
        jax.config.update("jax_default_matmul_precision", old[1])
    row = {"program": name, **shapes, **analyse(compiled), "build_s": round(t1 - t0, 1),
           "lower_s": round(t2 - t1, 1), "compile_s": round(t3 - t2, 1)}  # fmt: skip
    if time_calls:
        if name == "rl":  # the chunk donates its state: each call feeds the next
            (state,) = args
            state = jax.block_until_ready(compiled(state)[0])
            t = time.perf_counter()
            for _ in range(time_calls):
                state, m = compiled(state)
            jax.block_until_ready(m)
        else:
            jax.block_until_ready(compiled(*args))
            t = time.perf_counter()
            for _ in range(time_calls):
                out = compiled(*args)
            jax.block_until_ready(out)
        row["ms_per_call"] = round((time.perf_counter() - t) / time_calls * 1e3, 2)
        stats = jax.devices()[0].memory_stats() or {}
        if "peak_bytes_in_use" in stats:
            row["peak_bytes"] = int(stats["peak_bytes_in_use"])
    row["device"] = jax.devices()[0].device_kind
    return row


def _worker(name: str, time_calls: int) -> dict:
    try:
        return measure(name, time_calls)
    except Exception as err:  # noqa: BLE001 (a program that fails to build or compile is a row)
        return {"program": name, "error": f"{type(err).__name__}: {str(err)[:400]}"}


def run_all(names, jobs: int, time_calls: int = 0, log=print) -> dict[str, dict]:
    """Measure `names` in `jobs` worker processes (started fresh, so that a worker's JAX
    settings are the budget's own)."""
    rows = {}
    if jobs <= 1:
        for n in names:
            rows[n] = _worker(n, time_calls)
            log(json.dumps(rows[n]))
        return rows
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = {pool.submit(_worker, n, time_calls): n for n in names}
        for f in concurrent.futures.as_completed(futures):
            rows[futures[f]] = f.result()
            log(json.dumps(rows[futures[f]]))
    return {n: rows[n] for n in names}


# -- The table and its check --------------------------------------------------------------------


def compare(table: dict, rows: dict[str, dict], tolerance: float = TOLERANCE) -> list[str]:
    """One line per failure: a program whose flops, bytes accessed or temporary bytes rose more
    than `tolerance` above the table's, one the table lacks, one that failed to compile."""
    problems = []
    for name, row in rows.items():
        if "error" in row:
            problems.append(f"{name}: failed: {row['error']}")
            continue
        ref = table.get("programs", {}).get(name)
        if ref is None:
            problems.append(f"{name}: not in the table (python bench/budget.py --update)")
            continue
        for key in CHECKED:
            new, old = float(row[key]), float(ref[key])
            if new > old * (1 + tolerance):
                problems.append(f"{name}: {key} {_fmt(new)} is {new / old - 1:+.0%} over the "
                                f"table's {_fmt(old)} (limit {tolerance:+.0%})")  # fmt: skip
    return problems


def _fmt(x: float) -> str:
    for unit, size in (("T", 1e12), ("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= size:
            return f"{x / size:.3g}{unit}"
    return f"{x:.3g}"


def settings() -> dict:
    import jax  # noqa: PLC0415
    import mujoco  # noqa: PLC0415

    return {
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "date": time.strftime("%Y-%m-%d"),
    }


def write_table(path: pathlib.Path, rows: dict[str, dict], old: dict) -> None:
    """The table of `rows`, keeping the old table's GPU figures (entered by hand, with their
    sources), written atomically."""
    keep = ("flops", "bytes_accessed", "argument_bytes", "output_bytes", "temp_bytes",
            "compile_s")  # fmt: skip
    programs = {}
    for name, row in rows.items():
        if "error" in row:
            raise SystemExit(f"error: {name} did not compile, the table is left as it is: "
                             f"{row['error']}")  # fmt: skip
        sizes = {k: v for k, v in row.items() if k not in keep and k not in (
            "program", "device", "build_s", "lower_s")}  # fmt: skip
        programs[name] = {**{k: row[k] for k in keep}, "sizes": sizes}
    table = {"settings": settings(), "programs": programs, "gpu": old.get("gpu", {})}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(table, indent=1) + "\n")
    tmp.replace(path)


def markdown(table: dict) -> str:
    """The table as Markdown: the CPU figures of each program beside its GPU figures, with the
    bytes accessed per millisecond of a GPU call where one was timed."""
    lines = [
        "| program | sizes | GFLOP | GB accessed | argument GB | temporary GB | CPU compile s "
        "| GPU: card, date, figure | GPU ms per call | CPU GB accessed per GPU s "
        "| the GPU's XLA: GFLOP, GB accessed, temporary GB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in table["programs"].items():
        sizes = ", ".join(f"{k} {v}" for k, v in row["sizes"].items())
        gpu = table.get("gpu", {}).get(name) or [{}]
        for i, g in enumerate(gpu):
            cpu = [f"{row['flops'] / 1e9:.1f}", f"{row['bytes_accessed'] / 1e9:.1f}",
                   f"{row['argument_bytes'] / 1e9:.2f}", f"{row['temp_bytes'] / 1e9:.2f}",
                   f"{row['compile_s']:.0f}"]  # fmt: skip
            ms = g.get("ms_per_call")
            rate = f"{row['bytes_accessed'] / 1e9 / (ms / 1e3):.0f}" if ms else "-"
            card = f"{g['card']}, {g['date']}: {g['figure']}" if g else "-"
            head = [name, sizes, *cpu] if i == 0 else ["", "", *[""] * len(cpu)]
            x = g.get("xla")
            xla = "-" if not x else (f"{x['flops'] / 1e9:.1f}, {x['bytes_accessed'] / 1e9:.1f}, "
                                     f"{x['temp_bytes'] / 1e9:.2f}")  # fmt: skip
            cells = [*head, card, f"{ms:,.0f}" if ms else "-", rate, xla]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--programs",
        nargs="+",
        default=list(PROGRAMS),
        choices=PROGRAMS,
        metavar="NAME",
        help=f"default: all ({', '.join(PROGRAMS)})",
    )
    p.add_argument("--check", action="store_true", help=f"fail on a rise over {TOLERANCE:.0%}")
    p.add_argument("--update", action="store_true", help=f"write {TABLE.relative_to(ROOT)}")
    p.add_argument("--table", type=pathlib.Path, default=TABLE)
    p.add_argument("--jobs", type=int, default=2, help="programs compiled at once")
    p.add_argument(
        "--time",
        type=int,
        default=0,
        metavar="N",
        help="also run each program N times on real inputs (a GPU)",
    )
    p.add_argument("--out", help="append the JSON lines here")
    p.add_argument(
        "--markdown",
        action="store_true",
        help="print the table as Markdown (docs/benchmarks.md), compiling nothing",
    )
    args = p.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(args.table.read_text())))
        return 0
    if args.jobs < 1 or args.time < 0:
        p.error("--jobs must be >= 1 and --time >= 0")
    if args.update and (args.time or set(args.programs) != set(PROGRAMS)):
        p.error("--update writes the whole table: every program, without --time")
    table = {}
    if args.check or args.update:
        if args.table.exists():
            try:
                table = json.loads(args.table.read_text())
            except json.JSONDecodeError as err:
                p.exit(2, f"error: {args.table} is not valid JSON: {err}\n")
        elif args.check:
            p.exit(2, f"error: {args.table} not found (python bench/budget.py --update)\n")

    def log(line):
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")

    t0 = time.perf_counter()
    rows = run_all(args.programs, args.jobs, args.time, log)
    print(f"budget: {len(rows)} programs in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.update:
        write_table(args.table, rows, table)
        print(f"budget: wrote {args.table}", file=sys.stderr)
    if args.check:
        problems = compare(table, rows)
        for line in problems:
            print(f"budget: {line}", file=sys.stderr)
        if problems:
            return 1
        print(f"budget: every figure within {TOLERANCE:.0%} of {args.table}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
