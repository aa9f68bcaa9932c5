"""The contact census (rgen_jax.sim.census) on a hand-made case: a box resting on the table."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgen_jax.sim import census


@pytest.mark.slow
@pytest.mark.fast_compile
def test_census_sees_the_resting_box_and_nothing_the_arm_cannot_reach(env):
    # The box scene's box starts on the table and the arm holds still 0.3 m above it: only the
    # box-table pair can touch, a face on a face (four points); the pads, fingers and hand never
    # come within margin of the box or the table.
    steps, keys = 3, jax.random.split(jax.random.PRNGKey(0), 2)
    counts = census.run(env, lambda rng: jnp.zeros(()), lambda c, s: (jnp.zeros(7), c), keys, steps)
    assert int(counts["substeps"]) == 2 * steps * env.config.n_substeps
    rows = {(r["geom1"], r["geom2"]): r for r in census.pair_rows(env.mj_model, counts)}
    assert len(rows) == env.mj_model.npair  # every explicit pair, nothing else touched
    table = rows.get(("table_collision", "box_g0")) or rows[("box_g0", "table_collision")]
    assert table["touch_frac"] > 0.9 and table["episodes_frac"] == 1.0
    assert table["max_points"] == 4 and 3.5 <= table["mean_points"] <= 4.0
    never = set(census.never_near(list(rows.values())))
    assert len(never) == env.mj_model.npair - 1
    assert all("box_g0" in p or "table_collision" in p for p in never)
    assert not any({"box_g0", "table_collision"} == set(p) for p in never)
    # Per condim (3: table, pads, 16 slots: the scene's cap; 4: fingers and hand, their 8
    # candidate points): the four points of the resting box, no group ever full.
    assert list(counts["dims"]) == [3, 4] and list(counts["group_slots"]) == [16, 8]
    assert list(counts["group_max_active"]) == [4, 0]
    assert not np.any(counts["group_full_substeps"])
    assert not np.any(counts["unstable"])


def test_set_numeric_changes_the_cap_and_names_a_missing_one(box_model):
    m = copy.copy(box_model)
    census.set_numeric(m, "max_contact_points", 8)
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, "max_contact_points")
    assert m.numeric_data[m.numeric_adr[i]] == 8
    with pytest.raises(ValueError, match="no numeric 'max_geom_pairs'"):
        census.set_numeric(m, "max_geom_pairs", 4)
