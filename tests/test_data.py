from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from acpstudy.data import Trajectories, TrajectoryRecorder, discounted_returns, extended_step_limit, load_trajectories
from acpstudy.errors import ConfigError, DataError

# -- the extended step limit -------------------------------------------------------------------


@pytest.mark.parametrize(("tau", "expected"), [(1.0, 7905), (0.1, 10206), (0.01, 12508)])
def test_extended_step_limit_inverted_pendulum(tau: float, expected: int) -> None:
    # DESIGN.md: 7,905 / 10,206 / 12,508 steps for tau = 1 / 0.1 / 0.01 (gamma 0.999, r_max 1).
    assert extended_step_limit(1000, 0.999, tau, 1.0) == expected


def test_extended_step_limit_inverted_double_pendulum() -> None:
    # DESIGN.md: 1,308 - 1,536 steps on InvertedDoublePendulum (gamma 0.98, r_max 10).
    assert extended_step_limit(1000, 0.98, 1.0, 10.0) == 1308
    assert extended_step_limit(1000, 0.98, 0.01, 10.0) == 1536


def test_extended_step_limit_bounds_the_truncation_error() -> None:
    gamma, r_max, T = 0.99, 2.0, 200
    for tau in (5.0, 0.5, 1e-3):
        t_ext = extended_step_limit(T, gamma, tau, r_max)
        # worst case: reward r_max forever; the tail beyond T_ext, seen from t = T, is at most tau
        tail = r_max * gamma ** (t_ext - T) / (1 - gamma)
        assert tail <= tau
        # and T_ext is the smallest such limit
        assert r_max * gamma ** (t_ext - 1 - T) / (1 - gamma) > tau


def test_tau_at_its_bound_gives_the_plain_time_limit() -> None:
    assert extended_step_limit(1000, 0.999, 1.0 / (1 - 0.999), 1.0) == 1000


@pytest.mark.parametrize("tau", [1000.5, 1e9, 0.0, -1.0, math.inf, math.nan])
def test_tau_outside_its_range_is_rejected(tau: float) -> None:
    with pytest.raises(ConfigError, match="tau must lie in"):
        extended_step_limit(1000, 0.999, tau, 1.0)


@pytest.mark.parametrize("gamma", [0.0, 1.0, 1.5])
def test_extended_step_limit_needs_gamma_below_one(gamma: float) -> None:
    with pytest.raises(ConfigError, match="gamma"):
        extended_step_limit(1000, gamma, 1.0, 1.0)


# -- discounted returns ------------------------------------------------------------------------


def test_discounted_returns_restart_at_terminations_and_truncations() -> None:
    rewards = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 3.0])
    terminated = np.array([0, 0, 1, 0, 0, 0], dtype=bool)
    truncated = np.array([0, 0, 0, 0, 1, 1], dtype=bool)
    g = discounted_returns(rewards, terminated | truncated, 0.5)
    np.testing.assert_allclose(g, [1.75, 1.5, 1.0, 3.0, 2.0, 3.0])


def test_dataset_returns_scale_and_clip_rewards() -> None:
    data = _dataset([1.0, 100.0, 1.0], terminated=[0, 0, 1])
    np.testing.assert_allclose(data.discounted_returns(1.0, reward_scale=0.5, reward_clip=10.0), [11.0, 10.5, 0.5])


def test_episode_returns_and_lengths() -> None:
    data = _dataset([1.0, 2.0, 3.0, 4.0], terminated=[0, 1, 0, 0], truncated=[0, 0, 0, 1])
    np.testing.assert_allclose(data.episode_returns, [3.0, 7.0])
    np.testing.assert_array_equal(data.episode_lengths, [2, 2])
    assert data.n_episodes == 2


# -- the dataset type --------------------------------------------------------------------------


def _dataset(rewards: list[float], *, terminated: list[int], truncated: list[int] | None = None) -> Trajectories:
    rec = TrajectoryRecorder()
    truncated = truncated or [0] * len(rewards)
    for i, r in enumerate(rewards):
        rec.add(np.full(3, i, np.float32), np.full(2, -i, np.float32), r, bool(terminated[i]), bool(truncated[i]))
    return rec.build(env_id="Test-v0", source="unit test")


def test_recorder_cuts_the_last_episode_as_truncated() -> None:
    rec = TrajectoryRecorder()
    for i in range(5):
        rec.add(np.zeros(3), np.zeros(2), 1.0, i == 1, False)
    data = rec.build(env_id="Test-v0", source="unit test")
    np.testing.assert_array_equal(data.timesteps, [0, 1, 0, 1, 2])
    assert data.truncated[-1] and not data.terminated[-1]


def test_inconsistent_arrays_are_rejected() -> None:
    good = _dataset([1.0, 1.0], terminated=[0, 1])
    fields = dict(
        observations=good.observations,
        actions=good.actions,
        rewards=good.rewards,
        terminated=good.terminated,
        truncated=good.truncated,
        timesteps=good.timesteps,
        env_id="Test-v0",
        source="x",
    )
    with pytest.raises(DataError, match="steps"):
        Trajectories(**{**fields, "actions": good.actions[:1]})
    with pytest.raises(DataError, match="last step must end an episode"):
        Trajectories(**{**fields, "terminated": np.array([False, False])})
    with pytest.raises(DataError, match="timesteps"):
        Trajectories(**{**fields, "timesteps": np.array([0, 0])})
    with pytest.raises(DataError, match="finite"):
        Trajectories(**{**fields, "rewards": np.array([1.0, np.nan])})


def test_head_marks_a_cut_episode_truncated() -> None:
    data = _dataset([1.0] * 6, terminated=[0, 0, 1, 0, 0, 1])
    head = data.head(4)
    assert len(head) == 4 and head.truncated[-1] and not head.terminated[-1]
    assert data.head(3).terminated[-1] and not data.head(3).truncated[-1]
    with pytest.raises(DataError):
        data.head(7)


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    data = _dataset([1.0, 2.0, 3.0], terminated=[0, 1, 0], truncated=[0, 0, 1])
    path = data.save(tmp_path / "demos.npz")
    back = load_trajectories(path)
    for name in ("observations", "actions", "rewards", "terminated", "truncated", "timesteps"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.env_id == "Test-v0"


def test_save_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = _dataset([1.0], terminated=[1])
    target = tmp_path / "demos.npz"
    data.save(target)
    before = target.read_bytes()

    def broken(*args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError):
        _dataset([5.0, 6.0], terminated=[0, 1]).save(target)
    assert target.read_bytes() == before  # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["demos.npz"]  # no temporary left behind


def test_loading_bad_files_raises_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        load_trajectories(tmp_path / "missing.npz")
    np.savez(tmp_path / "partial.npz", observations=np.zeros((3, 2)))
    with pytest.raises(DataError, match="lacks arrays: actions"):
        load_trajectories(tmp_path / "partial.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(DataError, match="cannot read"):
        load_trajectories(tmp_path / "junk.npz")
