"""HSP heads, losses, behaviour cloning on tiny synthetic problems, checkpoint round trip."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from rgen_jax import geometry
from rgen_jax.policy import bc, checkpoint
from rgen_jax.policy import networks as nets

STATE_CFG = nets.NetConfig(cameras=(), lowdim=("x",), hidden=(64, 64))


def _rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _fit(kind, samples, cfg=STATE_CFG, steps=1500, pos_weight=1.0, **bc_kw):
    rng = np.random.default_rng(0)
    train, val = bc.split_by_demo(samples, 0.2, rng)
    model = bc.make_model(kind, cfg, train, seed=0)
    config = bc.BCConfig(steps=steps, batch_size=64, lr=3e-3, log_every=steps // 3, **bc_kw)
    model, history = bc.train(model, bc.make_loss(kind, cfg, pos_weight), train, val, config)
    return model, history


def test_pose_loss_zero_on_identity_and_symmetric_in_quaternion_sign():
    eye = jnp.eye(4)
    assert float(nets.pose_loss(eye, eye)) == 0.0
    assert float(nets.quat_pose_loss(eye, jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))) == 0.0
    T = geometry.pose_matrix(jnp.array([0.1, -0.2, 0.3]), jnp.asarray(_rotz(0.7)))
    q = jnp.array([0.9, 0.1, -0.3, 0.2])
    q = q / jnp.linalg.norm(q)
    pos = jnp.array([0.0, 0.05, 0.2])
    a, b = nets.quat_pose_loss(T, pos, q), nets.quat_pose_loss(T, pos, -q)
    np.testing.assert_allclose(a, b, rtol=1e-6)
    assert float(a) > 0
    # Hand-computed: 1 cm at pos_scale 0.1 -> 0.01; rotation by theta -> 8 sin^2(theta / 2).
    shifted = eye.at[0, 3].set(0.01)
    np.testing.assert_allclose(nets.pose_loss(shifted, eye), 0.01, rtol=1e-5)
    rot = geometry.pose_matrix(jnp.zeros(3), jnp.asarray(_rotz(0.3), jnp.float32))
    np.testing.assert_allclose(nets.pose_loss(rot, eye), 8 * np.sin(0.15) ** 2, rtol=1e-5)


def test_rot6d_round_trip_and_paper_pose_distance():
    R = jnp.asarray(_rotz(1.1) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]), jnp.float32)
    np.testing.assert_allclose(geometry.rot6d_to_mat(geometry.mat_to_rot6d(R)), R, atol=1e-6)
    # App. D: |dp| + acos(|q_a . q_b|) / pi; a 0.2 rad turn has q_a . q_b = cos(0.1).
    Ta = jnp.eye(4)
    Tb = geometry.pose_matrix(jnp.array([0.03, 0.0, 0.04]), jnp.asarray(_rotz(0.2), jnp.float32))
    np.testing.assert_allclose(geometry.paper_pose_distance(Ta, Tb), 0.05 + 0.1 / np.pi, rtol=1e-5)
    np.testing.assert_allclose(geometry.paper_pose_distance(Tb, Tb), 0.0, atol=1e-6)


def _demo_ids(n, per=10):
    return np.repeat(np.arange(n // per), per).astype(np.int32)


@pytest.mark.fast_compile
def test_pose_head_learns_a_pose_that_depends_on_the_observation():
    rng = np.random.default_rng(1)
    n = 600
    x = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    T = np.tile(np.eye(4), (n, 1, 1)).astype(np.float32)
    T[:, :3, 3] = 0.1 * x + np.array([0.5, 0.0, 0.9])
    T[:, :3, :3] = np.stack([_rotz(0.8 * a) for a in x[:, 0]])
    samples = {"obs": {"x": x}, "T_init": T, "demo": _demo_ids(n)}
    _, history = _fit(nets.POSE, samples)
    last = history[-1]
    assert last["val_pos_err_m"] < 0.01, last
    assert last["val_rot_err_deg"] < 5.0, last


@pytest.mark.fast_compile
def test_gmm_head_keeps_both_modes_of_a_bimodal_action():
    """Half the demos go left, half right, from the same observation: a GMM keeps both modes
    (its most likely mean is one of them, not their average) and fits a conditional mode."""
    rng = np.random.default_rng(2)
    n = 800
    x = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    side = np.where(rng.uniform(size=n) < 0.5, -0.6, 0.6)
    action = np.zeros((n, 7), np.float32)
    action[:, 0] = side + 0.02 * rng.normal(size=n)
    action[:, 1] = 0.5 * x[:, 0]  # a unimodal, observation-dependent dimension
    action[:, 2:6] = 0.05 * rng.normal(size=(n, 4))  # generation's action noise
    action[:, 6] = np.where(x[:, 0] > 0, 1.0, -1.0)  # the gripper, binary

    samples = {"obs": {"x": x}, "action": action, "demo": _demo_ids(n)}
    model, _ = _fit(nets.SKILL, samples, steps=2000)
    out = jax.vmap(model)({"x": jnp.asarray(x[:50])})
    modes = jax.vmap(lambda o: nets.gmm_mode(STATE_CFG, o))(out)
    assert np.all(np.abs(np.abs(np.asarray(modes[:, 0])) - 0.6) < 0.1), modes[:, 0]
    np.testing.assert_allclose(modes[:, 1], 0.5 * x[:50, 0], atol=0.08)
    np.testing.assert_array_equal(modes[:, 6], np.where(x[:50, 0] > 0, 1.0, -1.0))
    samples_a = jax.vmap(lambda k, o: nets.gmm_sample(STATE_CFG, k, o))(
        jax.random.split(jax.random.PRNGKey(0), 50), out
    )
    assert (np.asarray(samples_a[:, 0]) > 0).any() and (np.asarray(samples_a[:, 0]) < 0).any()


def test_termination_head_learns_an_imbalanced_threshold():
    rng = np.random.default_rng(3)
    n = 1000
    x = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    label = x[:, 0] > 0.6  # 20 % positives
    samples = {"obs": {"x": x}, "label": label, "demo": _demo_ids(n)}
    pos_weight = float((~label).sum() / label.sum())
    _, history = _fit(nets.TERM, samples, pos_weight=pos_weight)
    last = history[-1]
    assert last["val_accuracy"] > 0.95, last
    assert last["val_recall"] > 0.9, last


def test_classifiers_share_one_trainer_and_padding_rows_are_never_drawn():
    """Twelve samples at x = 0, all terminations: the set is padded to 256 rows of x = 0
    labelled False, so a classifier trained on draws of the padding would learn "rarely"
    (a logit near log(12 / 244) = -3); it learns "always". A second classifier, on a set of
    another size and balance, trains in the program the first one compiled."""

    def fit(n, pos_weight):
        samples = {"obs": {"x": np.zeros((n, 1), np.float32)}, "label": np.ones(n, bool),
                   "demo": np.arange(n, dtype=np.int32)}  # fmt: skip
        model = bc.make_model(nets.TERM, STATE_CFG, samples, seed=0)
        config = bc.BCConfig(steps=400, batch_size=32, lr=1e-2, log_every=200)
        loss = bc.make_loss(nets.TERM, STATE_CFG, pos_weight)
        model, _ = bc.train(model, loss, samples, None, config)
        return float(model({"x": jnp.zeros(1)})[0])

    assert bc.padded_rows(12) == 256 and bc.padded_rows(1025) == 1280
    assert fit(12, 1.0) > 2.0
    programs = bc._chunk._cache_size()
    assert fit(40, 3.0) > 2.0
    assert bc._chunk._cache_size() == programs


def test_termination_metrics_without_positive_validation_labels_are_left_out():
    """A validation set without a positive label (a stage whose held-out demo never reached
    its termination) reports accuracy and specificity, and no recall rather than NaN."""
    rng = np.random.default_rng(5)
    n = 200
    x = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    samples = {"obs": {"x": x}, "label": x[:, 0] > 0.5, "demo": _demo_ids(n)}
    train, val = bc.split_by_demo(samples, 0.2, rng)
    keep = ~val["label"]
    val = jax.tree.map(lambda a: a[keep], val)
    model = bc.make_model(nets.TERM, STATE_CFG, train, seed=0)
    config = bc.BCConfig(steps=20, batch_size=32, lr=3e-3, log_every=10)
    _, history = bc.train(model, bc.make_loss(nets.TERM, STATE_CFG), train, val, config)
    for row in history:
        assert "val_recall" not in row and "val_specificity" in row, row
        assert all(np.isfinite(v) for v in row.values()), row


@pytest.mark.fast_compile
def test_image_encoder_learns_where_a_bright_square_is():
    """A tiny image problem through the conv encoder with random-shift augmentation."""
    rng = np.random.default_rng(4)
    n, size = 400, 24
    images = np.zeros((n, size, size, 3), np.uint8)
    left = rng.uniform(size=n) < 0.5
    for i in range(n):
        c = rng.integers(3, 8) if left[i] else rng.integers(16, 21)
        r = rng.integers(4, 20)
        images[i, r - 2 : r + 2, c - 2 : c + 2] = 255
    cfg = nets.NetConfig(
        cameras=("cam",),
        lowdim=("x",),
        image_size=(size, size),
        channels=8,
        feature_dim=16,
        hidden=(32,),
    )
    samples = {
        "obs": {"cam": images, "x": np.zeros((n, 1), np.float32)},
        "label": left,
        "demo": _demo_ids(n),
    }
    _, history = _fit(nets.TERM, samples, cfg=cfg, steps=300, augment_pad=2)
    assert history[-1]["val_accuracy"] > 0.9, history[-1]


def test_random_shift_is_a_bounded_translation():
    img = jnp.arange(8 * 8 * 3, dtype=jnp.float32).reshape(8, 8, 3)
    out = nets.random_shift(jax.random.PRNGKey(0), img, pad=2)
    assert out.shape == img.shape
    found = False
    padded = np.pad(np.asarray(img), ((2, 2), (2, 2), (0, 0)), mode="edge")
    for dy in range(5):
        for dx in range(5):
            found |= np.array_equal(padded[dy : dy + 8, dx : dx + 8], np.asarray(out))
    assert found
    assert np.array_equal(nets.random_shift(jax.random.PRNGKey(0), img, pad=0), img)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    cfg = nets.NetConfig(cameras=(), lowdim=("x",), hidden=(16,))
    models = [nets.HSPNet(nets.SKILL, cfg, 3, nnx.Rngs(k)) for k in range(2)]
    models[1].in_mean[...] = jnp.array([0.1, 0.2, 0.3])
    checkpoint.save_stage_models(tmp_path / "skill", models, {"note": "test"})
    graphdef, stacked, cfg2, meta = checkpoint.load_stage_models(tmp_path / "skill")
    assert cfg2 == cfg and meta["n_stages"] == 2 and meta["note"] == "test"
    x = {"x": jnp.array([0.5, -0.2, 0.9])}
    for k in range(2):
        np.testing.assert_array_equal(checkpoint.stage_model(graphdef, stacked, k)(x), models[k](x))
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        checkpoint.load_stage_models(tmp_path / "missing")


def test_input_noise_has_the_asked_std_and_leaves_images_alone():
    """BC's low-dimensional input noise: zero-mean, the given per-dimension std; an image key is
    untouched without random shift."""
    n = 20_000
    obs = {
        "pos": jnp.tile(jnp.asarray([1.0, -2.0, 3.0]), (n, 1)),
        "image": jnp.full((n, 2, 2, 3), 7, jnp.uint8),
    }
    std = jnp.asarray([0.01, 0.1, 1.0])
    out = bc._augment(jax.random.PRNGKey(0), obs, ("image",), 0, {"pos": std})
    noise = np.asarray(out["pos"] - obs["pos"])
    np.testing.assert_allclose(noise.std(0), std, rtol=0.03)
    assert np.all(np.abs(noise.mean(0)) < 4 * np.asarray(std) / np.sqrt(n)), noise.mean(0)
    np.testing.assert_array_equal(np.asarray(out["image"]), np.asarray(obs["image"]))
    same = bc._augment(jax.random.PRNGKey(0), obs, ("image",), 0, {})
    np.testing.assert_array_equal(np.asarray(same["pos"]), np.asarray(obs["pos"]))
