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
from acpstudy.pretraining import (
    behavioural_cloning,
    critic_targets,
    pretrain_critic,
    rollout_policy,
    validation_split,
)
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
    rollouts = rollout_policy(policy, ip_task, norm, 50, max_episode_steps=1200, seed=0, whole_episodes=True)
    assert len(rollouts) >= 50
    assert rollouts.terminated[-1] or rollouts.truncated[-1]
    # truncation happens only at the (extended) limit, never where the step budget ran out
    ends = np.flatnonzero(rollouts.truncated)
    assert np.all(rollouts.timesteps[ends] == 1199)
    assert rollouts.timesteps.max() <= 1199
    # ... and with a limit the BC policy outlasts, episodes are truncated, every one at the limit
    # (above, where every episode may terminate first, the check could pass with none truncated)
    short = rollout_policy(policy, ip_task, norm, 50, max_episode_steps=20, seed=0, whole_episodes=True)
    cut = np.flatnonzero(short.truncated)
    assert cut.size > 0 and np.all(short.timesteps[cut] == 19) and short.timesteps.max() <= 19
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
    data_ = critic_targets(data, gamma=0.999, time_limit=1000, normalizer=Normalizer(obs_rms=None), min_tail=500)
    obs, targets = data_.observations, data_.returns
    assert len(targets) == len(obs) == 1000 and data_.after_time_limit == 500 and data_.short_tail == 0
    # the step at t = 999 still sees 500 rewards beyond T: its return is that of a 501-step tail
    assert targets[999] == pytest.approx((1 - 0.999**501) / (1 - 0.999))
    assert targets[0] == pytest.approx((1 - 0.999**1500) / (1 - 0.999))


def test_critic_fits_the_rollout_returns(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy = _fresh_policy(ip_task)
    obs_rms = observation_statistics(ip_demos.observations)
    behavioural_cloning(policy, ip_demos, Normalizer(obs_rms=obs_rms), BCConfig(epochs=30), seed=0)
    rollouts = rollout_policy(
        policy, ip_task, Normalizer(obs_rms=obs_rms), 2000, max_episode_steps=1300, seed=1, whole_episodes=True
    )
    ret_rms = return_statistics(
        rollouts.rewards, rollouts.episode_ends, rollouts.timesteps, gamma=ip_task.gamma, time_limit=ip_task.time_limit
    )
    norm = Normalizer(obs_rms=obs_rms, ret_rms=ret_rms)
    data = critic_targets(rollouts, gamma=ip_task.gamma, time_limit=ip_task.time_limit, normalizer=norm)
    report = pretrain_critic(policy, data, norm, CriticConfig(epochs=100, validation_fraction=0.0), seed=0)
    with th.no_grad():
        pred = policy.predict_values(th.as_tensor(norm.observations(data.observations))).numpy().ravel()
    r2 = 1 - np.mean((pred - data.returns) ** 2) / np.var(data.returns)
    assert report.final_loss < 0.2 * report.initial_loss
    # 0.73 with the in-window expert (its BC policy falls at varied times, so a state's return is
    # less predictable than with the old, overshooting expert's: 0.8+); an untrained critic scores <= 0
    assert r2 > 0.6, f"critic explains only {r2:.2f} of the return variance"
    ev = 1 - np.var(data.returns - pred) / np.var(data.returns)  # SB3's explained variance (no bias term)
    assert report.explained_variance == pytest.approx(ev, abs=1e-4) and report.validation_split == "none"


def _episodes(lengths: list[int], *, cut_last: bool, terminate: bool = True):
    """Episodes of reward 1 per step; each terminates (or is truncated at its length), the last one
    cut by the rollout budget when ``cut_last``."""
    from acpstudy.data import TrajectoryRecorder

    rec = TrajectoryRecorder()
    for k, n in enumerate(lengths):
        last = k == len(lengths) - 1
        for t in range(n):
            end = t == n - 1
            rec.add(np.full(4, k, np.float32), np.zeros(1), 1.0, end and terminate and not (last and cut_last),
                    end and not terminate)
    return rec.build(env_id="test", source="test")


def test_fixed_step_rollouts_stop_at_n_rol_and_cut_the_episode(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy = _fresh_policy(ip_task)
    norm = Normalizer(obs_rms=observation_statistics(ip_demos.observations))
    behavioural_cloning(policy, ip_demos, norm, BCConfig(epochs=30), seed=0)
    rollouts = rollout_policy(policy, ip_task, norm, 57, max_episode_steps=1200, seed=0)
    assert len(rollouts) == 57
    assert rollouts.truncated[-1] or rollouts.terminated[-1]


def test_targets_of_a_cut_episode_need_a_tail_of_t_ext_minus_t_steps() -> None:
    # two terminated episodes of 30 and 20 steps, then one cut by the budget after 40 steps
    data = _episodes([30, 20, 40], cut_last=True)
    targets = critic_targets(data, gamma=0.9, time_limit=1000, normalizer=Normalizer(obs_rms=None), min_tail=25)
    # terminated episodes: every state's return is exact; the cut one: only the first 40 - 25 + 1
    # states are followed by at least 25 recorded steps
    assert len(targets) == 30 + 20 + 16 and targets.short_tail == 40 - 16
    assert targets.summary() == {"kept": 66, "episodes": 3, "after_time_limit": 0, "short_tail": 24}
    kept_cut = targets.returns[targets.episodes == 2]
    # the shortest kept tail is 25 steps: its return misses at most gamma^25 / (1 - gamma) of 1/(1 - gamma)
    assert kept_cut.min() == pytest.approx((1 - 0.9**25) / (1 - 0.9))
    # without the bound (no extended step limit) every state before T is a target
    everything = critic_targets(data, gamma=0.9, time_limit=1000, normalizer=Normalizer(obs_rms=None))
    assert len(everything) == 90


def test_validation_holds_out_whole_episodes() -> None:
    episodes = np.repeat(np.arange(10), 10)
    train, val, kind = validation_split(episodes, 0.2, seed=0)
    assert kind == "episodes" and len(val) == 20 and len(train) == 80
    assert not set(episodes[train]) & set(episodes[val])
    train, val, kind = validation_split(np.zeros(50, int), 0.2, seed=0)  # one episode: its last fifth
    assert kind == "block" and list(val) == list(range(40, 50))
    _, val, kind = validation_split(episodes, 0.0, seed=0)
    assert kind == "none" and len(val) == 0


def test_critic_early_stopping_keeps_the_best_validation_epoch(ip_task: TaskSpec, ip_demos: Trajectories) -> None:
    policy = _fresh_policy(ip_task)
    obs_rms = observation_statistics(ip_demos.observations)
    norm = Normalizer(obs_rms=obs_rms)
    behavioural_cloning(policy, ip_demos, norm, BCConfig(epochs=30), seed=0)
    rollouts = rollout_policy(policy, ip_task, norm, 1500, max_episode_steps=1300, seed=1)
    data = critic_targets(rollouts, gamma=ip_task.gamma, time_limit=ip_task.time_limit, normalizer=norm)
    report = pretrain_critic(policy, data, norm, CriticConfig(epochs=300, patience=5, validation_fraction=0.3),
                             seed=0)
    assert report.validation_samples > 0 and report.validation_split in ("episodes", "block")
    assert report.samples + report.validation_samples == len(data)
    assert report.epochs < 300 and report.epochs - report.best_epoch == 5  # stopped by patience
    # the kept critic is the best epoch's: its held-out loss is the reported minimum
    obs = th.as_tensor(norm.observations(data.observations))
    with th.no_grad():
        pred = policy.predict_values(obs).numpy().ravel()
    _, val_np, _ = validation_split(data.episodes, 0.3, seed=0)
    assert np.mean((pred[val_np] - data.returns[val_np]) ** 2) == pytest.approx(report.validation_loss, rel=1e-4)
    assert report.validation_loss <= report.validation_initial_loss
    assert report.validation_explained_variance is not None
