"""The compiled-cost budget (bench/budget.py): its check against the table, its figures against
XLA's own for a program compiled by hand, and the checked-in table's coverage."""

import copy
import importlib.util
import json
import pathlib

import jax
import jax.numpy as jnp
import pytest

from rgen_jax.sim import AutoResetEnv

ROOT = pathlib.Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("budget", ROOT / "bench" / "budget.py")
budget = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(budget)

ROW = {"flops": 1.0e9, "bytes_accessed": 4.0e9, "argument_bytes": 10, "output_bytes": 10,
       "temp_bytes": 2.0e8, "compile_s": 1.0}  # fmt: skip


def _table(**programs):
    return {"programs": {name: dict(row) for name, row in programs.items()}}


@pytest.mark.parametrize("key", budget.CHECKED)
def test_a_rise_over_20_percent_fails_and_names_the_program_and_figure(key):
    table = _table(**{"step/threading": ROW, "rl": ROW})
    rows = copy.deepcopy(table["programs"])
    rows["rl"][key] = ROW[key] * 1.21
    problems = budget.compare(table, rows)
    assert len(problems) == 1
    assert problems[0].startswith(f"rl: {key} ") and "+21%" in problems[0]
    rows["rl"][key] = ROW[key] * 1.19
    assert budget.compare(table, rows) == []


def test_falls_and_unchecked_figures_pass_missing_and_failed_programs_fail():
    table = _table(eval=ROW, generate=ROW)
    rows = copy.deepcopy(table["programs"])
    rows["eval"] = dict(ROW, flops=ROW["flops"] * 0.5, argument_bytes=10**12, compile_s=500.0)
    assert budget.compare(table, rows) == []
    rows["generate"] = {"program": "generate", "error": "XlaRuntimeError: RESOURCE_EXHAUSTED"}
    rows["bc/pose"] = dict(ROW)
    problems = budget.compare(table, rows)
    assert problems == [
        "generate: failed: XlaRuntimeError: RESOURCE_EXHAUSTED",
        "bc/pose: not in the table (python bench/budget.py --update)",
    ]


@pytest.mark.slow
@pytest.mark.fast_compile
def test_box_step_budget_matches_xla_compiled_by_hand(env):
    """The budget's figures of the box scene's auto-reset step at batch 4 (built, compiled and
    read by bench/budget.py) against those XLA reports for the step compiled here by hand:
    within 3 %. Both compile at LLVM -O0 (the budget's setting on a CPU) from argument shapes,
    so the second compile is a cache hit; the HLO passes that decide the figures run as at
    -O2."""
    row = budget.measure("step/box", batch=4)
    assert row["batch"] == 4 and row["contact_slots"] > 0 and row["constraint_rows"] > 0
    venv = AutoResetEnv(env, 4)
    shapes = jax.eval_shape(venv.reset, jax.random.PRNGKey(3))
    action = jax.ShapeDtypeStruct((4, 7), jnp.float32)
    compiled = jax.jit(venv.step).lower(shapes, action).compile()
    cost, mem = compiled.cost_analysis(), compiled.memory_analysis()
    by_hand = {"flops": cost["flops"], "bytes_accessed": cost["bytes accessed"],
               "temp_bytes": mem.temp_size_in_bytes,
               "argument_bytes": mem.argument_size_in_bytes}  # fmt: skip
    for key, value in by_hand.items():
        assert value > 0
        assert abs(row[key] - value) <= 0.03 * value, (key, row[key], value)


def test_the_checked_in_table_covers_every_program():
    table = json.loads(budget.TABLE.read_text())
    assert set(table["programs"]) == set(budget.PROGRAMS)
    for name, entry in table["programs"].items():
        for key in budget.CHECKED:
            assert entry[key] > 0, (name, key)
        if name.startswith("step/"):
            assert entry["sizes"]["batch"] == budget.STEP_BATCH
            assert entry["sizes"]["contact_slots"] > 0 and entry["sizes"]["constraint_rows"] > 0
    for name, figures in table["gpu"].items():
        assert name in table["programs"], name
        assert all({"card", "date", "figure", "source"} <= set(f) for f in figures), name
