"""The ablation commands (`python -m rgen_jax.experiments`) on hand-made run directories, and
the pose noise of the initiation-pose ablation."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgen_jax import geometry, pipeline
from rgen_jax.experiments import __main__ as cli
from rgen_jax.experiments import distill_iterations, learned_term, replan, skill_gain


def _history(path, rows):
    path.mkdir(parents=True)
    (path / "history.json").write_text(json.dumps(rows))


def _row(env_steps, success, steps):
    return {"env_steps": env_steps, "success": success, "steps_success": steps}


def test_skill_gain_reports_each_stage_and_the_papers_averages(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"task": "threading"}))
    _history(tmp_path / "finetune" / "grasp_needle", [_row(0, 0.5, 40.0), _row(100, 0.75, 30.0)])
    _history(tmp_path / "finetune" / "thread", [_row(0, 0.2, 50.0), _row(100, 0.4, 45.0)])
    # The thread skill was fine-tuned again with the new terminations: that is its final skill.
    _history(tmp_path / "refine" / "thread", [_row(0, 0.4, 45.0), _row(50, 0.9, 40.0)])
    out = skill_gain(tmp_path, log=lambda s: None)
    rows = {r["stage"]: r for r in out["stages"]}
    assert rows["grasp_needle"]["success_gain"] == pytest.approx(25.0)
    assert rows["grasp_needle"]["efficiency_gain"] == pytest.approx(25.0)  # 40 -> 30 steps
    assert rows["thread"]["success_gain"] == pytest.approx(70.0) and rows["thread"]["refined"]
    assert rows["thread"]["efficiency_gain"] == pytest.approx(20.0)  # 50 -> 40 steps
    assert out["mean"] == pytest.approx({"success": 47.5, "efficiency": 22.5})
    assert out["paper"] == {"success": 65.73, "efficiency": 16.39}
    table = (tmp_path / "skill_gain.md").read_text()
    assert "| thread | 20.0 -> 90.0 | 50 -> 40 | 50 | yes |" in table
    assert "| mean over the fine-tuned stages | 47.50 / 22.50 | 65.73 / 16.39 |" in table
    assert (tmp_path / "skill_gain.csv").read_text().splitlines()[0].startswith("stage,")


def test_skill_gain_without_successes_has_no_efficiency(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"task": "coffee_preparation"}))
    _history(tmp_path / "finetune" / "grasp_mug", [_row(0, 0.0, 0.0), _row(10, 0.0, 0.0)])
    out = skill_gain(tmp_path, log=lambda s: None)
    assert out["mean"] == {"success": 0.0, "efficiency": None} and out["paper"] is None
    assert (
        "| mean over the fine-tuned stages | 0.00 / - | - |"
        in (tmp_path / "skill_gain.md").read_text()
    )


def test_experiments_cli_refuses_bad_input(tmp_path, capsys):
    assert cli.main(["nonsense", "--run", str(tmp_path)]) == 2
    assert "unknown experiment 'nonsense'" in capsys.readouterr().err
    assert cli.main(["skill_gain", "--run", str(tmp_path)]) == 2
    assert "no run directory" in capsys.readouterr().err
    (tmp_path / "config.json").write_text(json.dumps({"task": "threading"}))
    assert cli.main(["skill_gain", "--run", str(tmp_path)]) == 2
    assert "run train.py's finetune step first" in capsys.readouterr().err
    assert not (tmp_path / "skill_gain.md").exists()


@pytest.mark.fast_compile
def test_pose_noise_adds_the_papers_gaussian_to_position_and_rotation_vector():
    T = geometry.pose_matrix(jnp.array([0.1, -0.2, 0.9]), geometry.axis_angle_to_mat(
        jnp.array([0.3, 0.0, 0.2])))  # fmt: skip
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    noisy = jax.vmap(lambda k: geometry.noisy_pose(T, 0.02, k))(keys)
    dpos = np.asarray(noisy[:, :3, 3] - T[:3, 3])
    rotvec = np.asarray(jax.vmap(geometry.mat_to_axis_angle)(noisy[:, :3, :3]))
    drot = rotvec - np.array([0.3, 0.0, 0.2])
    np.testing.assert_allclose(dpos.std(0), 0.02, rtol=0.06)
    np.testing.assert_allclose(drot.std(0), 0.02, rtol=0.06)
    assert np.abs(dpos.mean(0)).max() < 2e-3 and np.abs(drot.mean(0)).max() < 2e-3
    np.testing.assert_allclose(geometry.noisy_pose(T, 0.0, keys[0]), T, atol=1e-6)


def _fake_results(success, stages, errors=None):
    errors = errors or {}
    return {"success": success, "ci95": [success - 0.1, success + 0.1], "episodes": 10,
            "stage_success": stages,
            "pose_target_error": {s: {"episodes": 10, "pos_m": errors.get(s, (None, None))[0],
                                      "rot_deg": errors.get(s, (None, None))[1]}
                                  for s in stages}}  # fmt: skip


def test_replan_and_learned_term_tabulate_the_evaluations_beside_the_paper(tmp_path, monkeypatch):
    """The comparisons' tables, with the evaluation itself (tested in test_hsp.py and
    test_train.py; replanning costs seconds per plan on a CPU) stood in by fixed results."""
    (tmp_path / "config.json").write_text(json.dumps({"task": "nut_assembly"}))
    (tmp_path / "models" / "residual").mkdir(parents=True)
    asked = []
    fixed = {
        "hsp": _fake_results(
            0.2, {"grasp": 0.5, "place": 0.25}, {"grasp": (0.04, 20.0), "place": (0.02, 8.0)}
        ),
        "hsp_replan": _fake_results(
            0.4, {"grasp": 0.8, "place": 0.5}, {"grasp": (0.01, 5.0), "place": (None, None)}
        ),
        "reinforcegen": _fake_results(0.9, {}),
        "reinforcegen_learned_term": _fake_results(0.8, {}),
    }

    def stand_in(run, task, variants, episodes, seeds, out_dir, force, batch, log):
        asked.append((tuple(variants), episodes, seeds, pathlib.Path(out_dir).name))
        return {v: fixed[v] for v in variants}

    monkeypatch.setattr(pipeline, "step_evaluate", stand_in)
    monkeypatch.setattr(pipeline, "load_config", lambda run: pipeline.PipelineConfig(
        task="nut_assembly"))  # fmt: skip
    rows = replan(tmp_path, episodes=10, log=lambda s: None)
    assert [r["ratio"] for r in rows] == pytest.approx([1.6, 2.0])
    assert [r["err_cm_ratio"] for r in rows] == pytest.approx([0.25, None])
    assert [r["err_deg_ratio"] for r in rows] == pytest.approx([0.25, None])
    table = (tmp_path / "replan.md").read_text()
    assert "| grasp | 50.0 | 80.0 | 1.60 | 4.0 / 20.0 | 1.0 / 5.0 | 0.25 / 0.25 |" in table
    # A stage no replanned episode reached has no error to compare.
    assert "| place | 25.0 | 50.0 | 2.00 | 2.0 / 8.0 | - / - | - / - |" in table
    rows = learned_term(tmp_path, episodes=10, log=lambda s: None)
    assert [r["paper"] for r in rows] == [85.80, 84.60]
    table = (tmp_path / "learned_term.md").read_text()
    assert "| oracle termination | 90.0 [80.0, 100.0] | 85.80 |" in table
    assert "| learned termination | 80.0 [70.0, 90.0] | 84.60 |" in table
    assert asked == [(("hsp", "hsp_replan"), 10, [0], "ablation_replan"),
                     (("reinforcegen", "reinforcegen_learned_term"), 10, [0],
                      "ablation_learned_term")]  # fmt: skip
    assert (tmp_path / "learned_term.csv").exists() and (tmp_path / "replan.csv").exists()


def test_distill_iterations_leaves_a_stage_no_held_out_episode_reached_blank(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"task": "threading"}))
    (tmp_path / "distill").mkdir()
    none = {"pos_err_m": None, "rot_err_deg": None, "samples": 0}
    report = {
        "grasp_needle": {"held_out_samples": 4, "bc": {"pos_err_m": 0.05, "rot_err_deg": 30.0},
                         "iteration_1": {"pos_err_m": 0.02, "rot_err_deg": 4.0}},
        "thread": {"held_out_samples": 0, "bc": none, "iteration_1": none},
        "wall_s": 1.0,
    }  # fmt: skip
    (tmp_path / "distill" / "report.json").write_text(json.dumps(report))
    rows = distill_iterations(tmp_path, log=lambda s: None)
    assert rows[0]["bc_pos_cm"] == pytest.approx(5.0) and rows[1]["bc_pos_cm"] is None
    table = (tmp_path / "distill_iterations.md").read_text()
    assert "| grasp_needle | 5.00 cm, 30.0 deg | 2.00 cm, 4.0 deg | - | 4 |" in table
    assert "| thread | - | - | - | 0 |" in table
