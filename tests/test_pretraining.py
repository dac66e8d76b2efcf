from __future__ import annotations

import numpy as np
import pytest
import torch as th

from acpstudy.config import BCConfig, CriticConfig
from acpstudy.data import Trajectories
from acpstudy.envs import make_vec_env
from acpstudy.errors import DataError
from acpstudy.normalization import Normalizer, observation_statistics, return_statistics, wrap_vec_normalize
from acpstudy.policies import build_policy, policy_spec
from acpstudy.pretraining import behavioural_cloning, critic_targets, pretrain_critic, rollout_policy
from acpstudy.tasks import TaskSpec


def _fresh_policy(task: TaskSpec, *, residual: bool = True, seed: int = 0):
    venv = wrap_vec_normalize(make_vec_env(task.env_id, n_envs=1, seed=0), task.ppo)
    cls, kwargs = policy_spec(task.ppo, pretrained=True, residual=residual, log_std=-2.0)
    return build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=seed)


def _action_mse(policy, demos: Trajectories, normalizer: Normalizer) -> float:
    with th.no_grad():
        mean = policy.get_distribution(th.as_tensor(normalizer.observations(demos.observations))).distribution.mean
    return float(((mean.numpy() - demos.actions) ** 2).sum(axis=1).mean())


@pytest.mark.parametrize("residual", [True, False])
def test_bc_lowers_the_action_mse(ip_task: TaskSpec, ip_demos: Trajectories, residual: bool) -> None:
    policy = _fresh_policy(ip_task, residual=residual)
    norm = Normalizer(obs_rms=observation_statistics(ip_demos.observations))
    before = _action_mse(policy, ip_demos, norm)
    report = behavioural_cloning(policy, ip_demos, norm, BCConfig(epochs=30), seed=0)
    after = _action_mse(policy, ip_demos, norm)
    assert report.initial_loss == pytest.approx(before, rel=1e-4)
    assert report.final_loss == pytest.approx(after, rel=1e-4)
    assert after < 0.1 * before
    # the Gaussian std stays at e^-2, the paper's value
    np.testing.assert_allclose(policy.log_std.detach().numpy(), -2.0)


def test_bc_rejects_demonstrations_of_another_shape(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    wrong = Trajectories(
        observations=np.zeros((len(ip_demos), 7), np.float32),
        actions=ip_demos.actions,
        rewards=ip_demos.rewards,
        terminated=ip_demos.terminated,
        truncated=ip_demos.truncated,
        timesteps=ip_demos.timesteps,
        env_id="Other-v0",
        source="test",
    )
    with pytest.raises(DataError, match="observations of size 7"):
        behavioural_cloning(_fresh_policy(ip_task), wrong, Normalizer(obs_rms=None), BCConfig(), seed=0)


def test_rollouts_are_whole_episodes_up_to_the_step_limit(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy = _fresh_policy(ip_task)
    norm = Normalizer(obs_rms=observation_statistics(ip_demos.observations))
    behavioural_cloning(policy, ip_demos, norm, BCConfig(epochs=30), seed=0)
    rollouts = rollout_policy(policy, ip_task, norm, 50, max_episode_steps=1200, seed=0)
    assert len(rollouts) >= 50
    assert rollouts.terminated[-1] or rollouts.truncated[-1]
    # truncation happens only at the (extended) limit, never where the step budget ran out
    ends = np.flatnonzero(rollouts.truncated)
    assert np.all(rollouts.timesteps[ends] == 1199)
    assert rollouts.timesteps.max() <= 1199
    # observations are stored raw, not normalised: the first is the environment's own
    from acpstudy.envs import make_env

    first, _ = make_env(ip_task.env_id).reset(seed=0)
    np.testing.assert_allclose(rollouts.observations[0], first, rtol=1e-6)


def test_critic_targets_keep_only_steps_before_the_time_limit(ip_task: TaskSpec) -> None:
    from acpstudy.data import TrajectoryRecorder

    rec = TrajectoryRecorder()
    for t in range(1500):  # one episode rolled out to T_ext = 1500 with T = 1000
        rec.add(np.zeros(4), np.zeros(1), 1.0, False, t == 1499)
    data = rec.build(env_id=ip_task.env_id, source="test")
    obs, targets = critic_targets(data, gamma=0.999, time_limit=1000, normalizer=Normalizer(obs_rms=None))
    assert len(targets) == len(obs) == 1000
    # the step at t = 999 still sees 500 rewards beyond T: its return is that of a 501-step tail
    assert targets[999] == pytest.approx((1 - 0.999**501) / (1 - 0.999))
    assert targets[0] == pytest.approx((1 - 0.999**1500) / (1 - 0.999))


def test_critic_fits_the_rollout_returns(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy = _fresh_policy(ip_task)
    obs_rms = observation_statistics(ip_demos.observations)
    behavioural_cloning(policy, ip_demos, Normalizer(obs_rms=obs_rms), BCConfig(epochs=30), seed=0)
    rollouts = rollout_policy(policy, ip_task, Normalizer(obs_rms=obs_rms), 2000, max_episode_steps=1300, seed=1)
    ret_rms = return_statistics(
        rollouts.rewards, rollouts.episode_ends, rollouts.timesteps, gamma=ip_task.gamma, time_limit=ip_task.time_limit
    )
    norm = Normalizer(obs_rms=obs_rms, ret_rms=ret_rms)
    obs, targets = critic_targets(rollouts, gamma=ip_task.gamma, time_limit=ip_task.time_limit, normalizer=norm)
    report = pretrain_critic(policy, obs, targets, norm, CriticConfig(epochs=100), seed=0)
    with th.no_grad():
        pred = policy.predict_values(th.as_tensor(norm.observations(obs))).numpy().ravel()
    r2 = 1 - np.mean((pred - targets) ** 2) / np.var(targets)
    assert report.final_loss < 0.2 * report.initial_loss
    assert r2 > 0.8, f"critic explains only {r2:.2f} of the return variance"
