"""Data generation: transform algebra, stage splits, source selection, source-demo replay."""

import dataclasses
import json
import math
import re

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tasks
from rgen_jax import geometry
from rgen_jax.datagen import __main__ as datagen_cli
from rgen_jax.datagen import mimicgen
from rgen_jax.datagen import run as datagen_run
from rgen_jax.demos import collect, hdf5
from rgen_jax.demos import source as src_lib
from rgen_jax.sim import controller as ctl


def _pose(pos, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = pos
    return T


def test_transform_follows_the_object_by_hand():
    # Object at (0.1, 0, 0.8) yaw 0; the eef 0.05 m above it, pointing down.
    T_obj_src = _pose([0.1, 0.0, 0.8], 0.0)
    T_eef = _pose([0.1, 0.0, 0.85], 0.0)
    T_eef[:3, :3] = np.diag([1.0, -1.0, -1.0])
    # The object moves to (0, 0.2, 0.8) and turns 90 degrees about z.
    T_obj_new = _pose([0.0, 0.2, 0.8], math.pi / 2)
    out = np.asarray(src_lib.transform_to_object(*map(jnp.asarray, (T_eef, T_obj_src, T_obj_new))))
    np.testing.assert_allclose(out[:3, 3], [0.0, 0.2, 0.85], atol=1e-6)
    # The eef x axis (world +x before) turns with the object to world +y.
    np.testing.assert_allclose(out[:3, 0], [0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(out[:3, 2], [0.0, 0.0, -1.0], atol=1e-6)
    # An offset eef keeps its offset in the object frame: 3 cm along object x -> world y.
    T_eef[0, 3] += 0.03
    out = np.asarray(src_lib.transform_to_object(*map(jnp.asarray, (T_eef, T_obj_src, T_obj_new))))
    np.testing.assert_allclose(out[:3, 3], [0.0, 0.23, 0.85], atol=1e-6)
    # The same object pose is the identity; pose_inv inverts.
    same = src_lib.transform_to_object(
        jnp.asarray(T_eef), jnp.asarray(T_obj_new), jnp.asarray(T_obj_new)
    )
    np.testing.assert_allclose(np.asarray(same), T_eef, atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(src_lib.pose_inv(jnp.asarray(T_obj_new))) @ T_obj_new, np.eye(4), atol=1e-6
    )


def test_carried_stage_moves_the_held_object_along_the_source_path():
    """An insert carried by its held object: whatever the new grasp, the held object's poses
    along the new segment equal the source's held-object poses carried to the new reference
    pose (by hand: a 1 cm shorter, 10-degree turned grasp shifts the hand, not the object)."""
    # Source: stage 1 (carried) holds an object 5 cm along the grip's x.
    T_eef = np.stack([_pose([0.1, 0.0, 0.9 - 0.01 * i], 0.0) for i in range(3)])
    held_src = _pose([0.05, 0.0, 0.0], 0.0)
    f32 = jnp.float32
    sources = src_lib.SourceSegments(
        T_world_eef=jnp.asarray(np.stack([T_eef, T_eef])[None], f32),
        gripper=jnp.ones((1, 2, 3)),
        length=jnp.full((1, 2), 3, jnp.int32),
        T_world_obj=jnp.asarray(np.stack([np.eye(4), _pose([0.2, 0.0, 0.8], 0.0)])[None], f32),
        start=jnp.zeros((1, 2), jnp.int32),
        T_eef_held=jnp.asarray(np.stack([np.eye(4), held_src])[None], f32),
        carried=jnp.array([False, True]),
    )
    T_ref_new = _pose([0.0, 0.3, 0.8], math.pi / 2)
    held_new = _pose([0.04, 0.0, 0.0], math.radians(10))
    rng = jax.random.PRNGKey(0)
    _, seg = src_lib.transformed_segment(rng, sources, 1, jnp.asarray(T_ref_new, f32),
                                         T_eef_held=jnp.asarray(held_new, f32))  # fmt: skip
    _, plain = src_lib.transformed_segment(rng, sources, 1, jnp.asarray(T_ref_new, f32))
    want = np.asarray(plain) @ held_src  # the source's held object, carried with the reference
    np.testing.assert_allclose(np.asarray(seg) @ held_new, want, atol=1e-5)
    # The hand moves to make up for the other grasp: 1 cm less reach, turned by -10 degrees.
    assert not np.allclose(np.asarray(seg), np.asarray(plain), atol=1e-3)
    # A stage that is not carried ignores the held pose.
    _, s0 = src_lib.transformed_segment(rng, sources, 0, jnp.eye(4, dtype=f32),
                                        T_eef_held=jnp.asarray(held_new, f32))  # fmt: skip
    np.testing.assert_allclose(np.asarray(s0), T_eef, atol=1e-6)


def test_stage_bounds_use_the_first_rise_plus_offset():
    sig = np.zeros(30)
    sig[8:12] = 1
    sig[20:] = 1  # a later rise is ignored
    rng = np.random.default_rng(0)
    bounds = src_lib.stage_bounds([sig, None], [(3, 3), (0, 0)], 30, rng)
    assert bounds == [(0, 11), (11, 30)]
    ends = {src_lib.stage_bounds([sig, None], [(5, 10), (0, 0)], 30, rng)[0][1] for _ in range(200)}
    assert ends == set(range(13, 19))
    with pytest.raises(ValueError, match="never rises"):
        src_lib.stage_bounds([np.zeros(30), None], [(0, 0), (0, 0)], 30, rng)


@pytest.mark.fast_compile
def test_target_poses_invert_target_pose_to_action():
    cfg = ctl.ControllerConfig()
    rng = np.random.default_rng(1)
    eef = np.stack([_pose(rng.normal(size=3) * 0.1, rng.uniform(-3, 3)) for _ in range(8)])
    actions = np.concatenate([rng.uniform(-0.9, 0.9, (8, 6)), np.ones((8, 1))], axis=1)
    targets = src_lib.target_poses(eef, actions, cfg.max_delta_pos, cfg.max_delta_rot)
    back = jax.vmap(
        lambda T, t: ctl.target_pose_to_action(cfg, T[:3, 3], T[:3, :3], t[:3, 3], t[:3, :3])
    )(jnp.asarray(eef, jnp.float32), jnp.asarray(targets, jnp.float32))
    np.testing.assert_allclose(np.asarray(back), actions[:, :6], atol=2e-5)


@pytest.mark.fast_compile
def test_nearest_selection_picks_among_the_k_nearest():
    poses = jnp.stack([jnp.asarray(_pose([0.1 * i, 0, 0.8], 0.0), jnp.float32) for i in range(6)])
    now = jnp.asarray(_pose([0.21, 0, 0.8], 0.0), jnp.float32)
    picks = jax.vmap(lambda k: src_lib.select_source(k, poses, now, "nearest", 3))(
        jax.random.split(jax.random.PRNGKey(0), 200)
    )
    assert set(np.asarray(picks).tolist()) == {1, 2, 3}
    # Rotation counts as well: the same position turned by pi is 3.14 away.
    turned = poses.at[2].set(jnp.asarray(_pose([0.2, 0, 0.8], math.pi), jnp.float32))
    assert float(src_lib.pose_distance(turned[2], now)) == pytest.approx(math.pi + 0.01, abs=1e-4)
    with pytest.raises(ValueError, match="unknown source selection"):
        src_lib.select_source(jax.random.PRNGKey(0), poses, now, "best", 3)


def test_interpolation_ends_on_both_poses():
    a = jnp.asarray(_pose([0.0, 0.0, 1.0], 0.0), jnp.float32)
    b = jnp.asarray(_pose([0.1, 0.2, 0.9], 1.0), jnp.float32)
    np.testing.assert_allclose(np.asarray(mimicgen.interpolate_pose(a, b, 0.0)), a, atol=1e-6)
    np.testing.assert_allclose(np.asarray(mimicgen.interpolate_pose(a, b, 1.0)), b, atol=1e-6)
    mid = np.asarray(mimicgen.interpolate_pose(a, b, 0.5))
    np.testing.assert_allclose(mid[:3, 3], [0.05, 0.1, 0.95], atol=1e-6)
    assert float(geometry.rotation_angle(jnp.asarray(mid[:3, :3]), a[:3, :3])) == pytest.approx(0.5)


@pytest.fixture(scope="module")
def threading_source(threading_d0_source):
    """The run's scripted Threading D0 source demos (conftest.py), the task and environment
    they were collected in, and the episode key of the first demo."""
    path = threading_d0_source
    env_args = hdf5.validate(path)
    task = tasks.make("threading", "D0")
    task.env_config = dataclasses.replace(task.env_config, cameras=(), terminate_on_success=False)
    env = task.make_env()
    keys = jnp.asarray(env_args["collection"]["episode_keys"][:1], jnp.uint32)
    return task, env, keys, path


@pytest.mark.slow
def test_identity_replay_reproduces_the_source_success(threading_source):
    """The source demo replayed in its own scene (same reset) without noise succeeds again."""
    task, env, keys, path = threading_source
    demos = hdf5.read_demos(path)[0][:1]  # the first demo alone: selection has one choice
    ccfg = env.config.controller
    sources = src_lib.build_sources(
        demos, task.stages(), ccfg.max_delta_pos, ccfg.max_delta_rot, np.random.default_rng(0)
    )
    ref = tuple(task.model.body(s.reference_object).id for s in task.stages())
    cfg = mimicgen.MimicGenConfig(n_interp=0, action_noise=0.0)
    replay = mimicgen.MimicGenReplay(env, ref, sources, cfg)
    episode = collect.make_episode_fn(task, env, policy=(replay.init, replay.step))
    records, success, unstable = jax.device_get(episode(keys))
    # Stable for as long as the source lasts, and successful. (Holding the threaded needle
    # still after the source's last action can blow up, on some CPUs within 30 steps: the
    # held-needle instability that docs/benchmarks.md describes, not the replay's.)
    n = len(demos[0]["actions"])
    assert success[0, :n].any() and not unstable[0, :n].any()
    # It follows the source closely until the source ended.
    err = np.linalg.norm(
        records["datagen_info"]["eef_pose"][0, :n, :3, 3]
        - demos[0]["datagen_info"]["eef_pose"][:, :3, 3],
        axis=-1,
    )
    assert err.max() < 0.01, f"replay drifted {err.max():.4f} m from the source"


@pytest.mark.slow
def test_generation_cli_writes_a_valid_file_and_resumes(threading_source, tmp_path):
    _, _, _, path = threading_source
    out = tmp_path / "gen.hdf5"
    argv = [
        "--task",
        "threading",
        "--source",
        str(path),
        "--variant",
        "D0",
        "--num",
        "1",
        "--batch",
        "2",
        "--max-attempts",
        "8",
        "--seed",
        "0",
        "--mode",
        "mimicgen",
        "--out",
        str(out),
    ]
    assert datagen_cli.main(argv) == 0
    env_args = hdf5.validate(out)
    assert env_args["generation"]["kept"] >= 1 and env_args["generation"]["attempts"] >= 2
    with h5py.File(out) as f:
        assert len([k for k in f["data"] if k.startswith("demo_")]) == 1
    assert out.with_suffix(".stats.json").exists()
    # An existing output is never overwritten without --overwrite; bad input exits 2.
    assert datagen_cli.main(argv) == 2
    bad = argv.copy()
    bad[bad.index("threading")] = "coffee"
    assert datagen_cli.main([*bad[:-1], str(tmp_path / "other.hdf5")]) == 2


def test_generation_refuses_to_resume_batches_made_otherwise(threading_source, tmp_path, capsys):
    """Kept batches in OUT.parts/ made with another seed, or with no settings recorded, are not
    merged into a resumed run: one error line, exit 2, the parts left as they were."""
    _, _, _, path = threading_source
    out = tmp_path / "gen.hdf5"
    parts = tmp_path / "gen.hdf5.parts"
    parts.mkdir()
    (parts / "batch_00000.hdf5").write_bytes(b"a kept batch")
    argv = ["--task", "threading", "--source", str(path), "--variant", "D0", "--mode",
            "mimicgen", "--seed", "1", "--out", str(out)]  # fmt: skip
    assert datagen_cli.main(argv) == 2
    assert "no settings.json" in capsys.readouterr().err
    settings = datagen_run.settings("threading", "D0", "mimicgen", None, 0, path)
    (parts / "settings.json").write_text(json.dumps(settings))
    assert datagen_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "(seed differ" in err, err
    assert (parts / "batch_00000.hdf5").read_bytes() == b"a kept batch" and not out.exists()


def test_generation_rejects_a_missing_source(tmp_path, capsys):
    argv = [
        "--task",
        "threading",
        "--source",
        str(tmp_path / "nope.hdf5"),
        "--out",
        str(tmp_path / "g.hdf5"),
    ]
    assert datagen_cli.main(argv) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "g.hdf5").exists()


def test_generation_help_names_the_command_and_only_real_flags(capsys):
    with pytest.raises(SystemExit) as exit_:
        datagen_cli.main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: python -m rgen_jax.datagen")
    flags = set(re.findall(r"--[a-z][a-z-]+", text))
    assert "--no-resume" in flags and "--resume" not in flags


def test_generation_never_writes_over_its_source(tmp_path, capsys):
    """--out naming the source file is refused, --overwrite or not, and the source is kept; a
    directory given as the source is named as such; so is a negative action noise."""
    src = tmp_path / "src.hdf5"
    src.write_bytes(b"the source demos")
    base = ["--task", "threading", "--source", str(src)]
    for extra in ([], ["--overwrite"]):
        out = tmp_path / "." / "src.hdf5"  # the same file, spelt differently
        assert datagen_cli.main([*base, "--out", str(out), *extra]) == 2
        assert "is the --source file" in capsys.readouterr().err
        assert src.read_bytes() == b"the source demos"
    argv = ["--task", "threading", "--source", str(tmp_path), "--out", str(tmp_path / "g.hdf5")]
    assert datagen_cli.main(argv) == 2
    assert "is a directory" in capsys.readouterr().err
    assert not (tmp_path / "g.hdf5").exists()
    argv = [*base, "--action-noise", "-0.1", "--out", str(tmp_path / "g.hdf5")]
    assert datagen_cli.main(argv) == 2
    assert "--action-noise must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "g.hdf5").exists()


def test_replay_rejects_mismatched_stages(env):
    seg = src_lib.SourceSegments(
        T_world_eef=jnp.zeros((1, 2, 3, 4, 4)),
        gripper=jnp.zeros((1, 2, 3)),
        length=jnp.ones((1, 2), jnp.int32),
        T_world_obj=jnp.zeros((1, 2, 4, 4)),
        start=jnp.zeros((1, 2), jnp.int32),
    )
    with pytest.raises(ValueError, match="reference objects"):
        mimicgen.MimicGenReplay(env, (0,), seg)
