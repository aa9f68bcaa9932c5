"""End-to-end distillation's data handling: which trajectories are kept, and the BC samples."""

import numpy as np
import pytest

from rgen_jax.policy import e2e


def _traj(success, unstable):
    """A hand-made (T, B) trajectory whose step t of episode b carries the value 100 b + t."""
    T, B = success.shape
    value = 100 * np.arange(B)[None, :] + np.arange(T)[:, None]
    return {
        "obs": {"robot0_eef_pos": np.repeat(value[..., None], 3, -1).astype(np.float32)},
        "actions": np.repeat(value[..., None], 7, -1).astype(np.float32),
        "states": value[..., None].astype(np.float32),
        "datagen_info": {"eef_pose": np.zeros((T, B, 4, 4))},
        "skill_info": {"phase": np.zeros((T, B), np.int32), "stage": value.astype(np.int32)},
        "success": success,
        "unstable": unstable,
    }


def test_successful_episodes_are_kept_up_to_their_first_success():
    success = np.zeros((6, 4), bool)
    unstable = np.zeros((6, 4), bool)
    success[2, 0] = success[4:, 0] = True  # first success at step 2
    success[5, 1] = True  # succeeds at the last step
    success[3, 2], unstable[1, 2] = True, True  # blew up before it succeeded: dropped
    # Episode 3 never succeeds: dropped.
    demos = e2e.trajectory_demos(_traj(success, unstable))
    assert [len(d["actions"]) for d in demos] == [3, 6]
    np.testing.assert_array_equal(demos[0]["actions"][:, 0], [0, 1, 2])
    np.testing.assert_array_equal(demos[1]["skill_info"]["stage"], 100 + np.arange(6))
    assert set(demos[0]) == set(e2e.DEMO_KEYS)
    assert len(e2e.trajectory_demos(_traj(success, unstable), limit=1)) == 1


def test_skill_samples_hold_every_step_with_its_demo():
    success = np.zeros((5, 2), bool)
    success[1, 0] = success[4, 1] = True
    demos = e2e.trajectory_demos(_traj(success, np.zeros((5, 2), bool)))
    s = e2e.skill_samples(demos, ("robot0_eef_pos",))
    np.testing.assert_array_equal(s["demo"], [0, 0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(s["action"][:, 0], [0, 1, 100, 101, 102, 103, 104])
    assert s["obs"]["robot0_eef_pos"].shape == (7, 3) and s["action"].dtype == np.float32
    with pytest.raises(ValueError, match="no trajectories"):
        e2e.skill_samples([], ("robot0_eef_pos",))
