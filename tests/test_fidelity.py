"""The scenes against robosuite's physics: contact-pair parameters, obstacles, the controller path
in MJX against C MuJoCo at robosuite's options, cameras, and the OSC goal semantics."""

import math
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import tasks
from rgen_jax import geometry
from rgen_jax.sim import Env, EnvConfig, contacts, scene, wrappers
from rgen_jax.sim import controller as ctl
from rgen_jax.sim.reference import ReferenceSim, robosuite_model
from tasks.common import box_scene

# -- Pair parameters ------------------------------------------------------------------------

_MIX_XML = """
<mujoco><option cone="elliptic"/>
<worldbody>
 <geom name="floor" type="plane" size="1 1 0.1" friction="0.7 0.01 0.002" solref="0.03 0.8"/>
 <body pos="0 0 0.019"><freejoint/>
  <geom name="a" type="box" size="0.02 0.02 0.02" friction="2 0.05 0.0001" solref="0.01 0.5"
        solimp="0.95 0.99 0.001 0.4 3" condim="4" solmix="3" margin="0.002"/></body>
 <body pos="0.2 0 0.019"><freejoint/>
  <geom name="b" type="sphere" size="0.02" solref="-1000 -50" condim="6" gap="0.001"
        margin="0.003"/></body>
 <body pos="0.4 0 0.019"><freejoint/>
  <geom name="c" type="sphere" size="0.02" priority="1" friction="0.3 0.1 0.1" condim="1"/></body>
</worldbody></mujoco>"""


def test_mixing_rule_equals_mujocos_own_contacts():
    """`mix_pair` gives what C MuJoCo computes for geoms colliding by contype/conaffinity:
    solmix-weighted solref/solimp, max friction and condim, direct solrefs by min, priority,
    summed margins (all four branches)."""
    m = mujoco.MjModel.from_xml_string(_MIX_XML)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    seen = set()
    for c in d.contact[: d.ncon]:
        p = scene.mix_pair(m, c.geom1, c.geom2)
        seen.add(m.geom(c.geom2).name)
        assert p.condim == c.dim
        np.testing.assert_allclose(p.friction, c.friction, rtol=1e-12)
        np.testing.assert_allclose(p.solref, c.solref, rtol=1e-12)
        np.testing.assert_allclose(p.solimp, c.solimp, rtol=1e-12)
        assert math.isclose(p.margin, c.includemargin, abs_tol=1e-12)
    assert seen == {"a", "b", "c"}
    # By hand, floor and a: solmix 3 against 1 -> weight 1/4 on the floor's solref.
    a = scene.mix_pair(m, 0, 1)
    np.testing.assert_allclose(a.solref, (0.25 * 0.03 + 0.75 * 0.01, 0.25 * 0.8 + 0.75 * 0.5))
    assert a.friction == (2.0, 2.0, 0.05, 0.002, 0.002) and a.condim == 4


@pytest.mark.parametrize("name", sorted(tasks.REGISTRY))
def test_every_pair_is_mixed_from_its_geoms(name):
    """No pair keeps MuJoCo's pair defaults: each equals the mixing rule, or a deviation the
    task module names with its reason."""
    task = tasks.make(name, "D0")
    m = task.model
    for i in range(m.npair):
        assert scene.pair_params(m, i) == scene.expected_pair(m, i, task.contact_deviations)
        if scene.deviation_of(m, i, task.contact_deviations) is None:
            p = scene.pair_params(m, i)
            assert p == scene.mix_pair(m, int(m.pair_geom1[i]), int(m.pair_geom2[i]))
    for dev in task.contact_deviations:
        assert len(dev.reason) > 40


def _pair(m, g1, g2):
    for i in range(m.npair):
        if set(scene.pair_names(m, i)) == {g1, g2}:
            return scene.pair_params(m, i)
    raise AssertionError(f"no pair {g1} - {g2}")


def test_hand_computed_pairs_per_task():
    """One pair per task worked out by hand from robosuite's geom values."""
    m = tasks.make("threading", "D0").model
    # Needle and ring both 0.3 ("low friction to ensure easy insertion").
    p = _pair(m, "needle_obj_needle", "tripod_obj_ring_top")
    assert p.friction[:3] == pytest.approx((0.3, 0.3, 0.005)) and p.condim == 3
    m = tasks.make("coffee", "D0").model
    # Pod holder stave (machine: condim 4, 0.95/0.3/0.1) on the pod (1/0.01/1e-4): the larger
    # of each; the stiffness is the task's declared deviation.
    p = _pair(m, "coffee_pod_rim_0", "coffee_machine_pod_holder_stave_0")
    assert p.condim == 4 and p.friction == pytest.approx((1, 1, 0.3, 0.1, 0.1))
    assert p.solref == pytest.approx((0.02, 1.0))
    # Table (1, 0.005, 1e-4, solref 0.02) under the machine: solref (0.02 + 0.001) / 2.
    p = _pair(m, "coffee_machine_body", "table_collision")
    assert p.solref == pytest.approx((0.0105, 1.0)) and p.condim == 4
    assert p.solimp[:3] == pytest.approx((0.949, 0.974, 0.001))
    m = tasks.make("three_piece_assembly", "D0").model
    # Pads (2, 0.05, 1e-4, solref 0.01 0.5) on the table: solref (0.015, 0.75), friction 2.
    p = _pair(m, "finger1_pad_collision", "table_collision")
    assert p.solref == pytest.approx((0.015, 0.75)) and p.friction[:3] == pytest.approx(
        (2, 2, 0.05)
    )
    m = tasks.make("nut_assembly", "D0").model
    # Pad on the square peg (1, 0.005, 1e-4, solref 0.02): the pad's friction, solref halfway.
    p = _pair(m, "finger1_pad_collision", "peg1")
    assert p.solref == pytest.approx((0.015, 0.75)) and p.friction[:3] == pytest.approx(
        (2, 2, 0.05)
    )
    # The nuts' own pairs are a declared deviation (MuJoCo's defaults); their geoms are
    # robosuite's: the -x wall carries rolling friction 0.2 (square-nut.xml), the others 0.1.
    assert _pair(m, "square_nut_wall_py", "peg1") == scene.PAIR_DEFAULTS
    assert m.geom("square_nut_wall_nx").friction[2] == pytest.approx(0.2)
    assert m.geom("square_nut_wall_px").friction[2] == pytest.approx(0.1)
    m = tasks.make("coffee_preparation", "D0").model
    # The drawer's handle (1, 0.005, 1e-4) against a pad: the pad's friction, solref halfway.
    p = _pair(m, "drawer_handle_bar", "finger1_pad_collision")
    assert p.solref == pytest.approx((0.015, 0.75)) and p.friction[0] == pytest.approx(2.0)
    # A deviation: the mug's pad contacts stiffer than the mix, the rest mixed (condim 4).
    p = _pair(m, "mug_handle_bar", "finger1_pad_collision")
    assert p.solref == pytest.approx((0.004, 1.0)) and p.condim == 4


def test_a_deviation_that_matches_nothing_is_an_error(tmp_path):
    dev = scene.ContactDeviation("no_such_geom", "table_collision", reason="renamed away")
    with pytest.raises(ValueError, match="match no pair"):
        scene.load_scene(tasks.make("threading", "D0").scene, (dev,))


def test_coffee_lid_weighs_robosuites_91_grams():
    m = tasks.make("coffee", "D0").model
    assert m.body("coffee_machine_lid_main").mass[0] == pytest.approx(0.091, abs=1e-4)


# -- Obstacles ------------------------------------------------------------------------------


def _drive_hand(model, qpos, target, steps=30):
    """Drive grip_site towards `target` (C MuJoCo at robosuite's options, the same OSC); returns
    the eef positions and the deepest robot contact (m, negative = penetration)."""
    sim = ReferenceSim(robosuite_model(model))
    sim.reset(qpos)
    arm = ("link", "right_", "left", "finger")
    robot = {
        i for i in range(model.ngeom) if model.body(int(model.geom_bodyid[i])).name.startswith(arm)
    }
    deepest, path = 0.0, []
    for _ in range(steps):
        pos, _ = sim.eef()
        a = np.zeros(7)
        a[:3] = np.clip((np.asarray(target) - pos) / 0.05, -1, 1)
        a[6] = 1.0  # fingers closed: the hand is a blunt tool
        sim.step(a)
        path.append(sim.eef()[0])
        for c in sim.data.contact[: sim.data.ncon]:
            if c.geom1 in robot or c.geom2 in robot:
                deepest = min(deepest, float(c.dist))
    return np.array(path), deepest


def _init_qpos(model):
    q = model.qpos0.copy()
    q[:7] = ctl.INIT_QPOS
    q[7:9] = ctl.GRIPPER_INIT_QPOS
    return q


def _place(model, q, body, pos):
    adr = model.jnt_qposadr[model.body(body).jntadr[0]]
    q[adr : adr + 3] = pos
    q[adr + 3 : adr + 7] = (1, 0, 0, 0)


@pytest.mark.slow
@pytest.mark.fast_compile
def test_the_hand_stops_at_the_three_piece_base_and_a_peg():
    """Driven 4-12 cm through an obstacle, the hand stops at its surface (a few mm at most
    inside), where without the robot-obstacle pairs it passed through. (The coffee machine's
    tower has no arm pairs yet: README, deviations from robosuite.)"""
    # Three Piece: down onto the base's +y bar (top at 0.8 + 0.038).
    task = tasks.make("three_piece_assembly", "D0")
    m = task.model
    q = _init_qpos(m)
    _place(m, q, "base", (-0.1, -0.076, 0.819))
    _place(m, q, "piece_1", (0.2, 0.2, 0.85))
    _place(m, q, "piece_2", (0.2, -0.2, 0.87))
    path, deepest = _drive_hand(m, q, (-0.1, 0.0, 0.80))
    assert path[-1][2] > 0.834 and deepest > -0.004, (path[-1], deepest)
    # Nut Assembly: sideways into the square peg.
    task = tasks.make("nut_assembly", "D0")
    m = task.model
    q = _init_qpos(m)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    peg = d.geom_xpos[m.geom("peg1").id].copy()
    start = np.array([peg[0] - 0.1, peg[1], 0.88])
    path, deepest = _drive_hand(m, _reach(m, q, start), (peg[0] + 0.05, peg[1], 0.88), steps=35)
    assert path[-1][0] < peg[0] - 0.016 and deepest > -0.004, (path[-1], peg, deepest)


def _reach(m, q, target, steps=40):
    """An arm configuration with grip_site at `target` (C MuJoCo, OSC, nothing in the way)."""
    sim = ReferenceSim(robosuite_model(m, iterations=10, ls_iterations=8))
    sim.reset(q)
    for _ in range(steps):
        pos, _ = sim.eef()
        a = np.zeros(7)
        a[:3] = np.clip((np.asarray(target) - pos) / 0.05, -1, 1)
        a[6] = 1.0
        sim.step(a)
    return sim.data.qpos.copy()


# -- The controller path against C MuJoCo -----------------------------------------------------


def _actions():
    """60 OSC_POSE steps: translations, a 15-step wrist yaw, a combined move."""
    a = np.zeros((60, 7), np.float32)
    a[:, 6] = -1
    a[0:8, 0], a[8:14, 1], a[14:20, 2] = 0.6, -0.5, 0.4
    a[20:35, 5] = 0.6
    a[35:60, [0, 2, 3, 4]] = (-0.3, -0.2, 0.2, -0.15)
    return a


@pytest.mark.slow
@pytest.mark.fast_compile
def test_eef_path_matches_c_mujoco_at_robosuites_options():
    """The same 60 actions give the same end-effector path in MJX (the scene's options: Euler,
    10 iterations, robosuite's air) as in C MuJoCo at robosuite's (Euler, 100 iterations, air),
    within 2 mm and 1 degree; without the air the wrist yaw alone drifts by about 8 degrees."""
    actions = _actions()
    model = box_scene()
    env = Env(model, EnvConfig(cameras=(), init_noise=0.0), objects=("box",))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    site = env.robot.eef_site

    def body(state, a):
        state = env.step(state, a)
        return state, (state.data.site_xpos[site], state.data.site_xmat[site].reshape(3, 3))

    pos, rot = jax.device_get(jax.jit(lambda s: jax.lax.scan(body, s, actions)[1])(state))
    ref = ReferenceSim(robosuite_model(model))
    ref.reset(np.asarray(state.data.qpos))
    still = ReferenceSim(robosuite_model(model, density=0.0, viscosity=0.0))
    still.reset(np.asarray(state.data.qpos))
    for t, a in enumerate(actions):
        ref.step(a)
        p, r = ref.eef()
        assert np.linalg.norm(p - pos[t]) < 2e-3, t
        assert np.degrees(float(geometry.rotation_angle(jnp.asarray(r), rot[t]))) < 1.0, t
        if t < 35:
            still.step(a)
    yaw_drift = np.degrees(float(geometry.rotation_angle(jnp.asarray(still.eef()[1]), rot[34])))
    assert yaw_drift > 4.0


@pytest.mark.slow
def test_a_pushed_box_moves_as_in_c_mujoco():
    """The open gripper pushes the free 4 cm box 10 cm along x: it travels as far as in C MuJoCo
    at robosuite's options (median over 8 starts within 6 mm; MJX's box-box contact turns it
    more, see README). A push is chaotic: in MJX, arm starts 1e-6 rad apart end 1 cm apart
    sideways, and C MuJoCo's sideways travel spreads 2.7-8.3 mm over box starts 0.5 mm apart, so
    one run compares float rounding; the medians over 8 starts shifted by +-0.5 mm are compared."""
    targets = np.array([(-0.075, 0.035, 0.835)] * 20 + [(0.03, 0.035, 0.835)] * 25, np.float32)
    model = box_scene()
    env = Env(model, EnvConfig(cameras=(), init_noise=0.0), objects=("box",))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    b = int(env.object_bodies[0])
    adr = int(model.jnt_qposadr[model.body_jntadr[b]])
    shifts = [(dx, dy) for dx in (-5e-4, 5e-4) for dy in (-5e-4, 0.0, 5e-4)] + [(0, 0), (0, 1e-3)]
    shifts = np.array(shifts, np.float32)

    def body(s, t):
        pos = s.data.site_xpos[env.robot.eef_site]
        a = jnp.concatenate([jnp.clip((t - pos) / 0.05, -1, 1), jnp.zeros(3), jnp.array([-1.0])])
        return env.step(s, a), None

    def start(shift):
        return env.state_at(state.data.qpos.at[adr : adr + 2].add(shift), state.data.qvel)

    @jax.jit
    def push(shifts):
        s = jax.vmap(start)(shifts)
        end = wrappers.batched_scan(body, s, jnp.asarray(targets))[0]
        return end.data.xpos[:, b] - s.data.xpos[:, b]

    moved_mjx = np.median(np.asarray(push(jnp.asarray(shifts))), axis=0)
    ref = ReferenceSim(robosuite_model(model))
    moved_c = []
    for shift in shifts:
        qpos = np.asarray(state.data.qpos).copy()
        qpos[adr : adr + 2] += shift
        ref.reset(qpos)
        p0 = ref.data.xpos[b].copy()
        for t in targets:
            a = np.zeros(7)
            a[:3] = np.clip((t - ref.eef()[0]) / 0.05, -1, 1)
            a[6] = -1
            ref.step(a)
        moved_c.append(ref.data.xpos[b] - p0)
    moved_c = np.median(moved_c, axis=0)
    assert moved_c[0] > 0.04  # the push happened
    np.testing.assert_allclose(moved_mjx, moved_c, atol=6e-3)
    assert abs(moved_mjx[2]) < 2e-3  # not thrown


# -- Cameras --------------------------------------------------------------------------------

_AGENTVIEW = ((0.5, 0, 1.35), (0.653, 0.271, 0.271, 0.653))
_AGENTVIEW_FULL = ((0.753078, 0, 1.519473), (0.643241, 0.293668, 0.293668, 0.643241))


@pytest.mark.parametrize(
    "name, pose, cameras",
    [
        ("threading", _AGENTVIEW, ("agentview", "robot0_eye_in_hand", "sideview")),
        ("coffee", _AGENTVIEW, ("agentview", "robot0_eye_in_hand")),
        ("three_piece_assembly", _AGENTVIEW_FULL, ("agentview", "robot0_eye_in_hand")),
        ("nut_assembly", _AGENTVIEW, ("agentview", "robot0_eye_in_hand")),
        ("coffee_preparation", _AGENTVIEW_FULL, ("agentview", "robot0_eye_in_hand")),
    ],
)
def test_agentview_pose_and_camera_set_as_mimicgen(name, pose, cameras):
    """agentview within 1 mm / 0.1 degree of robosuite's pose for the task (MimicGen swaps in the
    full-table view for Three Piece Assembly and Coffee Preparation); the paper's camera set."""
    task = tasks.make(name, "D0")
    m = task.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam = m.camera("agentview").id
    np.testing.assert_allclose(d.cam_xpos[cam], pose[0], atol=1e-3)
    want = np.zeros(9)
    quat = np.asarray(pose[1]) / np.linalg.norm(pose[1])
    mujoco.mju_quat2Mat(want, quat)
    got = d.cam_xmat[cam].reshape(3, 3)
    angle = np.degrees(np.arccos(np.clip((np.trace(want.reshape(3, 3).T @ got) - 1) / 2, -1, 1)))
    assert angle < 0.1
    assert task.cameras == cameras


# -- Controller semantics and the tolerant grasp ---------------------------------------------


def _contacts(pairs):
    geom = np.array(pairs, np.int32).reshape(-1, 2)
    dist = np.full(len(geom), -1e-4)
    return types.SimpleNamespace(_impl=types.SimpleNamespace(contact=types.SimpleNamespace(
        geom=jnp.asarray(geom), dist=jnp.asarray(dist))))  # fmt: skip


def test_tolerant_grasp_on_constructed_contacts():
    """MimicGen `_check_grasp_tolerant`: two pads, or a pad and the other finger; not a pad and
    its own finger, not one pad alone (ids: pads 1, 2; fingers 3, 4; object 10, 11)."""
    pad1, pad2, f1, f2, obj = (np.array([i]) for i in (1, 2, 3, 4, 10))
    obj = np.array([10, 11])

    def tolerant(pairs):
        return bool(contacts.grasped_tolerant(_contacts(pairs), pad1, pad2, f1, f2, obj))

    assert tolerant([(1, 10), (2, 11)])
    assert tolerant([(3, 10), (2, 10)]) and tolerant([(11, 4), (1, 11)])
    assert not tolerant([(1, 10), (3, 10)]) and not tolerant([(1, 10)])
    assert not tolerant([(3, 10), (4, 11)])
    assert not bool(contacts.grasped(_contacts([(3, 10), (2, 10)]), pad1, pad2, obj))


def test_the_reference_controller_reads_what_a_full_conversion_gives():
    """`ReferenceSim` hands the controller a converted template with the fields it reads
    refreshed (a full `mjx.put_data` per substep is most of a reference step): the goal and
    torques at a moving, contact-rich state equal those of a full conversion."""
    model = box_scene()
    sim = ReferenceSim(robosuite_model(model))
    qpos = model.qpos0.copy()
    sim.reset(qpos)
    a = np.array([0.4, -0.3, -0.8, 0.2, 0.1, -0.2, 1.0])
    for _ in range(6):
        sim.step(a)
    fast = sim._mjx_data()
    full = mjx.put_data(sim._kin_model, sim._kin_data, impl="jax")
    goal_fast = sim._goal(fast, sim.cs, jnp.asarray(a[:6], jnp.float32))
    goal_full = sim._goal(full, sim.cs, jnp.asarray(a[:6], jnp.float32))
    for x, y in zip(jax.tree.leaves(goal_fast), jax.tree.leaves(goal_full), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for x, y in zip(sim._torques(fast, goal_fast), sim._torques(full, goal_full), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert np.abs(np.asarray(sim._torques(fast, goal_fast)[0])).max() > 0.1  # a real torque
