"""Coffee Preparation: success and stage checks on constructed states, reset samplers, the
drawer and the resting scene (C MuJoCo), stages and registry."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import scripted_signals
from mujoco import mjx

import tasks
from rgen_jax import geometry
from rgen_jax.sim import EnvConfig, controller
from tasks.coffee import demo as coffee_demo
from tasks.coffee import task as coffee_task
from tasks.coffee_preparation import task as prep

_PLATE = np.array([0.0, 0.1005, -0.1005])  # drip-plate top centre in the machine frame
_MUG_CENTRE = np.array([0.0, -0.0225])  # mug body centre in the mug frame


@pytest.fixture(scope="module")
def task():
    return tasks.make("coffee_preparation", "D2", env_config=EnvConfig(cameras=()))


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


@pytest.mark.fast_compile
def test_success_and_stage_checks_on_constructed_states(task):
    """Success = lid closed, pod seated, mug upright on the drip plate; the stage predicates
    (mug placed with the lid opened past 2.08 rad, drawer past -0.19 m) on either side."""
    env = task.make_env()
    machine, mug, pod = (task.free_joint_qpos(b) for b in ("coffee_machine_root", "mug",
                                                          "coffee_pod"))  # fmt: skip
    qpos0 = np.array(task.model.qpos0)
    yaw = 0.3
    m_pos = np.array([-0.2, -0.27, 0.9105])
    qpos0[machine : machine + 7] = [*m_pos, *_quat([0, 0, 1], yaw)]
    c, s = math.cos(yaw), math.sin(yaw)
    R_m = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    plate = m_pos + R_m @ _PLATE
    mug_yaw = 1.0
    cm, sm = math.cos(mug_yaw), math.sin(mug_yaw)
    centre = np.array([[cm, -sm], [sm, cm]]) @ _MUG_CENTRE
    on_plate = np.array([plate[0] - centre[0], plate[1] - centre[1], plate[2] - prep.MUG_BOTTOM])

    def mug_pose(lift=-2e-4, tilt=0.0):  # resting: 0.2 mm into the plate
        q = _quat([0, 0, 1], mug_yaw)
        if tilt:
            q = np.asarray(geometry.quat_mul(jnp.asarray(_quat([1, 0, 0], tilt)), jnp.asarray(q)))
        return np.concatenate([on_plate + [0, 0, lift], q])

    @jax.jit
    @jax.vmap
    def check(hinge, drawer, mug_q, pod_offset):
        qpos = jnp.asarray(qpos0, jnp.float32).at[task.hinge_qpos].set(hinge)
        qpos = qpos.at[task.drawer_qpos].set(drawer).at[mug : mug + 7].set(mug_q)
        d = mjx.kinematics(env.mjx_model, env._data0.replace(qpos=qpos))
        qpos = qpos.at[pod : pod + 3].set(d.xpos[task.holder_body] + pod_offset)
        d = env.refresh(env._data0.replace(qpos=qpos))  # contacts for the mug
        return jnp.stack([task.success(d), task.lid_closed(d), task.pod_seated(d),
                          task.mug_placed(d), task.mug_placed_lid_open(d),
                          task.drawer_open(d)])  # fmt: skip

    seated = [0, 0, -0.016 + coffee_task.POD_HALF_HEIGHT]
    away = [0.2, 0.0, 0.0]
    cases = {  # hinge, drawer, mug, pod offset -> success, lid, pod, mug, stage 2, drawer
        "everything done": (0.0, -0.25, mug_pose(), seated, [1, 1, 1, 1, 0, 1]),
        "drawer closed again: still success": (0.0, 0.0, mug_pose(), seated, [1, 1, 1, 1, 0, 0]),
        "mug tilted 4 deg": (0.0, 0.0, mug_pose(tilt=math.radians(4)), seated, [0, 1, 1, 0, 0, 0]),
        "mug 1 cm above the plate": (0.0, 0.0, mug_pose(lift=0.01), seated, [0, 1, 1, 0, 0, 0]),
        "pod not in the holder": (0.0, 0.0, mug_pose(), away, [0, 1, 0, 1, 0, 0]),
        "lid open at 2.1 rad": (2.1, -0.18, mug_pose(), seated, [0, 0, 1, 1, 1, 0]),
        "lid at 2.0 rad": (2.0, -0.2, mug_pose(), seated, [0, 0, 1, 1, 0, 1]),
    }
    got = jax.device_get(check(
        jnp.array([c[0] for c in cases.values()], jnp.float32),
        jnp.array([c[1] for c in cases.values()], jnp.float32),
        jnp.array(np.stack([c[2] for c in cases.values()]), jnp.float32),
        jnp.array([c[3] for c in cases.values()], jnp.float32),
    ))  # fmt: skip
    for (name, case), row in zip(cases.items(), got, strict=True):
        assert row.astype(int).tolist() == case[4], name


@pytest.mark.fast_compile
def test_a_reset_reads_as_the_same_state_with_its_contacts(task):
    """A reset state carries no contacts (`Env.reset_physics`): its success, stage and grasp
    checks, the mug's contact with the plate among them, read as they do from the same state
    with its contacts computed (`state_at`), over 16 D2 resets."""
    env = task.make_env()

    def signals(d):
        terms = [s.termination(d) for s in task.stages() if s.termination is not None]
        return jnp.stack([task.success(d), task.mug_grasped(d), task.pod_grasped(d), *terms])

    @jax.jit
    @jax.vmap
    def both(key):
        s = env.reset(key)
        return signals(s.data), signals(env.state_at(s.data.qpos, s.data.qvel).data)

    reset, refreshed = jax.device_get(both(jax.random.split(jax.random.PRNGKey(0), 16)))
    np.testing.assert_array_equal(reset, refreshed)
    assert not reset.any()


@pytest.mark.parametrize("variant", ["D0", "D1", "D2"])
@pytest.mark.fast_compile
def test_samplers_stay_in_range_pod_in_drawer_lid_and_drawer_closed(variant):
    task = tasks.make("coffee_preparation", variant, env_config=EnvConfig(cameras=()))
    sample = jax.jit(jax.vmap(task.sample_objects, in_axes=(0, None)))
    qpos = np.asarray(sample(jax.random.split(jax.random.PRNGKey(0), 256), task.model.qpos0))
    ranges = prep.RANGES[variant]
    pos = {}
    for body, key in (("coffee_machine_root", "machine"), ("mug", "mug")):
        adr = task.free_joint_qpos(body)
        p, q = qpos[:, adr : adr + 3], qpos[:, adr + 3 : adr + 7]
        (xlo, xhi), (ylo, yhi), (alo, ahi) = ranges[key]
        assert np.all((p[:, 0] >= xlo - 1e-6) & (p[:, 0] <= xhi + 1e-6)), body
        assert np.all((p[:, 1] >= ylo - 1e-6) & (p[:, 1] <= yhi + 1e-6)), body
        yaw = np.mod(2 * np.arctan2(q[:, 3], q[:, 0]) - alo, 2 * np.pi) + alo
        assert np.all((yaw >= alo - 1e-5) & (yaw <= max(ahi, alo) + 1e-5)), body
        pos[key] = p
    # Neither overlaps the other or the fixed drawer (robosuite's horizontal-radius rejection).
    drawer = np.array(prep.DRAWER_POSE[:2])
    assert np.all(np.linalg.norm(pos["machine"][:, :2] - drawer, axis=-1)
                  > prep.DRAWER_RADIUS + prep.MACHINE_RADIUS)  # fmt: skip
    assert np.all(np.linalg.norm(pos["mug"][:, :2] - pos["machine"][:, :2], axis=-1)
                  > prep.MUG_RADIUS + prep.MACHINE_RADIUS)  # fmt: skip
    # The pod lies on the drawer's bottom inside its range (the drawer is turned by pi).
    adr = task.free_joint_qpos("coffee_pod")
    pod = qpos[:, adr : adr + 3]
    rel = np.array(prep.DRAWER_BOTTOM_CENTRE) - pod[:, :2]
    (xlo, xhi), (ylo, yhi) = prep._POD_XY
    assert np.all((rel[:, 0] >= xlo - 1e-6) & (rel[:, 0] <= xhi + 1e-6))
    assert np.all((rel[:, 1] >= ylo - 1e-6) & (rel[:, 1] <= yhi + 1e-6))
    np.testing.assert_allclose(pod[:, 2], prep.POD_Z, atol=1e-6)
    assert np.all(qpos[:, task.hinge_qpos] == 0.0) and np.all(qpos[:, task.drawer_qpos] == 0.0)
    if variant == "D2":  # widened: reaches beyond D1 on both sides
        d1 = prep.RANGES["D1"]["mug"][0]
        assert pos["mug"][:, 0].min() < d1[0] and pos["mug"][:, 0].max() > d1[1]


def test_scene_rests_and_the_drawer_carries_the_pod():
    """C MuJoCo (the same pairs as MJX): from a reset the pod, mug and machine stay put; pulled
    by its front the drawer opens past the stage's -0.19 m and the pod rides along in it."""
    task = tasks.make("coffee_preparation", "D1", env_config=EnvConfig(cameras=()))
    m = task.model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(jax.jit(task.sample_objects)(jax.random.PRNGKey(3), m.qpos0))
    mujoco.mj_forward(m, d)
    bodies = ("coffee_pod", "mug", "coffee_machine_root")
    start = {b: d.body(b).xpos.copy() for b in bodies}
    arm = d.qpos[:7].copy()

    def run(steps, pull=0.0):
        for _ in range(steps):
            d.qpos[:7], d.qvel[:7] = arm, 0.0  # the arm held where it was reset
            d.xfrc_applied[m.body("drawer_link").id, 1] = pull  # world +y: opens
            mujoco.mj_step(m, d)

    run(250)  # 0.5 s
    for b in bodies:
        assert np.linalg.norm(d.body(b).xpos - start[b]) < 2e-3, b
    assert abs(d.qpos[task.drawer_qpos]) < 1e-3 and d.qpos[task.hinge_qpos] < 0.01
    pod = d.body("coffee_pod").xpos.copy()
    run(500, pull=30.0)
    opened = -d.qpos[task.drawer_qpos]
    assert opened > -prep.DRAWER_OPENED
    np.testing.assert_allclose(d.body("coffee_pod").xpos - pod, [0, opened, 0], atol=5e-3)


def test_stages_horizon_and_registry(task):
    stages = task.stages()
    assert [s.name for s in stages] == ["grasp_mug", "place_mug_open_lid", "open_drawer",
                                        "grasp_pod", "insert_close"]  # fmt: skip
    refs = ["mug", "coffee_machine_root", "drawer", "coffee_pod", "coffee_machine_root"]
    assert [s.reference_object for s in stages] == refs
    assert stages[-1].termination is None and all(s.termination for s in stages[:-1])
    for s in stages:
        task.model.body(s.reference_object)  # every reference is a body (datagen_info records it)
    assert task.horizon == 800 and "coffee_preparation" in tasks.REGISTRY


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the scripted demonstrator's mug grasp fails on robosuite's physics (Euler, air, the "
    "mixed mug contacts): the handle slips out of the pads in the lift (0 of 8 D0 episodes on "
    "the CPU); README, deviations from robosuite",
)
def test_scripted_demo_grasps_and_carries_the_mug():
    """One D0 episode of the scripted demonstrator's first stage: the mug, grasped by its handle,
    is carried at least 3 cm above the table for 40 consecutive steps (2 s) within 300 steps. The
    carry to the machine takes longer than that; a grasp that slips lifts it for a few steps at
    a time."""
    task = tasks.make("coffee_preparation", "D0",
                      env_config=EnvConfig(cameras=(), terminate_on_success=False))  # fmt: skip
    mug = task.free_joint_qpos("mug")

    def lift(task, state):
        return state.data.qpos[mug + 2] - (prep.TABLE_Z - prep.MUG_BOTTOM)

    heights, unstable = scripted_signals(task, lift, jax.random.PRNGKey(1)[None], length=300)
    up = np.concatenate([[0], (heights[0] > 0.03).astype(int), [0]])
    edges = np.flatnonzero(np.diff(up))
    longest = int(np.max(edges[1::2] - edges[::2])) if len(edges) else 0
    assert longest >= 40, f"the mug was held up for at most {longest} consecutive steps"
    assert not unstable.any()


@pytest.mark.fast_compile
def test_first_step_slides_a_far_mug_turns_one_facing_the_base_and_skips_both_otherwise():
    """The demonstrator's branches (tasks/coffee_preparation/demo.py), seen in the first step.
    A mug whose handle is within a downward hand's reach and points away from the base skips
    `_rim_phases` and the turn on the table (`Phase.skip`) within that step, which then acts
    exactly as the mug hover does. With the mug at D2's far edge and its handle pointing away
    (0.89 m from the base), the hand heads for the cup's near wall, fingers open. With the handle
    pointing back at the base (D0's machine; mug yaw 105-150 degrees here), neither grasp keeps
    joint 7 in range for both the grasp and the carry: the mug is turned on the table first. A
    handle grasp whose fingers closed on air is tried again from the hover; one holding the bar
    (fingers at 7 mm) goes on lifting."""
    from tasks.coffee_preparation import demo  # noqa: PLC0415

    task = tasks.make("coffee_preparation", "D0", env_config=EnvConfig(cameras=()))
    env = task.make_env()
    init_script, script_step = task.demonstrator()
    mug = task.free_joint_qpos("mug")
    mug_z = prep.TABLE_Z - prep.MUG_BOTTOM
    n_rim = demo.N_RIM_PHASES  # the turn on the table follows them, then the mug hover
    hover = n_rim + demo.N_TURN_PHASES

    @jax.jit
    def step(mug_q, phase, fingers):
        state = env.reset(jax.random.PRNGKey(0))
        qpos = state.data.qpos.at[mug : mug + 7].set(mug_q)
        qpos = qpos.at[env.robot.finger_qpos].set(jnp.array([1.0, -1.0]) * fingers)
        state = state.replace(data=env.refresh(state.data.replace(qpos=qpos)))
        script = init_script(jax.random.PRNGKey(1)).replace(phase=jnp.int32(phase))
        return script_step(env, script, state)

    def first_step(mug_q, phase, fingers=controller.GRIPPER_INIT_QPOS[0]):
        return step(mug_q, phase, float(fingers))  # one compile for every call

    # Mug at (0, 0.1), handle along +y: 0.58 m from the base.
    near = jnp.asarray([0.0, 0.1, mug_z, 1.0, 0.0, 0.0, 0.0])
    action, script = first_step(near, 0)
    hover_action, hover_script = first_step(near, hover)
    assert int(script.phase) == hover == int(hover_script.phase)
    np.testing.assert_allclose(action, hover_action, atol=1e-6)

    # Mug at x 0.2875 (D2's edge), yaw -90 deg: the handle along +x, at x 0.328.
    far = jnp.asarray([0.2875, 0.0, mug_z, *_quat([0, 0, 1], -math.pi / 2)])
    handle_r = 0.2875 + demo._HANDLE_BAR_Y - float(demo._ROBOT_BASE[0])
    assert handle_r > demo._REACH_DOWN
    action, script = first_step(far, 0)
    assert int(script.phase) == 0
    assert action[0] > 0.1 and action[6] < 0  # out along +x, towards the near wall; fingers open

    # Mug at (0.1, 0.1): yaw 135 deg turns it on the table first, yaw 0 does not.
    facing = jnp.asarray([0.1, 0.1, mug_z, *_quat([0, 0, 1], math.radians(135))])
    _, script = first_step(facing, 0)
    assert int(script.phase) == n_rim and float(script.params["mug_turn"]) == 1.0
    # From joint 7 at 0.77 (the reset) the grasp in range is taken and the mug turned until joint 7
    # stands at -pi/2, from where the other grasp lies at +pi/2, inside the range.
    assert float(script.params["mug_q7_goal"]) == pytest.approx(-math.pi / 2)
    _, script = first_step(near, 0)
    assert int(script.phase) == hover and float(script.params["mug_turn"]) == 0.0

    # In the lift after the handle grasp: fingers closed on air (1 mm) go back to the hover, open;
    # fingers on the 1.3 cm bar (7 mm each) keep lifting.
    lift = hover + 3
    action, script = first_step(near, lift, 0.001)
    assert int(script.phase) == hover and int(script.t) == 0
    action, script = first_step(near, lift, 0.007)
    assert int(script.phase) == lift and action[6] > 0


def test_pod_carry_goes_beside_the_open_lid_only_where_the_straight_carry_crosses_it():
    """`coffee_demo.lane_beside_lid` on hand-computed carries, in a machine frame turned 90 degrees
    (machine-frame (x, y) is world (0.1 - y, -0.2 + x)). The holder's point is at machine
    y 0.107, in front of the lid's lane edge (0.095); the lid is |x| < 0.14 wide with the hand."""
    pos = jnp.array([0.1, -0.2, 0.9])
    rot = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

    def world(x, y, z=0.15):
        return pos + rot @ jnp.array([x, y, z])

    above = world(0.0, 0.107)
    cases = {  # hand (machine x, y) -> clear; crossing x at y 0.095 in the comments
        (0.43, -0.06): False,  # the pod behind the lid: crosses at x 0.031
        (-0.5, 0.05): False,  # the other side: crosses at x -0.105
        (0.30, 0.09): True,  # crosses at x 0.21, beside the lid
        (0.05, 0.11): True,  # already in front of the lid
    }
    for (x, y), clear in cases.items():
        ok, via = coffee_demo.lane_beside_lid(pos, rot, world(x, y), above)
        assert bool(ok) == clear, (x, y)
        side = 1.0 if x >= 0 else -1.0
        np.testing.assert_allclose(via, world(side * 0.16, 0.107), atol=1e-6)
