"""Actor pretraining (BC) and critic pretraining on rollout returns (paper, Methodology A-C).

* BC: minimise ``||a_t - pi_mu(s_t)||^2`` over ``D_exp`` with the Gaussian std fixed at
  ``e^-2``.
* Critic: roll the BC policy out (stochastically, as PPO will act) for ``n_rol`` steps of whole
  episodes up to the extended step limit ``T_ext``, compute Monte-Carlo returns ``G_t`` with
  PPO's gamma on rewards scaled as ``VecNormalize`` will scale them, keep ``t < T``, and regress
  ``v_phi(s_t)`` onto them.

Both train an SB3 ``ActorCriticPolicy`` in place; PPO then takes that policy over.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from .config import BCConfig, CriticConfig, check_positive_int
from .data import Trajectories, TrajectoryRecorder
from .envs import make_env
from .errors import DataError
from .normalization import Normalizer
from .policies import actor_parameters, critic_parameters
from .tasks import TaskSpec

__all__ = [
    "FitReport",
    "behavioural_cloning",
    "critic_targets",
    "pretrain_critic",
    "rollout_policy",
]


@dataclass(frozen=True)
class FitReport:
    """Loss before and after one supervised fit (MSE in the target's units)."""

    initial_loss: float
    final_loss: float
    gradient_steps: int
    samples: int
    wall_seconds: float


def _fit(
    params: Sequence[nn.Parameter],
    loss_on: Callable[[th.Tensor], th.Tensor],
    n: int,
    *,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    seed: int,
) -> FitReport:
    """Minibatch Adam on ``loss_on(indices)``; the full-data loss is measured before and after."""
    start = time.perf_counter()
    generator = th.Generator().manual_seed(seed)
    optimizer = th.optim.Adam(params, lr=learning_rate)
    everything = th.arange(n)
    with th.no_grad():
        initial = float(loss_on(everything))
    steps = 0
    batch = min(batch_size, n)
    for _ in range(epochs):
        order = th.randperm(n, generator=generator)
        for i in range(0, n - batch + 1, batch):
            loss = loss_on(order[i : i + batch])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            steps += 1
    with th.no_grad():
        final = float(loss_on(everything))
    return FitReport(initial, final, steps, n, time.perf_counter() - start)


def behavioural_cloning(
    policy: ActorCriticPolicy, demonstrations: Trajectories, normalizer: Normalizer, config: BCConfig, *, seed: int
) -> FitReport:
    """Fit the policy's action mean to the expert's actions; ``log_std`` is set to ``config.log_std``.

    Observations are normalised by ``normalizer`` exactly as fine-tuning's ``VecNormalize`` will.
    """
    _check_fits(policy, demonstrations)
    obs = th.as_tensor(normalizer.observations(demonstrations.observations))
    act = th.as_tensor(demonstrations.actions, dtype=th.float32)
    with th.no_grad():
        policy.log_std.fill_(config.log_std)
    policy.set_training_mode(True)

    def loss_on(idx: th.Tensor) -> th.Tensor:
        mean = policy.get_distribution(obs[idx]).distribution.mean  # type: ignore[union-attr]
        return ((mean - act[idx]) ** 2).sum(dim=-1).mean()

    report = _fit(
        actor_parameters(policy),
        loss_on,
        len(demonstrations),
        epochs=config.epochs,
        batch_size=config.batch_size,
        learning_rate=config.learning_rate,
        seed=seed,
    )
    policy.set_training_mode(False)
    return report


def _check_fits(policy: ActorCriticPolicy, data: Trajectories) -> None:
    obs_dim = spaces.flatdim(policy.observation_space)
    act_dim = spaces.flatdim(policy.action_space)
    if data.obs_dim != obs_dim or data.act_dim != act_dim:
        raise DataError(
            f"dataset of {data.env_id or 'unknown task'} has observations of size {data.obs_dim} and "
            f"actions of size {data.act_dim}; the task needs {obs_dim} and {act_dim}"
        )


def rollout_policy(
    policy: ActorCriticPolicy,
    task: TaskSpec,
    normalizer: Normalizer,
    n_steps: int,
    *,
    max_episode_steps: int,
    seed: int,
) -> Trajectories:
    """``D_rol``: whole episodes of the (stochastic) policy until at least ``n_steps`` steps.

    Episodes end at termination or at ``max_episode_steps`` (``T_ext`` with the extended step
    limit). The episode running when the budget is reached is finished, never cut: a cut episode
    would give returns biased low. The dataset may therefore hold a little more than ``n_steps``.
    """
    check_positive_int("n_rol", n_steps)
    env = make_env(task.env_id, max_episode_steps=max_episode_steps)
    env.action_space.seed(seed)
    th.manual_seed(seed)
    rec = TrajectoryRecorder()
    obs, _ = env.reset(seed=seed)
    while len(rec) < n_steps or rec.in_episode:
        action, _ = policy.predict(normalizer.observations(obs[None]), deterministic=False)
        next_obs, reward, terminated, truncated, _ = env.step(action[0])
        rec.add(obs, action[0], float(reward), terminated, truncated)
        obs = env.reset()[0] if (terminated or truncated) else next_obs
    env.close()
    return rec.build(
        env_id=task.env_id,
        source="bc-rollout",
        metadata={"max_episode_steps": max_episode_steps, "seed": seed, "requested_steps": n_steps},
    )


def critic_targets(
    rollouts: Trajectories, *, gamma: float, time_limit: int, normalizer: Normalizer
) -> tuple[np.ndarray, np.ndarray]:
    """(observations, ``G_t``) of the steps ``t < T``, returns on normalised rewards.

    Steps at ``t >= T`` exist only to complete the returns of earlier steps (extended step
    limit); they never become targets themselves.
    """
    returns = rollouts.discounted_returns(
        gamma, reward_scale=normalizer.reward_scale, reward_clip=normalizer.reward_clip
    )
    keep = rollouts.timesteps < time_limit
    return rollouts.observations[keep], returns[keep]


def pretrain_critic(
    policy: ActorCriticPolicy,
    observations: np.ndarray,
    targets: np.ndarray,
    normalizer: Normalizer,
    config: CriticConfig,
    *,
    seed: int,
) -> FitReport:
    """Regress ``v_phi(s_t)`` onto ``targets`` (MSE), observations normalised as in fine-tuning."""
    if len(observations) != len(targets) or len(targets) == 0:
        raise DataError(
            f"critic pretraining needs as many targets as observations (> 0), got "
            f"{len(observations)} and {len(targets)}"
        )
    obs = th.as_tensor(normalizer.observations(observations))
    y = th.as_tensor(np.asarray(targets, dtype=np.float32))
    policy.set_training_mode(True)

    def loss_on(idx: th.Tensor) -> th.Tensor:
        return ((policy.predict_values(obs[idx]).flatten() - y[idx]) ** 2).mean()

    report = _fit(
        critic_parameters(policy),
        loss_on,
        len(y),
        epochs=config.epochs,
        batch_size=config.batch_size,
        learning_rate=config.learning_rate,
        seed=seed,
    )
    policy.set_training_mode(False)
    return report
