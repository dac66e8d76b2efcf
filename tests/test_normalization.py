"""Pitfalls 1 and 2 of DESIGN.md: observation statistics and the reward scale of critic targets."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize

from acpstudy.config import PPOConfig
from acpstudy.envs import make_vec_env
from acpstudy.normalization import (
    FrozenRunningMeanStd,
    Normalizer,
    observation_statistics,
    renormalisation,
    return_statistics,
    set_observation_statistics,
    wrap_vec_normalize,
)


def _run_vec_normalize(env_id: str, gamma: float, steps: int, seed: int = 0):
    """Step a real VecNormalize with random actions; return it and the raw rewards, ends, t."""
    vn = VecNormalize(make_vec_env(env_id, n_envs=1, seed=seed), gamma=gamma)
    vn.reset()
    rng = np.random.default_rng(seed)
    rewards, ends, timesteps, t = [], [], [], 0
    for _ in range(steps):
        action = rng.uniform(-1, 1, size=(1, *vn.action_space.shape))
        _, _, done, _ = vn.step(action)
        rewards.append(float(vn.get_original_reward()[0]))
        ends.append(bool(done[0]))
        timesteps.append(t)
        t = 0 if done[0] else t + 1
    return vn, np.array(rewards), np.array(ends), np.array(timesteps)


@pytest.mark.parametrize(("env_id", "gamma", "time_limit"), [("Reacher-v5", 0.9, 50), ("Hopper-v5", 0.999, 1000)])
def test_return_statistics_equal_vec_normalize(env_id: str, gamma: float, time_limit: int) -> None:
    # Reacher is only ever truncated (every 50 steps), Hopper terminates: both resets must match.
    vn, rewards, ends, t = _run_vec_normalize(env_id, gamma, 700)
    rms = return_statistics(rewards, ends, t, gamma=gamma, time_limit=time_limit)
    assert rms.mean == pytest.approx(vn.ret_rms.mean, rel=1e-9)
    assert rms.var == pytest.approx(vn.ret_rms.var, rel=1e-9)
    assert rms.count == pytest.approx(vn.ret_rms.count)


def test_return_statistics_ignore_steps_past_the_time_limit() -> None:
    # An episode rolled out to T_ext = 6 with T = 4: fine-tuning would have truncated it at t = 3.
    rewards = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0, 1.0])
    ends = np.array([0, 0, 0, 0, 0, 1, 0, 1], dtype=bool)
    t = np.array([0, 1, 2, 3, 4, 5, 0, 1])
    extended = return_statistics(rewards, ends, t, gamma=0.5, time_limit=4)
    cut = return_statistics(
        rewards[[0, 1, 2, 3, 6, 7]],
        np.array([0, 0, 0, 1, 0, 1], dtype=bool),
        np.array([0, 1, 2, 3, 0, 1]),
        gamma=0.5,
        time_limit=4,
    )
    assert extended.mean == pytest.approx(cut.mean) and extended.var == pytest.approx(cut.var)


def test_a_std_floor_lifts_only_the_dimensions_below_it() -> None:
    rng = np.random.default_rng(0)
    obs = np.column_stack([rng.normal(0, 2.0, 500), rng.normal(1.0, 3e-4, 500), np.zeros(500)])
    plain, floored = observation_statistics(obs), observation_statistics(obs, min_std=0.1)
    assert floored.var[0] == plain.var[0]  # above the floor: untouched, bit for bit
    np.testing.assert_allclose(np.sqrt(floored.var[1:]), 0.1)
    np.testing.assert_array_equal(floored.mean, plain.mean)
    # a state 0.01 off the demonstrations in the narrow dimension: past VecNormalize's clip at ±10, or 0.1
    off = np.array([0.0, 1.01, 0.0])
    z = lambda rms: (off - rms.mean) / np.sqrt(rms.var + 1e-8)  # noqa: E731 - VecNormalize's formula
    assert abs(z(plain)[1]) > 10 and abs(z(floored)[1]) == pytest.approx(0.1, rel=0.05)


def test_frozen_statistics_ignore_updates() -> None:
    rms = observation_statistics(np.arange(12.0).reshape(6, 2))
    frozen = FrozenRunningMeanStd.of(rms)
    frozen.update(np.full((100, 2), 1e6))
    np.testing.assert_array_equal(frozen.mean, rms.mean)
    np.testing.assert_array_equal(frozen.var, rms.var)


def test_normalizer_equals_vec_normalize() -> None:
    vn = VecNormalize(make_vec_env("Hopper-v5", n_envs=1, seed=0))
    rms = observation_statistics(np.random.default_rng(0).normal(3.0, 0.01, size=(50, 11)))
    ret = RunningMeanStd(shape=())
    ret.update(np.array([1.0, 5.0, 20.0]))
    vn.obs_rms, vn.ret_rms = rms, ret
    norm = Normalizer(obs_rms=rms, ret_rms=ret)
    obs = np.random.default_rng(1).normal(3.0, 1.0, size=(4, 11))
    np.testing.assert_allclose(norm.observations(obs), vn.normalize_obs(obs), rtol=1e-6)
    r = np.array([0.5, 100.0, -300.0])
    np.testing.assert_allclose(
        np.clip(r * norm.reward_scale, -norm.reward_clip, norm.reward_clip), vn.normalize_reward(r)
    )


def test_fine_tuning_env_keeps_obs_statistics_but_learns_the_return_scale() -> None:
    ppo = PPOConfig(gamma=0.999, normalize_obs=True, normalize_reward=True)
    obs_rms = observation_statistics(np.random.default_rng(0).normal(size=(100, 4)))
    ret_rms = RunningMeanStd(shape=())
    ret_rms.update(np.array([3.0, 4.0]))
    venv = wrap_vec_normalize(
        make_vec_env("InvertedPendulum-v5", n_envs=1, seed=0), ppo, obs_rms=obs_rms, ret_rms=ret_rms, freeze_obs=True
    )
    assert isinstance(venv, VecNormalize) and venv.gamma == 0.999  # the zoo passes PPO's gamma (SB3: 0.99)
    np.testing.assert_array_equal(venv.ret_rms.mean, ret_rms.mean)
    venv.reset()
    for _ in range(50):
        venv.step(np.zeros((1, 1)))
    np.testing.assert_array_equal(venv.obs_rms.mean, obs_rms.mean)
    np.testing.assert_array_equal(venv.obs_rms.var, obs_rms.var)
    assert venv.ret_rms.count > ret_rms.count  # the return statistic keeps updating


@pytest.mark.parametrize("weight", [None, 100_000])
def test_updating_statistics_weigh_the_given_steps(weight: int | None) -> None:
    """Statistics that follow fine-tuning move towards its states by n / (weight + n): with their
    own count (100 demonstration steps here) 51 steps move them a third of the way; weighed as
    100,000 steps they barely move, so a cloned actor keeps the inputs it was trained on."""
    ppo = PPOConfig(normalize_obs=True, normalize_reward=False)
    demo = observation_statistics(np.random.default_rng(0).normal(5.0, 1.0, size=(100, 4)))
    venv = wrap_vec_normalize(make_vec_env("InvertedPendulum-v5", n_envs=1, seed=0), ppo)
    before = (demo.mean.copy(), demo.count)
    set_observation_statistics(venv, demo, weight=weight)
    assert isinstance(venv, VecNormalize)
    venv.reset()
    seen = [venv.get_original_obs()]
    for _ in range(50):
        venv.step(np.zeros((1, 1)))
        seen.append(venv.get_original_obs())
    k = float(weight or demo.count)
    expected = (k * demo.mean + np.concatenate(seen).sum(axis=0)) / (k + len(seen))
    np.testing.assert_allclose(venv.obs_rms.mean, expected, rtol=1e-9)
    share = np.abs(venv.obs_rms.mean - demo.mean).max() / 5.0
    assert (0.25 < share < 0.4) if weight is None else share < 0.001
    assert (demo.mean == before[0]).all() and demo.count == before[1]  # the pipeline's own are not touched


def test_renormalisation_turns_one_normalisation_into_another() -> None:
    rng = np.random.default_rng(0)
    current, fixed = RunningMeanStd(shape=(5,)), RunningMeanStd(shape=(5,))
    current.update(rng.normal(3.0, 2.0, size=(500, 5)))
    fixed.update(rng.normal(-1.0, 0.5, size=(500, 5)))
    obs = rng.normal(0.5, 1.0, size=(50, 5))  # within ten stds of both: nothing clipped
    scale, shift = renormalisation(current, fixed)
    renormalised = Normalizer(obs_rms=current).observations(obs) * scale + shift
    np.testing.assert_allclose(renormalised, Normalizer(obs_rms=fixed).observations(obs), rtol=1e-5, atol=1e-5)
    same_scale, same_shift = renormalisation(fixed, fixed)
    assert np.array_equal(same_scale, np.ones(5)) and np.array_equal(same_shift, np.zeros(5))
