"""Three Piece Assembly: success and stage checks on constructed states (kinematics and settled
physics), reset samplers, stages, registry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import scripted_signals
from mujoco import mjx

import tasks
from rgen_jax.sim import EnvConfig
from tasks.three_piece_assembly import task as tpa

_BASE = np.array([0.05, -0.03, 0.8 + 0.019])


@pytest.fixture(scope="module")
def task():
    return tasks.make("three_piece_assembly", "D2", env_config=EnvConfig(cameras=()))


def _yaw_quat(yaw):
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _qpos(task, p1, p2, yaw_base=0.3, yaw_1=0.3, yaw_2=0.3):
    """qpos with the base at _BASE and the pieces' body origins at p1, p2 (world)."""
    qpos = np.array(task.model.qpos0)
    for body, pos, yaw in (("base", _BASE, yaw_base), ("piece_1", p1, yaw_1),
                           ("piece_2", p2, yaw_2)):  # fmt: skip
        adr = task.free_joint_qpos(body)
        qpos[adr : adr + 3] = pos
        qpos[adr + 3 : adr + 7] = _yaw_quat(yaw)
    return qpos


# Seated (tasks.md 4.3): piece_1 on the table inside the hole (origin table + 0.051); piece_2's
# legs on the base's rim (table + 0.038), so its origin is at table + 0.118.
_SEATED_1 = _BASE + [0.0, 0.0, 0.032]
_SEATED_2 = np.array([_BASE[0], _BASE[1], 0.8 + 0.118])


def _check(task, qpos):
    env = task.make_env()

    @jax.jit
    @jax.vmap
    def check(q):
        d = mjx.kinematics(env.mjx_model, env._data0.replace(qpos=q))
        return task.success(d), task.first_piece_assembled(d)

    return jax.device_get(check(jnp.asarray(np.stack(qpos), jnp.float32)))


def test_success_and_insert_checks_on_constructed_states(task):
    cases = {
        "seated": (_SEATED_1, _SEATED_2, {}, True, True),
        "piece_2 1.5 cm off piece_1": (_SEATED_1, _SEATED_2 + [0.015, 0, 0], {}, True, True),
        "piece_2 2.5 cm off piece_1": (_SEATED_1, _SEATED_2 + [0.025, 0, 0], {}, True, False),
        # Slot across the ridge: the legs stand on the ridge top (table + 0.102), origin 0.08 up.
        "piece_2 on the ridge": (_SEATED_1, _SEATED_2 + [0, 0, 0.064], {"yaw_2": 1.87}, True,
                                 False),  # fmt: skip
        "piece_2 lifted 2.5 cm": (_SEATED_1, _SEATED_2 + [0, 0, 0.006 + 0.025], {}, True, False),
        "piece_1 outside the hole": (_BASE + [0.0, 0.2, 0.032], _SEATED_2 + [0, 0.2, 0.0], {},
                                     False, False),  # fmt: skip
        "piece_1 1.5 cm off centre, no piece_2": (_SEATED_1 + [0.0, 0.015, 0.0],
                                                 np.array([-0.2, -0.2, 0.881]), {}, True, False),
    }  # fmt: skip
    qpos = [_qpos(task, p1, p2, **kw) for p1, p2, kw, _, _ in cases.values()]
    ok, inserted = _check(task, qpos)
    for (name, (*_, want_insert, want_ok)), got_ok, got_insert in zip(
        cases.items(), ok, inserted, strict=True
    ):
        assert bool(got_insert) == want_insert, f"{name}: first_piece_assembled={got_insert}"
        assert bool(got_ok) == want_ok, f"{name}: success={got_ok}"


@pytest.mark.slow
def test_a_seated_assembly_settles_and_passes_a_misaligned_one_fails(task):
    """Under MJX contact softness a seated piece_2 stays inside the 2 cm height band (about 1 mm
    of margin) and in place; one turned so that its slot crosses the ridge rests too high."""
    env = task.make_env()
    seated = _qpos(task, _SEATED_1, _SEATED_2 + [0, 0, 0.002])
    crossed = _qpos(task, _SEATED_1, _SEATED_2 + [0, 0, 0.066], yaw_2=1.87)

    @jax.jit
    def settle(q):
        s = env.reset(jax.random.PRNGKey(0))  # the arm in its initial posture, clear above
        qpos = s.data.qpos
        for body in task.objects:
            adr = task.free_joint_qpos(body)
            qpos = qpos.at[adr : adr + 7].set(q[adr : adr + 7])
        d = s.data.replace(qpos=qpos, qvel=jnp.zeros_like(s.data.qvel))
        s = s.replace(data=env.refresh(d))

        def body(s, _):
            s = env.step(s, jnp.zeros(7))
            return s, task.success(s.data)

        s, ok = jax.lax.scan(body, s, None, length=10)
        return ok, s.data.xpos[task.piece_2_body], s.info["unstable"]

    ok, p2, unstable = jax.device_get(settle(jnp.asarray(seated, jnp.float32)))
    assert not unstable and ok.all(), f"success {ok}, piece_2 at {p2}"
    # On the rim: 0.118 above the table, and where it was put.
    np.testing.assert_allclose(p2, [_BASE[0], _BASE[1], 0.8 + 0.118], atol=0.002)
    ok, p2, unstable = jax.device_get(settle(jnp.asarray(crossed, jnp.float32)))
    assert not unstable and not ok.any(), f"success {ok}, piece_2 at {p2}"


@pytest.mark.parametrize("variant", ["D0", "D2"])
@pytest.mark.fast_compile
def test_samplers_stay_in_range_and_never_overlap(variant):
    task = tasks.make("three_piece_assembly", variant, env_config=EnvConfig(cameras=()))
    sample = jax.jit(jax.vmap(task.sample_objects, in_axes=(0, None)))
    qpos = jax.device_get(
        sample(jax.random.split(jax.random.PRNGKey(0), 256), jnp.asarray(task.model.qpos0))
    )
    eps = 1e-6
    xy = {}
    for name, (xr, yr, yawr) in zip(task.objects, tpa._RANGES[variant], strict=True):
        adr = task.free_joint_qpos(name)
        pos, quat = qpos[:, adr : adr + 3], qpos[:, adr + 3 : adr + 7]
        assert np.all((pos[:, 0] >= xr[0] - eps) & (pos[:, 0] <= xr[1] + eps)), name
        assert np.all((pos[:, 1] >= yr[0] - eps) & (pos[:, 1] <= yr[1] + eps)), name
        np.testing.assert_allclose(pos[:, 2], 0.8 + 0.001 + tpa._HALF_Z[name], atol=1e-6)
        yaw = 2 * np.arctan2(quat[:, 3], quat[:, 0])
        rel = np.mod(yaw - yawr[0] + 1e-4, 2 * np.pi) - 1e-4
        assert np.all((rel >= -1e-4) & (rel <= (yawr[1] - yawr[0]) + 1e-4)), name
        if yawr[0] < yawr[1]:
            assert np.ptp(yaw) > 0.5 * (yawr[1] - yawr[0])  # actually spread
        xy[name] = pos[:, :2]
    names = task.objects
    for i in range(3):
        for j in range(i):
            sep = np.linalg.norm(xy[names[i]] - xy[names[j]], axis=-1)
            assert np.all(sep > tpa._RADIUS[names[i]] + tpa._RADIUS[names[j]]), (i, j)


def test_stages_and_registry():
    task = tasks.make("three_piece_assembly", "D0", env_config=EnvConfig(cameras=()))
    stages = task.stages()
    assert [s.name for s in stages] == ["grasp_1", "insert_1", "grasp_2", "place_2"]
    assert [s.reference_object for s in stages] == ["piece_1", "base", "piece_2", "piece_1"]
    assert all(s.termination is not None for s in stages[:-1]) and stages[-1].termination is None
    assert all(s.offset == (5, 10) for s in stages)
    assert task.horizon == 500
    masses = [float(task.model.body(b).mass[0]) for b in task.objects]
    np.testing.assert_allclose(masses, [8.78, 0.0590, 0.1408], rtol=2e-3)
    init_script, script_step = task.demonstrator()  # tasks/three_piece_assembly/demo.py
    assert callable(init_script) and callable(script_step)


@pytest.mark.slow
def test_scripted_demo_assembles_in_stage_order():
    """Two D2 episodes of the scripted demonstrator (the rate is measured on the GPU,
    bench/demo_success.py), with no blow-up. In the first (D2 seed 11, episode 7) each stage's
    signal rises in order (piece_1 grasped, then inserted, piece_2 grasped, then the task
    succeeds) and piece_1 stays within 15 degrees of level in the pads (a piece that swings
    further does not seat). In the second (seed 11, episode 5) piece_2 stands between the hand's
    start and piece_1: the hand goes to piece_1 over it, so piece_2 stands untouched until it is
    grasped (a straight way down would knock it over)."""
    task = tasks.make(
        "three_piece_assembly", "D2", env_config=EnvConfig(cameras=(), terminate_on_success=False)
    )

    def stage_signals(task, state):
        d = state.data
        stages = jnp.stack([task.piece_1_grasped(d), task.first_piece_assembled(d),
                            task.piece_2_grasped(d), state.info["success"]])  # fmt: skip
        p2 = d.xpos[task.piece_2_body]
        upright = d.xmat[task.piece_2_body].reshape(3, 3)[2, 2]
        upright_1 = d.xmat[task.piece_1_body].reshape(3, 3)[2, 2]
        # piece_2's x, y and its z axis's z; piece_1's z axis's z.
        return stages, jnp.stack([p2[0], p2[1], upright, upright_1])

    keys = jnp.stack(
        [
            jax.random.split(jax.random.PRNGKey(11), 16)[7],
            jax.random.split(jax.random.PRNGKey(11), 16)[5],
        ]
    )
    (signals, pieces), unstable = scripted_signals(task, stage_signals, keys)
    assert not unstable.any()
    sig = signals[0]  # (T, 4)
    assert sig.any(axis=0).all(), f"stages reached: {sig.any(axis=0)}"
    first = [int(np.argmax(sig[:, k])) for k in range(4)]
    assert first == sorted(first), first
    # ... and piece_1 stays level in the pads.
    held = sig[:, 0]
    tilt = np.degrees(np.arccos(np.clip(pieces[0, held, 3], -1.0, 1.0))).max()
    assert tilt < 15.0, tilt
    # The second reset: until piece_2 is first grasped, it neither moves nor tilts.
    grasp_2 = int(np.argmax(signals[1][:, 2]))
    assert signals[1][:, 2].any() and grasp_2 > 100, grasp_2
    moved = np.linalg.norm(pieces[1, :grasp_2, :2] - pieces[1, 0, :2], axis=-1).max()
    assert moved < 0.003 and pieces[1, :grasp_2, 2].min() > 0.999, (
        moved,
        pieces[1, :grasp_2, 2].min(),
    )
