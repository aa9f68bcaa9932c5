"""Nut Assembly: success and stage checks on constructed states, reset samplers, stages,
registry, one scripted demo."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import scripted_signals
from mujoco import mjx

import tasks
from rgen_jax.demos import hdf5
from rgen_jax.sim import EnvConfig
from tasks.nut_assembly import task as nut_lib

_ON_TABLE = nut_lib.TABLE_Z + 0.01  # a nut's centre when it lies flat on the table


@pytest.fixture(scope="module")
def task():
    return tasks.make("nut_assembly", "D2", env_config=EnvConfig(cameras=()))


def _qpos(task, square, roundn, yaw=0.4):
    qpos = np.array(task.model.qpos0)
    for body, pos in (("square_nut", square), ("round_nut", roundn)):
        adr = task.free_joint_qpos(body)
        qpos[adr : adr + 3] = pos
        qpos[adr + 3 : adr + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    return qpos


def _check(task, qpos):
    env = task.make_env()

    @jax.jit
    @jax.vmap
    def check(q):
        d = mjx.kinematics(env.mjx_model, env._data0.replace(qpos=q))
        return (task.success(d), task.on_peg(d, "square"), task.on_peg(d, "round"),
                task.nut_grasped(d, "square"))  # fmt: skip

    return jax.device_get(check(jnp.asarray(np.stack(qpos), jnp.float32)))


def test_success_on_constructed_states(task):
    sq_peg = np.array([*nut_lib.PEGS["square"], _ON_TABLE])
    rd_peg = np.array([*nut_lib.PEGS["round"], _ON_TABLE])
    away = np.array([-0.1, 0.0, _ON_TABLE])
    states = [
        _qpos(task, sq_peg, rd_peg),  # both on their pegs: success
        _qpos(task, sq_peg + [0.025, -0.025, 0.0], rd_peg),  # 2.5 cm off in x and y: still on
        _qpos(task, sq_peg + [0.035, 0.0, 0.0], rd_peg),  # 3.5 cm off in x: not on its peg
        _qpos(task, sq_peg + [0.0, 0.0, 0.045], rd_peg),  # stuck 4.5 cm up the peg: not placed
        _qpos(task, sq_peg, away),  # round nut on the table: only the square one counts
        _qpos(task, rd_peg, sq_peg),  # each nut on the other's peg: neither counts
    ]
    success, on_sq, on_rd, grasped = _check(task, states)
    assert success.tolist() == [True, True, False, False, False, False]
    assert on_sq.tolist() == [True, True, False, False, True, False]
    assert on_rd.tolist() == [True, True, True, True, False, False]
    assert not grasped.any()  # nothing touches the pads at a reset pose


def test_hand_away_threshold_is_robosuites():
    """robosuite's r_reach = 1 - tanh(10 d) < 0.6, i.e. d > atanh(0.4) / 10 = 0.04236 m."""
    assert nut_lib.REACH_CLEAR == pytest.approx(0.042365, abs=1e-6)
    d = np.array([nut_lib.REACH_CLEAR - 1e-4, nut_lib.REACH_CLEAR + 1e-4])
    assert ((1 - np.tanh(10 * d)) < 0.6).tolist() == [False, True]


@pytest.mark.parametrize("variant", ["D0", "D2"])
@pytest.mark.fast_compile
def test_samplers_stay_in_range_and_keep_clear(variant):
    task = tasks.make("nut_assembly", variant, env_config=EnvConfig(cameras=()))
    sample = jax.jit(jax.vmap(task.sample_objects, in_axes=(0, None)))
    qpos = np.asarray(sample(jax.random.split(jax.random.PRNGKey(0), 256), task.model.qpos0))
    x_range = nut_lib._NUT_X[variant]
    xy = {}
    for kind in ("square", "round"):
        adr = task.free_joint_qpos(f"{kind}_nut")
        pos = qpos[:, adr : adr + 3]
        assert np.all((pos[:, 0] >= x_range[0] - 1e-6) & (pos[:, 0] <= x_range[1] + 1e-6))
        y_range = nut_lib._NUT_Y[kind]
        assert np.all((pos[:, 1] >= y_range[0] - 1e-6) & (pos[:, 1] <= y_range[1] + 1e-6))
        np.testing.assert_allclose(pos[:, 2], nut_lib.TABLE_Z + nut_lib.NUT_HALF_HEIGHT, atol=1e-6)
        for peg in nut_lib.PEGS.values():  # never spawned on a peg
            assert np.all(np.linalg.norm(pos[:, :2] - np.asarray(peg), axis=-1) > 0.11)
        xy[kind] = pos[:, :2]
    assert np.all(np.linalg.norm(xy["square"] - xy["round"], axis=-1) > 0.22)
    if variant == "D2":
        assert np.ptp(xy["square"][:, 0]) > 0.2  # the widened x-range is used


def test_stages_variants_and_registry(task):
    stages = task.stages()
    assert [s.name for s in stages] == [
        "grasp_square_nut", "insert_square_nut", "grasp_round_nut", "insert_round_nut"]  # fmt: skip
    assert [s.reference_object for s in stages] == [
        "square_nut", "square_peg", "round_nut", "round_peg"]  # fmt: skip
    assert all(s.offset == (10, 20) for s in stages[:-1]) and stages[-1].termination is None
    assert task.horizon == 500 and task.model.npair == 88
    masses = [float(task.model.body(b).mass[0]) for b in task.objects]
    np.testing.assert_allclose(masses[0], 0.0158, rtol=0.01)  # tasks.md: about 16 g
    with pytest.raises(ValueError, match="unknown variant 'D1'"):
        tasks.make("nut_assembly", "D1")


@pytest.mark.slow
def test_scripted_demo_places_both_nuts():
    """Two D0 episodes of the scripted demonstrator (keys 0 and 2 of four, batched together):
    no blow-up, at least one succeeds, and in each the square nut is grasped before it is on its
    peg and before the round nut is grasped, and the round nut before the task succeeds (a
    square nut can slide the last centimetres down its peg later). The demonstrator places both
    nuts in about 7 of 8 D0 episodes (docs/benchmarks.md; bench/demo_success.py measures the
    rate on the GPU), and which episode fails moves with the program's float rounding: the
    contacts amplify it, so any change to the compiled program can turn one of these."""
    task = tasks.make(
        "nut_assembly", "D0", env_config=EnvConfig(cameras=(), terminate_on_success=False)
    )

    def stage_signals(task, state):
        d = state.data
        return jnp.stack([task.nut_grasped(d, "square"), task.on_peg(d, "square"),
                          task.nut_grasped(d, "round"), state.info["success"],
                          d.xpos[task.nut_bodies["square"], 2]])  # fmt: skip

    keys = jax.random.split(jax.random.PRNGKey(0), 4)[jnp.array([0, 2])]
    signals, unstable = scripted_signals(task, stage_signals, keys)
    assert not unstable.any()
    # The nuts start at rest (no drop after the reset): the first stage's planner sees the pose
    # the hand will find.
    nut_z, signals = signals[:, :, 4], signals[:, :, :4] > 0.5
    np.testing.assert_allclose(nut_z[:, :10], nut_lib.TABLE_Z + nut_lib.NUT_HALF_HEIGHT, atol=2e-3)
    done = signals[:, :, 3].any(axis=1)
    assert done.any(), f"stages reached per episode: {signals.any(axis=1).tolist()}"
    horizon = signals.shape[1]
    for sig, ok in zip(signals, done, strict=True):
        reached = sig.any(axis=0)
        assert reached.all() or not ok, reached
        # A stage never reached counts as after the horizon (in stage order).
        first = [int(np.argmax(sig[:, k])) if reached[k] else horizon + k for k in range(4)]
        assert first[0] < first[1] and first[0] < first[2] < first[3], first


@pytest.mark.fast_compile
def test_datagen_info_records_the_fixed_pegs(task):
    """Generation transforms the insert segments by the pegs' poses, so a dataset step records
    them along with the nuts (as MimicGen's get_object_poses does)."""
    env = task.make_env()
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    rec = hdf5.record_step(task, env, state, jnp.zeros(7))
    poses = rec["datagen_info"]["object_poses"]
    assert set(poses) == {"square_nut", "round_nut", "square_peg", "round_peg"}
    np.testing.assert_allclose(poses["square_peg"][:3, 3], [0.23, 0.1, 0.83], atol=1e-6)
    np.testing.assert_allclose(poses["round_nut"][:3, 3], state.data.xpos[task.nut_bodies["round"]])


def test_demonstrator_is_found_beside_the_task_or_reported_missing(task):
    init_script, _ = task.demonstrator()
    assert init_script.__module__ == "tasks.nut_assembly.demo"

    class NoDemo(nut_lib.NutAssembly):  # defined here, with no demo.py beside it
        name = "no_demo"

    with pytest.raises(ValueError, match="'no_demo' has no scripted demonstrator"):
        NoDemo("D0", env_config=EnvConfig(cameras=())).demonstrator()
