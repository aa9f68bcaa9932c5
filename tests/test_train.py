"""train.py end to end on the smoke preset; resumption; checkpoints; evaluate.py; bad input."""

import csv
import dataclasses
import json
import pathlib
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import evaluate
import tasks
import train
from rgen_jax import experiments, pipeline
from rgen_jax.demos import hdf5
from rgen_jax.experiments import __main__ as experiments_cli
from rgen_jax.policy import checkpoint, e2e
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import distill, drq, finetune, skill

# One generated demo keeps the CPU run short: generation stops after its first batch of two
# attempts, at D0 with this seed both successful. The evaluation runs the teacher's variants
# (one plan per stage): the learned predictor of one demo replans at most steps, seconds each on
# a CPU (replanning has its own tests in test_hsp.py). Every stage gets both distillation
# iterations; the grasp's termination is fine-tuned, not the thread's, so the refine step (the
# thread skill trained again with its new termination, `test_refine_trains_on_...`) is skipped
# here: its RL programs would compile a second time. Two evaluation jobs make every rollout
# batch two episodes: one batch per distillation iteration, termination fine-tuning and
# start-state collection (one start state is all the residual RL needs here). A 100-step
# horizon cuts the rollouts to a third (about 35 s each at 300 steps on 2 cores) and still
# sees the thread stage start (after 55-60 steps). Behaviour cloning takes 2000 steps (the
# preset's 6000 are for task success, which this one-demo run does not look for).
SMOKE = ["--task", "threading", "--preset", "smoke", "--steps", "all", "--set", "num_generate=1",
         "--set", "gen_batch=2", "--set", "eval_episodes=1", "--set", "horizon=100",
         "--set", "variants=hsp_priv,reinforcegen_priv", "--set", "distill_stages=all",
         "--set", "term_stages=grasp_needle", "--set", "distill_episodes=2",
         "--set", "term_episodes=2", "--set", "rl_pool=1",
         "--set", "bc_steps=2000"]  # fmt: skip


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, threading_d0_source):
    # The source demos are the run's shared scripted collection (conftest.py): the pipeline
    # copies them instead of collecting its own.
    root = tmp_path_factory.mktemp("runs") / "threading_smoke"
    assert train.main([*SMOKE, "--source", str(threading_d0_source), "--run", str(root)]) == 0
    return root


@pytest.mark.slow
def test_smoke_pipeline_writes_every_artifact(smoke_run):
    root = smoke_run
    for rel in (
        "config.json",
        "source.hdf5",
        "generated.hdf5",
        "generated.stats.json",
        "models/pose",
        "models/skill",
        "models/term",
        "models/history.json",
        "models/losses.png",
        "models/residual",
        "models/pose_distilled",
        "distill/report.json",
        "models/success",
        "models/term_finetuned",
        "terms/report.json",
        "finetune/thread/starts.npz",
        "finetune/thread/history.json",
        "finetune/thread/curves.png",
        "finetune/thread/residual",
        "eval/results.md",
        "eval/results.csv",
        "eval/results.json",
    ):
        assert (root / rel).exists(), rel
    assert list((root / "eval" / "videos").glob("*.gif"))
    res = json.loads((root / "eval" / "results.json").read_text())["results"]
    assert set(res) == {"hsp_priv", "reinforcegen_priv"}
    for r in res.values():
        assert 0.0 <= r["success"] <= 1.0 and r["episodes"] == 1
        assert r["plans_per_episode"] >= 1.0  # every episode planned its first connect segment
    history = json.loads((root / "models" / "history.json").read_text())
    assert {"pose/grasp_needle", "skill/thread", "term/thread"} <= set(history)
    # Residual RL of the thread skill (the paper's Table 6): the base row, then the end.
    rl = json.loads((root / "finetune" / "thread" / "history.json").read_text())
    assert [r["env_steps"] for r in rl] == [0, 100] and rl[0]["residual_norm"] == 0.0
    assert {"success", "q", "critic_loss", "steps_per_s"} <= set(rl[-1])
    assert not (root / "finetune" / "grasp_needle").exists()
    # Pose distillation: the teacher's rollouts, then the student's, with a held-out share.
    report = json.loads((root / "distill" / "report.json").read_text())
    for stage in ("grasp_needle", "thread"):
        row = report[stage]
        assert row["second_iteration"]
        for key in ("bc", "iteration_1"):
            assert row[key]["samples"] == row["held_out_samples"], (stage, key)
    grasp = report["grasp_needle"]
    assert grasp["teacher_samples"] > 0 and grasp["student_samples"] > 0
    assert np.isfinite(grasp["iteration_2"]["pos_err_m"])
    assert "NaN" not in (root / "distill" / "report.json").read_text()
    # Termination fine-tuning: the grasp's terminations in the fine-tuned rollouts, sorted by
    # the rule, every stage's classifier trained on; no fine-tuned skill has a fine-tuned
    # termination, so nothing is refined.
    report = json.loads((root / "terms" / "report.json").read_text())
    assert set(report) == {"grasp_needle", "thread", "wall_s"}
    assert not report["thread"]["fine_tuned"]
    assert not (root / "models" / "residual_refined").exists()
    # Every attempt's plan either succeeded or failed for exactly one recorded reason.
    stats = json.loads((root / "generated.stats.json").read_text())
    for stage, ok in stats["plan_success"].items():
        why = [stats["plan_failure"][k][stage] for k in ("ik", "rrt", "budget")]
        assert min(why) >= 0.0 and abs(ok + sum(why) - 1.0) < 1e-9, (stage, ok, why)


@pytest.mark.slow
def test_table1_summary_reads_a_finished_run(smoke_run):
    """bench/table1_summary.py (the GPU Table 1 job's one line per task) on a real run directory:
    the last validation record of every model, per-model times from the log, the results."""
    log = smoke_run.parent / "train.log"
    log.write_text("[train] pose/grasp_needle: 2.5 s\n[train] skill/thread: 1.0 s\n")
    script = pathlib.Path(__file__).parent.parent / "bench" / "table1_summary.py"
    out = subprocess.run(
        [sys.executable, str(script), str(smoke_run), str(smoke_run / "eval"), "--log", str(log)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    row = json.loads(out)
    history = json.loads((smoke_run / "models" / "history.json").read_text())
    assert row["bc_final"] == {name: records[-1] for name, records in history.items()}
    assert row["bc_wall_s"] == {"pose/grasp_needle": 2.5, "skill/thread": 1.0}
    assert set(row["results"]) == {"hsp_priv", "reinforcegen_priv"}
    assert row["finetune"]["thread"]["before"]["env_steps"] == 0
    assert row["generate"] == json.loads((smoke_run / "generated.stats.json").read_text())
    assert set(row["distill"]) == {"grasp_needle", "thread", "wall_s"} and "terms" in row
    # Table 1 from the run: ours beside the paper's, with the Wilson interval of 1 episode.
    script = script.with_name("table1_table.py")
    table = subprocess.run([sys.executable, str(script), str(smoke_run)], capture_output=True,
                           text=True, check=True).stdout  # fmt: skip
    lines = table.splitlines()
    assert lines[0].startswith("| success (%), ours (paper) | Nut Assem. | Threading |")
    assert "| HSP-Priv | - (86.20) | 0.0 [0.0, 79.3] (54.27) |" in table
    assert lines[3].startswith("| ReinforceGen-Priv |") and lines[-1].endswith("- (84.60) |")


@pytest.mark.slow
def test_generated_skill_data_starts_each_skill_at_its_initiation_pose(smoke_run):
    """Skill mode: each stage's connect segment ends at the planned initiation pose (within the
    joint controller's settling error) and the first skill grasps the needle."""
    demos, args = hdf5.read_demos(smoke_run / "generated.hdf5")
    assert args["generation"]["mode"] == "skill"
    demo = demos[0]
    info = demo["skill_info"]
    eef = np.asarray(demo["datagen_info"]["eef_pose"])
    gen = args["generation"]
    connect, settle = gen["planner"]["steps"], gen["settle_steps"]
    for k in range(2):
        # Every stage is its connect segment (phase 0: the path, then `settle` steps), then the
        # skill (1), then holding (2).
        ph = info["phase"][info["stage"] == k]
        assert ph[0] == 0 and np.all(np.diff(ph) >= 0)
        assert settle < (ph == 0).sum() <= connect
        first = int(np.argmax((info["phase"] == 1) & (info["stage"] == k)))
        err = np.linalg.norm(eef[first, :3, 3] - info["init_pose"][k, :3, 3])
        assert err < 0.02, (k, err)
    grasp = np.asarray(demo["datagen_info"]["subtask_term_signals"]["grasp_needle"])
    assert grasp[info["stage"] == 0].any()


@pytest.mark.slow
def test_second_run_skips_finished_steps_and_checkpoints_reload(smoke_run, capsys):
    before = {p: p.stat().st_mtime_ns for p in smoke_run.rglob("*") if p.is_file()}
    assert train.main([*SMOKE, "--run", str(smoke_run)]) == 0
    out = capsys.readouterr().out
    for step in train.STEPS:
        assert f"[{step}]" in out and "skipped" in out.split(f"[{step}]")[1].split("\n")[0]
    after = {p: p.stat().st_mtime_ns for p in smoke_run.rglob("*") if p.is_file()}
    assert before == after
    # The skill checkpoint rebuilds the policy alone and gives identical actions.
    cfg = pipeline.load_config(smoke_run)
    run = pipeline.Run(smoke_run, cfg)
    graphdef, stacked, ncfg, meta = checkpoint.load_stage_models(run.models / "skill")
    assert meta["n_stages"] == 2 and meta["obs"] == "state"
    task = tasks.make("threading", "D0")
    demos, _ = hdf5.read_demos(run.generated)
    obs = {k: jnp.asarray(np.asarray(demos[0]["obs"][k])[:5]) for k in ncfg.lowdim}
    graphdef2, stacked2, _, _ = checkpoint.load_stage_models(run.models / "skill")
    for k in range(len(task.stages())):
        a = jax.vmap(checkpoint.stage_model(graphdef, stacked, k))(obs)
        b = jax.vmap(checkpoint.stage_model(graphdef2, stacked2, k))(obs)
        np.testing.assert_array_equal(a, b)
        actions = jax.vmap(lambda o, n=ncfg: nets.gmm_mode(n, o))(a)
        assert actions.shape == (5, 7) and np.all(np.abs(actions) <= 1.0)


@pytest.mark.slow
def test_evaluate_cli_checks_its_input(smoke_run, tmp_path, capsys):
    """evaluate.py refuses unknown variants, empty sizes and runs without models, writing
    nothing. (A full evaluate.py run compiles the rollout again, minutes on a CPU: CI leaves it
    to the smoke pipeline, whose evaluation step is the same `pipeline.step_evaluate`.)"""
    out = tmp_path / "ev"
    run = str(smoke_run)
    assert evaluate.main(["--run", run, "--variants", "hsp,nope", "--out", str(out)]) == 2
    assert "unknown variants ['nope']" in capsys.readouterr().err
    assert evaluate.main(["--run", run, "--episodes", "0", "--out", str(out)]) == 2
    assert "must be >= 1" in capsys.readouterr().err
    assert evaluate.main(["--run", run, "--devices", "0", "--out", str(out)]) == 2
    assert "--devices 0" in capsys.readouterr().err
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.json").write_text((smoke_run / "config.json").read_text())
    assert evaluate.main(["--run", str(bare), "--out", str(out)]) == 2
    assert "run train.py first" in capsys.readouterr().err
    for kind in ("pose", "skill", "term"):  # models, but no fine-tuned skills
        shutil.copytree(smoke_run / "models" / kind, bare / "models" / kind)
    assert evaluate.main(["--run", str(bare), "--variants", "reinforcegen", "--out", str(out)]) == 2
    assert "finetune step first" in capsys.readouterr().err
    assert not out.exists()


def test_bad_flags_fail_cleanly(tmp_path, capsys):
    run = tmp_path / "r"
    assert train.main(["--task", "nope", "--run", str(run)]) == 2
    assert "unknown task" in capsys.readouterr().err
    assert train.main(["--task", "threading", "--preset", "huge", "--run", str(run)]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert train.main(["--task", "threading", "--set", "bc_stepz=3", "--run", str(run)]) == 2
    assert "unknown setting 'bc_stepz'" in capsys.readouterr().err
    assert train.main(["--task", "threading", "--set", "obs=lidar", "--run", str(run)]) == 2
    assert "obs must be" in capsys.readouterr().err
    assert train.main(["--task", "threading", "--set", "variants=hsp,foo", "--run", str(run)]) == 2
    assert "unknown variants" in capsys.readouterr().err
    assert train.main(["--task", "threading", "--devices", "9", "--run", str(run)]) == 2
    assert "--devices 9" in capsys.readouterr().err
    for setting, message in [("variant=D9", "unknown variant 'D9'"),
                             ("source_variant=D7", "unknown variant 'D7'"),
                             ("eval_batch=0", "eval_batch must be >= 1"),
                             ("bc_batch=-1", "bc_batch must be >= 1"),
                             ("bc_lr=0", "bc_lr must be > 0"),
                             ("hidden=0", "hidden must be"),
                             ("action_noise=-0.1", "action_noise must be >= 0"),
                             ("bc_obs_noise=-1", "bc_obs_noise must be >= 0"),
                             ("bc_val_fraction=1", "bc_val_fraction must be in"),
                             ("rl_envs=0", "rl_envs must be >= 1"),
                             ("rl_lr=0", "rl_lr must be > 0"),
                             ("rl_alpha=-1", "rl_alpha must be >= 0"),
                             ("rl_starts=hsp", "rl_starts must be"),
                             ("rl_stages=thread,weave", "not stages of threading"),
                             ("distill_stages=knit", "distill_stages ['knit'] are not"),
                             ("term_stages=knit", "term_stages ['knit'] are not"),
                             ("distill_rollout=hsp_priv", "distill_rollout must be"),
                             ("record_slots=0", "record_slots must be >= 1")]:  # fmt: skip
        assert train.main(["--task", "threading", "--set", setting, "--run", str(run)]) == 2
        assert message in capsys.readouterr().err, setting
    # A step run alone without what the step before it leaves is one error line.
    for steps, missing in [("evaluate", "models"), ("train", "generated.hdf5"),
                           ("generate", "source.hdf5"), ("finetune", "models"),
                           ("distill", "models"), ("terms", "residual")]:  # fmt: skip
        argv = ["--task", "threading", "--preset", "smoke", "--run", str(run), "--steps", steps]
        assert train.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and missing in err and err.count("\n") == 1, err
    assert not run.exists()  # nothing written for bad input
    # A run directory made with other settings is refused, not overwritten.
    assert train.main(["--task", "threading", "--preset", "smoke", "--run", str(run),
                       "--steps", "nothing"]) == 2  # fmt: skip
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"task": "threading", "num_generate": 5}))
    assert train.main(["--task", "threading", "--preset", "smoke", "--run", str(run)]) == 2
    assert "made with other settings" in capsys.readouterr().err
    assert evaluate.main(["--run", str(tmp_path / "missing")]) == 2
    assert "not a run directory" in capsys.readouterr().err


@pytest.mark.slow
def test_second_distillation_iteration_trains_on_the_students_own_rollouts(
    smoke_run, tmp_path, monkeypatch
):
    """The distill step's wiring: iteration 1 rolls out with the teacher planning, iteration
    2 with the first-iteration students predicting (`distill_rollout`), and the second
    iteration trains on the teacher's samples plus the states of the students' own rollouts
    (rollouts stood in by records whose `object` marks the iteration)."""
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir, ignore=shutil.ignore_patterns("pose_distilled"))
    cfg = pipeline.load_config(run_dir)
    run = pipeline.Run(run_dir, cfg)
    task = tasks.make("threading", "D0")
    policy, _ = pipeline.load_policy(run, task)
    monkeypatch.setattr(pipeline.runtime, "shared_rollout", lambda *a, **k: (policy, None, 2))
    demos, _ = hdf5.read_demos(run.generated)
    rollouts, trained = [], []

    def fake_collect(rollout, models, flags, episodes, batch, seed, log=print):
        mark = float(len(rollouts))  # 0: iteration 1's rollouts, 1: iteration 2's
        rollouts.append((dict(flags), models.pose))
        slots = 4
        obs = {k: np.repeat(np.asarray(demos[0]["obs"][k])[:1][None], slots, 1).repeat(
            episodes, 0) for k in policy.net_config.lowdim}  # fmt: skip
        obs["object"] = np.full_like(obs["object"], mark)
        recs = hsp_lib.Records(obs=obs, pose=np.tile(np.eye(4, dtype=np.float32),
                                                     (episodes, slots, 1, 1)),
                               label=np.zeros((episodes, slots), bool),
                               stage=np.tile(np.arange(slots) % 2, (episodes, 1)),
                               valid=np.ones((episodes, slots), bool))  # fmt: skip
        return None, {"connect": recs, "skill": recs}

    def fake_train(model, samples, config, log=None):
        trained.append(np.unique(samples["obs"]["object"]).tolist())
        model.pos_mean[...] = jnp.full(3, float(len(trained)))  # marks the trained model
        return model, []

    monkeypatch.setattr(distill, "collect", fake_collect)
    monkeypatch.setattr(distill, "train_student", fake_train)
    pipeline.step_distill(run, task, log=lambda s: None)
    (flags_1, pose_1), (flags_2, pose_2) = rollouts
    assert flags_1 == hsp_lib.VARIANTS["hsp_priv"]
    assert flags_2 == hsp_lib.VARIANTS[cfg.distill_rollout] and not flags_2.get("priv_pose")
    # The students' rollouts predict with the first iteration's models (marked 1 and 2).
    np.testing.assert_array_equal(jax.tree.leaves(pose_2["pos_mean"])[0][:, 0], [1.0, 2.0])
    assert not np.isin(jax.tree.leaves(pose_1["pos_mean"])[0][:, 0], [1.0, 2.0]).any()
    # Iteration 1 trains each stage on the teacher's rollouts, iteration 2 (every stage in this
    # run) on them and the students' own.
    assert trained == [[0.0], [0.0], [0.0, 1.0], [0.0, 1.0]]
    report = json.loads((run_dir / "distill" / "report.json").read_text())
    # Two grasp slots per episode; episode 0 of the students' two is held out.
    assert report["grasp_needle"]["student_samples"] == 2
    assert report["grasp_needle"]["held_out_samples"] == 2
    assert (run_dir / "models" / "pose_distilled").exists()


@pytest.mark.slow
def test_refine_trains_on_from_the_first_finetuning_with_the_new_terminations(
    smoke_run, tmp_path, monkeypatch
):
    """The refine step's wiring (the smoke run skips it): a fine-tuned skill whose termination
    is fine-tuned too collects start states under the new terminations, trains in an
    environment that ends episodes by them, from the first fine-tuning's final agent, for
    `rl_refine_steps`, and its result is what `models/residual_refined` holds (training stood
    in by a function that returns the agent it was given)."""
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir, ignore=shutil.ignore_patterns("residual_refined", "refine"))
    cfg = pipeline.load_config(run_dir)
    cfg = dataclasses.replace(cfg, term_stages=("all",), rl_refine_steps=300)
    run = pipeline.Run(run_dir, cfg)
    task = tasks.make("threading", "D0")
    policy, _ = pipeline.load_policy(run, task)
    monkeypatch.setattr(pipeline.runtime, "shared_rollout", lambda *a, **k: (policy, None, 2))
    seen = {}

    def fake_starts(rollout, models, md, stage, num, batch, seed, log=print):
        seen["starts_mode"], seen["starts_stage"] = md, stage
        return skill.load_starts(run_dir / "finetune" / "thread" / "starts.npz", policy)

    real_env = skill.skill_env

    def spy_env(*args, term_ft=False, **kwargs):
        seen["term_ft"] = term_ft
        return real_env(*args, term_ft=term_ft, **kwargs)

    def fake_finetune(env, agent_cfg, loop_cfg, ft_cfg, out_dir, *a, init_agent=None, **k):
        seen["steps"], seen["init_agent"] = ft_cfg.steps, init_agent
        row = {"env_steps": 0, "success": 0.0}
        return None, init_agent, [row, {**row, "env_steps": ft_cfg.steps}]

    monkeypatch.setattr(skill, "collect_starts", fake_starts)
    monkeypatch.setattr(skill, "skill_env", spy_env)
    monkeypatch.setattr(finetune, "finetune_stage", fake_finetune)
    pipeline.step_finetune(run, task, log=lambda s: None, refine=True)
    assert seen["starts_stage"] == 1 and seen["starts_mode"].term_ft
    assert seen["starts_mode"].finetuned and seen["term_ft"] and seen["steps"] == 300
    # Trained on from the first fine-tuning's agent: its deployed residual is the first one.
    first = finetune.load_residuals(run_dir / "finetune" / "thread" / "residual")[1]
    from_agent = drq.deployed(seen["init_agent"])
    for a, b in zip(jax.tree.leaves(from_agent), jax.tree.leaves(first), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b)[0], rtol=1e-6)
    _, refined, meta = finetune.load_residuals(run_dir / "models" / "residual_refined")
    assert meta["stages"] == ["thread"]
    for a, b in zip(jax.tree.leaves(refined), jax.tree.leaves(first), strict=True):
        np.testing.assert_allclose(np.asarray(a)[1], np.asarray(b)[0], rtol=1e-6)


def test_smoke_preset_runs_the_behaviour_cloning_chain_unless_told_all(tmp_path, monkeypatch):
    ran = []
    for step in ("source", "generate", "train", "distill", "finetune", "terms", "evaluate"):
        monkeypatch.setattr(pipeline, f"step_{step}", lambda *a, s=step, **k: ran.append(s))
    base = ["--task", "threading", "--preset", "smoke"]
    assert train.main([*base, "--run", str(tmp_path / "a")]) == 0
    assert ran == ["source", "generate", "train", "evaluate"]
    ran.clear()
    assert train.main([*base, "--steps", "all", "--run", str(tmp_path / "b")]) == 0
    # refine is the finetune step again, with refine=True
    assert ran == ["source", "generate", "train", "distill", "finetune", "terms", "finetune",
                   "evaluate"]  # fmt: skip
    ran.clear()
    assert train.main(["--task", "threading", "--run", str(tmp_path / "c")]) == 0  # paper preset
    assert len(ran) == len(train.STEPS)


@pytest.mark.slow
def test_e2e_distillation_writes_data_a_policy_and_its_planner_free_evaluation(
    smoke_run, tmp_path, monkeypatch, capsys
):
    """`--steps distill_e2e` on a finished run: per source variant a robomimic file of its
    trajectories, one BC policy trained on them and evaluated without a planner, results as
    markdown and JSON; a second call skips. The smoke run's one-demo policy succeeds in none
    of its episodes on a CPU, so its generated demos stand in for the collected trajectories
    (recording and replaying them is test_hsp.py's)."""
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir)
    generated, _ = hdf5.read_demos(run_dir / "generated.hdf5")
    asked = {}

    def stand_in(rollout, num, batch, seed, max_attempts, log=print):
        asked.update(num=num, batch=batch, max_attempts=max_attempts)
        keep = ("obs", "actions", "states", "datagen_info", "skill_info")
        return [{k: d[k] for k in keep} for d in generated[:num]], batch, 1, 0.1

    monkeypatch.setattr(e2e, "collect", stand_in)
    argv = [*SMOKE, "--steps", "distill_e2e", "--run", str(run_dir)]
    assert train.main(argv) == 0
    assert asked == {"num": 2, "batch": 8, "max_attempts": 16}
    demos, env_args = hdf5.read_demos(run_dir / "e2e" / "hsp_priv.hdf5")
    assert env_args["source_policy"] == "hsp_priv" and env_args["generation"]["mode"] == "e2e"
    assert len(demos) == 1 and len(demos[0]["actions"]) == len(generated[0]["actions"])
    graphdef, stacked, ncfg, meta = checkpoint.load_stage_models(
        run_dir / "models" / "e2e_hsp_priv"
    )
    assert meta["n_stages"] == 1 and meta["e2e_source"] == "hsp_priv"
    res = json.loads((run_dir / "e2e" / "results.json").read_text())["results"]
    assert set(res) == {"hsp_priv"} and res["hsp_priv"]["episodes"] == 1
    assert 0.0 <= res["hsp_priv"]["success"] <= 1.0
    assert "| hsp_priv |" in (run_dir / "e2e" / "results.md").read_text()
    capsys.readouterr()
    assert train.main(argv) == 0
    assert "skipped" in capsys.readouterr().out
    # evaluate.py evaluates it as the variant e2e_<source>, and refuses one never distilled.
    out = tmp_path / "eval"
    base = ["--run", str(run_dir), "--episodes", "1", "--seeds", "1", "--out", str(out)]
    assert evaluate.main([*base, "--variants", "e2e_hsp"]) == 2
    assert "--steps distill_e2e" in capsys.readouterr().err and not out.exists()
    assert evaluate.main([*base, "--variants", "e2e_hsp_priv"]) == 0
    again = json.loads((out / "e2e" / "results.json").read_text())["results"]
    assert again["hsp_priv"]["success"] == res["hsp_priv"]["success"]  # same episode keys
    # Without models the step is refused before anything is written.
    empty = tmp_path / "empty"
    assert train.main([*SMOKE, "--steps", "distill_e2e", "--run", str(empty)]) == 2
    assert not empty.exists()


@pytest.mark.slow
def test_report_ablations_read_the_smoke_runs_finetuning_and_distillation(smoke_run, tmp_path):
    """`python -m rgen_jax.experiments skill_gain` and `distill_iterations` on a real run: the
    fine-tuned thread skill's row; both stages' BC and first-iteration pose errors."""
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir, ignore=shutil.ignore_patterns("*.hdf5", "models", "eval"))
    assert experiments_cli.main(["skill_gain", "--run", str(run_dir)]) == 0
    table = (run_dir / "skill_gain.md").read_text()
    assert "| thread | " in table and "grasp_needle" not in table
    assert "| 65.73 / 16.39 |" in table  # the paper's Threading figures beside ours
    assert experiments_cli.main(["distill_iterations", "--run", str(run_dir)]) == 0
    with open(run_dir / "distill_iterations.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["stage"] for r in rows] == ["grasp_needle", "thread"]
    # Every held-out episode starts with the grasp; the thread has errors where one reached it.
    assert int(rows[0]["held_out_samples"]) > 0
    for r in rows:
        has = int(r["held_out_samples"]) > 0
        assert (r["bc_pos_cm"] != "") == has and (r["iteration_1_pos_cm"] != "") == has, r
        assert not has or (float(r["bc_pos_cm"]) >= 0 and float(r["iteration_1_pos_cm"]) >= 0)
    assert experiments_cli.main(["skill_gain", "--run", str(run_dir), "--episodes", "3"]) == 2


@pytest.mark.slow
def test_pose_noise_ablation_runs_the_evaluations_program_on_the_smoke_run(smoke_run, capsys):
    """`pose_noise` on a real run: per sigma the episodes that reached the thread stage and
    how they ended there, as markdown, CSV and a plot; a bad --stage is refused first."""
    assert experiments_cli.main(["pose_noise", "--run", str(smoke_run), "--stage", "9"]) == 2
    assert "--stage must be in 0..1" in capsys.readouterr().err
    rows = experiments.pose_noise(smoke_run, stage=1, episodes=1, sigmas=(0.0, 0.05),
                                  log=lambda s: None)  # fmt: skip
    try:
        assert [r["sigma"] for r in rows] == [0.0, 0.05] and all(r["episodes"] == 1 for r in rows)
        for r in rows:  # the thread stage's success counts the episodes that reached it
            assert r["reached"] in (0, 1)
            assert (r["stage_success"] is None) == (r["reached"] == 0)
        for name in ("pose_noise.md", "pose_noise.csv", "pose_noise.png"):
            assert (smoke_run / name).stat().st_size > 0, name
        assert "| 0.05 | 1 |" in (smoke_run / "pose_noise.md").read_text()
    finally:
        for name in ("pose_noise.md", "pose_noise.csv", "pose_noise.png"):
            (smoke_run / name).unlink(missing_ok=True)
