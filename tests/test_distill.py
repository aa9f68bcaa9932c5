"""Pose distillation and termination fine-tuning on small problems (`rgen_jax.rl.distill`,
`rgen_jax.rl.terms`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgen_jax import geometry
from rgen_jax.policy import bc
from rgen_jax.policy import hsp as hsp_lib
from rgen_jax.policy import networks as nets
from rgen_jax.rl import distill, terms

CFG = nets.NetConfig(cameras=(), lowdim=("object",), hidden=(64, 64))


def _teacher(obj: np.ndarray) -> np.ndarray:
    """The privileged teacher of a toy stage: 10 cm above the object, yawed with it."""
    out = []
    for x, y, yaw in obj:
        rot = np.asarray(geometry.axis_angle_to_mat(jnp.array([0.0, 0.0, 1.0]) * yaw))
        out.append(np.asarray(geometry.pose_matrix(jnp.array([x, y, 0.9]), rot)))
    return np.stack(out).astype(np.float32)


def _samples(rng, n, spread, episodes=None):
    obj = rng.uniform(-spread, spread, (n, 3)).astype(np.float32)
    demo = np.arange(n) if episodes is None else rng.integers(0, episodes, n)
    return {"obs": {"object": obj}, "T_init": _teacher(obj), "demo": demo.astype(np.int32)}


@pytest.mark.slow
@pytest.mark.fast_compile
def test_distillation_cuts_the_pose_error_on_held_out_teacher_labels():
    """A predictor behaviour-cloned from 5 demos (the narrow range they cover) is distilled on
    2000 teacher-labelled rollout states of the wide range: its error on held-out teacher
    labels falls by at least 3x in position and rotation."""
    rng = np.random.default_rng(0)
    few = _samples(rng, 5, 0.05)
    cfg = bc.BCConfig(steps=600, batch_size=64, lr=1e-3, val_fraction=0.0, log_every=200)
    student = bc.make_model(nets.POSE, CFG, few, seed=0)
    student, _ = bc.train(student, bc.make_loss(nets.POSE, CFG), few, None, cfg)
    held_out = _samples(rng, 400, 0.3)
    before = distill.pose_error(student, held_out)
    teacher = _samples(rng, 2000, 0.3, episodes=100)
    distilled, history = distill.train_student(student, teacher, cfg.__class__(
        steps=2000, batch_size=128, lr=1e-3, val_fraction=0.1, log_every=500))  # fmt: skip
    after = distill.pose_error(distilled, held_out)
    assert "val_pos_err_m" in history[-1]
    assert after["pos_err_m"] < before["pos_err_m"] / 3, (before, after)
    assert after["rot_err_deg"] < before["rot_err_deg"] / 3, (before, after)
    assert after["samples"] == 400


def test_records_become_per_stage_samples_with_whole_episodes_held_out():
    """Valid record slots go to their stage's set, tagged with their episode; a split by
    episode keeps each episode on one side; DAgger's aggregation joins the iterations."""
    n, slots = 6, 3
    stage = np.tile(np.array([0, 1, 1]), (n, 1))
    valid = np.ones((n, slots), bool)
    valid[:, 2] = False  # empty slots
    recs = hsp_lib.Records(
        obs={"object": np.arange(n * slots, dtype=np.float32).reshape(n, slots, 1)},
        pose=np.tile(np.eye(4, dtype=np.float32), (n, slots, 1, 1)),
        label=np.zeros((n, slots), bool),
        stage=stage,
        valid=valid,
    )
    per_stage = distill.record_samples(recs, 2, episode_offset=10)
    assert [len(s["demo"]) for s in per_stage] == [n, n]
    np.testing.assert_array_equal(per_stage[1]["obs"]["object"][:, 0], np.arange(n) * slots + 1)
    np.testing.assert_array_equal(per_stage[0]["demo"], np.arange(n) + 10)
    rest, held = distill.split_episodes(per_stage[0], np.array([10, 13]))
    assert set(held["demo"]) == {10, 13} and not set(rest["demo"]) & {10, 13}
    joined = distill.concat(per_stage[0], per_stage[1])
    assert len(joined["demo"]) == 2 * n and joined["T_init"].shape == (2 * n, 4, 4)


def test_success_predictor_rejects_early_terminations_and_keeps_the_good_ones():
    """A constructed stage: its termination fires with the piece at a random depth, and the
    task then succeeds only where the piece was pushed past 1 cm (early terminations fail).
    The predictor learns it from the rollouts' terminations, and the rule p <= 0.4 rejects
    the early ones while keeping the good ones."""
    rng = np.random.default_rng(0)
    n, size = 2000, 6
    state = rng.normal(0, 1, (n, size)).astype(np.float32)
    depth = rng.uniform(0, 0.02, n).astype(np.float32)
    state[:, 2] = depth
    success = depth > 0.01
    done = np.zeros((n, 2), bool)
    done[:, 0] = True
    end_state = np.zeros((n, 2, size), np.float32)
    end_state[:, 0] = state

    # The final policy states' fields that `success_samples` reads.
    h = hsp_lib.HSPState(*[None] * len(hsp_lib.HSPState.__dataclass_fields__)).replace(
        stage_done=done, end_state=end_state, success=success, unstable=np.zeros(n, bool)
    )
    samples = terms.success_samples(h, 2)
    assert len(samples[1]["demo"]) == 0 and len(samples[0]["demo"]) == n
    cfg = bc.BCConfig(steps=1500, batch_size=128, lr=1e-3, val_fraction=0.1, log_every=500)
    model, _ = terms.train_success(samples[0], (64, 64), cfg)
    test = rng.normal(0, 1, (500, size)).astype(np.float32)
    test[:, 2] = rng.uniform(0, 0.02, 500)
    far = np.abs(test[:, 2] - 0.01) > 0.002  # clear of the boundary
    p = np.asarray(jax.nn.sigmoid(jax.vmap(model)({terms.STATE_KEY: jnp.asarray(test)})[:, 0]))
    good = test[:, 2] > 0.01
    report = terms.rejection_report(p[far], good[far], 0.4)
    assert report["rejected_of_failures"] >= 0.95, report
    assert report["kept_of_successes"] >= 0.95, report
    reject = np.asarray(hsp_lib.reject_rule(jnp.asarray(p), jnp.asarray(True)))
    np.testing.assert_array_equal(reject, p <= 0.4)
    assert not np.asarray(hsp_lib.reject_rule(jnp.asarray(p), jnp.asarray(False))).any()


def test_class_weight_balances_the_two_classes():
    assert terms.class_weight(np.array([1, 0, 0, 0], bool)) == 3.0
    assert terms.class_weight(np.array([1, 1], bool)) == 1.0
    assert terms.class_weight(np.array([], bool)) == 1.0
