"""Actor pretraining (BC) and critic pretraining on rollout returns (paper, Methodology A-C).

* BC: minimise ``||a_t - pi_mu(s_t)||^2`` over ``D_exp`` with the Gaussian std fixed at
  ``e^-2``; for discrete actions, the label-smoothed cross-entropy (:mod:`.discrete`).
* Critic: roll the BC policy out (stochastically, as PPO will act) for ``n_rol`` steps, episodes
  running up to the extended step limit ``T_ext``; compute Monte-Carlo returns ``G_t`` with PPO's
  gamma on rewards scaled as ``VecNormalize`` will scale them; keep ``t < T`` and, where an
  episode was cut short of its end, only states whose recorded tail is long enough for the
  extended step limit's bound (``T_ext - T`` steps); regress ``v_phi(s_t)`` onto them, with
  whole episodes held out to stop the fit before it stops generalising.

Both train an SB3 ``ActorCriticPolicy`` in place; PPO then takes that policy over.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from .config import BCConfig, CriticConfig, check_positive_int
from .data import Trajectories
from .discrete import action_dim, categorical_bc_loss, is_discrete
from .errors import DataError
from .normalization import Normalizer
from .policies import actor_parameters, critic_parameters
from .streams import RolloutStream, take
from .tasks import TaskSpec

__all__ = [
    "CriticTargets",
    "FitReport",
    "bc_loss",
    "behavioural_cloning",
    "critic_loss",
    "critic_targets",
    "pretrain_critic",
    "rollout_policy",
    "validation_split",
]


@dataclass(frozen=True)
class FitReport:
    """Loss before and after one supervised fit (MSE in the target's units).

    With a validation set (critic pretraining): its loss before the fit and at the epoch kept,
    and the explained variance ``1 - Var(y - v) / Var(y)`` on the training and held-out samples.
    """

    initial_loss: float  #: on the training samples
    final_loss: float  #: on the training samples, with the weights kept
    gradient_steps: int
    samples: int  #: training samples
    wall_seconds: float
    epochs: int = 0  #: epochs run
    best_epoch: int = 0  #: the epoch whose weights were kept (early stopping), 0: none run
    validation_samples: int = 0
    validation_split: str = "none"  #: "episodes", "block" (one episode split in time) or "none"
    validation_initial_loss: float | None = None
    validation_loss: float | None = None
    explained_variance: float | None = None
    validation_explained_variance: float | None = None
    #: std of the held-out targets: explained variance is ill-conditioned when it is near zero
    #: (a policy that never falls has near-constant returns)
    validation_target_std: float | None = None


@dataclass(frozen=True)
class CriticTargets:
    """Critic regression data: observations (raw), Monte-Carlo returns, and the rollout episode
    each came from (validation holds out whole episodes)."""

    observations: np.ndarray  #: (n, obs_dim)
    returns: np.ndarray  #: (n,) on rewards scaled as fine-tuning's VecNormalize scales them
    episodes: np.ndarray  #: (n,) int, episode index within the rollouts
    after_time_limit: int  #: rollout steps left out for t >= T
    short_tail: int  #: rollout steps left out because their episode was cut too soon after them
    steps: np.ndarray | None = None  #: (n,) int, each target's step index in the rollouts

    def subset(self, mask: np.ndarray) -> CriticTargets:
        """The targets where ``mask`` holds (the left-out counts stay those of the whole)."""
        steps = None if self.steps is None else self.steps[mask]
        return dataclasses.replace(
            self, observations=self.observations[mask], returns=self.returns[mask], episodes=self.episodes[mask],
            steps=steps,
        )

    def __post_init__(self) -> None:
        if not (len(self.observations) == len(self.returns) == len(self.episodes)):
            raise DataError(
                f"critic targets need as many observations, returns and episode indices, got "
                f"{len(self.observations)}, {len(self.returns)} and {len(self.episodes)}"
            )

    def __len__(self) -> int:
        return len(self.returns)

    def summary(self) -> dict[str, int]:
        return {
            "kept": len(self),
            "episodes": int(len(np.unique(self.episodes))),
            "after_time_limit": self.after_time_limit,
            "short_tail": self.short_tail,
        }


def _fit(
    params: Sequence[nn.Parameter],
    loss_on: Callable[[th.Tensor], th.Tensor],
    train: th.Tensor,
    *,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    seed: int,
    after_epoch: Callable[[int], bool] | None = None,
) -> FitReport:
    """Minibatch Adam on ``loss_on(indices)`` over the sample indices ``train``; the loss on all of
    them is measured before and after. ``after_epoch(epoch)`` returning True stops the fit."""
    start = time.perf_counter()
    generator = th.Generator().manual_seed(seed)
    optimizer = th.optim.Adam(params, lr=learning_rate)
    n = len(train)
    with th.no_grad():
        initial = float(loss_on(train))
    steps = epoch = 0
    batch = min(batch_size, n)
    for epoch in range(1, epochs + 1):
        order = train[th.randperm(n, generator=generator)]
        for i in range(0, n - batch + 1, batch):
            loss = loss_on(order[i : i + batch])
            optimizer.zero_grad(set_to_none=True)
            th.autograd.backward(loss)  # typed, unlike Tensor.backward
            optimizer.step()
            steps += 1
        if after_epoch is not None and after_epoch(epoch):
            break
    with th.no_grad():
        final = float(loss_on(train))
    return FitReport(initial, final, steps, n, time.perf_counter() - start, epochs=epoch, best_epoch=epoch)


def behavioural_cloning(
    policy: ActorCriticPolicy, demonstrations: Trajectories, normalizer: Normalizer, config: BCConfig, *, seed: int
) -> FitReport:
    """Fit the policy's action mean to the expert's actions; ``log_std`` is set to ``config.log_std``.

    For a discrete action space, minimise the cross-entropy of the categorical policy against the
    expert's actions instead, smoothed by ``config.label_smoothing`` (:mod:`acpstudy.discrete`).
    Observations are normalised by ``normalizer`` exactly as fine-tuning's ``VecNormalize`` will.
    """
    _check_fits(policy, demonstrations)
    obs = th.as_tensor(normalizer.observations(demonstrations.observations))
    act = th.as_tensor(demonstrations.actions, dtype=th.float32)
    discrete = is_discrete(policy.action_space)
    if not discrete:
        with th.no_grad():
            policy.log_std.fill_(config.log_std)
    policy.set_training_mode(True)

    def loss_on(idx: th.Tensor) -> th.Tensor:
        return _bc_loss(policy, obs[idx], act[idx], config, discrete=discrete)

    report = _fit(
        actor_parameters(policy),
        loss_on,
        th.arange(len(demonstrations)),
        epochs=config.epochs,
        batch_size=config.batch_size,
        learning_rate=config.learning_rate,
        seed=seed,
    )
    policy.set_training_mode(False)
    return report


def _bc_loss(
    policy: ActorCriticPolicy, obs: th.Tensor, act: th.Tensor, config: BCConfig, *, discrete: bool
) -> th.Tensor:
    if discrete:
        return categorical_bc_loss(policy, obs, act, label_smoothing=config.label_smoothing)
    mean = policy.get_distribution(obs).distribution.mean  # type: ignore[union-attr]
    return ((mean - act) ** 2).sum(dim=-1).mean()


def bc_loss(
    policy: ActorCriticPolicy, observations: np.ndarray, actions: np.ndarray, normalizer: Normalizer, config: BCConfig
) -> float:
    """BC's loss (as :func:`behavioural_cloning` minimises it) of ``policy`` on expert steps."""
    obs = th.as_tensor(normalizer.observations(observations))
    act = th.as_tensor(actions, dtype=th.float32)
    with th.no_grad():
        return float(_bc_loss(policy, obs, act, config, discrete=is_discrete(policy.action_space)))


def _check_fits(policy: ActorCriticPolicy, data: Trajectories) -> None:
    obs_dim = spaces.flatdim(policy.observation_space)
    act_dim = action_dim(policy.action_space)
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
    whole_episodes: bool = False,
) -> Trajectories:
    """``D_rol``: ``n_steps`` steps of the (stochastic) policy.

    Episodes end at termination or at ``max_episode_steps`` (``T_ext`` with the extended step
    limit). The rollout stops at exactly ``n_steps`` steps, the running episode cut there and
    marked truncated (:func:`critic_targets` then keeps only the states whose returns the cut
    does not bias beyond tau). With ``whole_episodes`` the running episode is finished instead,
    so the dataset may hold more than ``n_steps`` (up to ``max_episode_steps - 1`` more).
    """
    check_positive_int("n_rol", n_steps)
    stream = RolloutStream(policy, task, normalizer, max_episode_steps=max_episode_steps, seed=seed)
    metadata = {"requested_steps": n_steps, "whole_episodes": whole_episodes}
    return take(stream, n_steps, whole_episodes=whole_episodes, metadata=metadata)


def critic_targets(
    rollouts: Trajectories, *, gamma: float, time_limit: int, normalizer: Normalizer, min_tail: int = 0
) -> CriticTargets:
    """The critic's regression data: states ``t < T`` and their returns on normalised rewards.

    Steps at ``t >= T`` exist only to complete the returns of earlier steps (extended step
    limit); they never become targets themselves. A state of an episode that did not terminate
    (cut by the rollout budget, or at ``T_ext``) is kept only if at least ``min_tail`` recorded
    steps follow it: with ``min_tail = T_ext - T`` the reward it misses is at most
    ``r_max * gamma^min_tail / (1 - gamma) <= tau``, the extended step limit's own bound applied
    to the cut. (States ``t < T`` of an episode that ran to ``T_ext`` always qualify.)
    """
    check_positive_int("min_tail", min_tail, minimum=0)
    returns = rollouts.discounted_returns(
        gamma, reward_scale=normalizer.reward_scale, reward_clip=normalizer.reward_clip
    )
    ends = np.flatnonzero(rollouts.episode_ends)
    episode = np.repeat(np.arange(len(ends)), np.diff(np.concatenate([[-1], ends])))
    last = ends[episode]  # index of each step's episode's last step
    remaining = last - np.arange(len(rollouts)) + 1  # recorded steps from this one to the end
    exact = rollouts.terminated[last]
    in_time = rollouts.timesteps < time_limit
    long_tail = exact | (remaining >= min_tail)
    keep = in_time & long_tail
    return CriticTargets(
        observations=rollouts.observations[keep],
        returns=returns[keep],
        episodes=episode[keep],
        steps=np.flatnonzero(keep),
        after_time_limit=int((~in_time).sum()),
        short_tail=int((in_time & ~long_tail).sum()),
    )


def validation_split(
    episodes: np.ndarray, fraction: float, *, seed: int
) -> tuple[np.ndarray, np.ndarray, str]:
    """(training indices, validation indices, kind): whole episodes, drawn at random until they
    hold ``fraction`` of the samples, at least one episode kept for training. With one episode
    its last ``fraction`` of the samples are held out ("block"); with ``fraction = 0`` nothing.
    """
    n = len(episodes)
    everything = np.arange(n)
    if fraction <= 0 or n < 2:
        return everything, everything[:0], "none"
    ids = np.unique(episodes)
    if len(ids) == 1:
        cut = n - max(1, int(math.ceil(fraction * n)))
        return everything[:cut], everything[cut:], "block"
    rng = np.random.default_rng(seed)
    held: list[int] = []
    count = 0
    for e in rng.permutation(ids)[:-1]:  # the last one drawn always trains
        if count >= fraction * n:
            break
        held.append(int(e))
        count += int((episodes == e).sum())
    val = np.isin(episodes, held)
    return everything[~val], everything[val], "episodes"


def _explained_variance(pred: th.Tensor, y: th.Tensor) -> float | None:
    var = float(th.var(y, unbiased=False))
    return None if var == 0 else 1.0 - float(th.var(y - pred, unbiased=False)) / var


def critic_loss(policy: ActorCriticPolicy, data: CriticTargets, normalizer: Normalizer) -> float:
    """Mean squared error of ``v_phi`` on ``data`` (in the units of its returns)."""
    obs = th.as_tensor(normalizer.observations(data.observations))
    with th.no_grad():
        values = policy.predict_values(obs).flatten()
    return float(((values - th.as_tensor(np.asarray(data.returns, dtype=np.float32))) ** 2).mean())


def pretrain_critic(
    policy: ActorCriticPolicy,
    data: CriticTargets,
    normalizer: Normalizer,
    config: CriticConfig,
    *,
    seed: int,
) -> FitReport:
    """Regress ``v_phi(s_t)`` onto the returns (MSE), observations normalised as in fine-tuning.

    Whole episodes are held out (:func:`validation_split`); the fit stops once their loss has not
    improved for ``config.patience`` epochs and keeps the critic of the best epoch.
    """
    if len(data) == 0:
        raise DataError("critic pretraining needs at least one target")
    obs = th.as_tensor(normalizer.observations(data.observations))
    y = th.as_tensor(np.asarray(data.returns, dtype=np.float32))
    train_np, val_np, split = validation_split(data.episodes, config.validation_fraction, seed=seed)
    train, val = th.as_tensor(train_np), th.as_tensor(val_np)
    params = critic_parameters(policy)
    policy.set_training_mode(True)

    def values(idx: th.Tensor) -> th.Tensor:
        return policy.predict_values(obs[idx]).flatten()

    def loss_on(idx: th.Tensor) -> th.Tensor:
        return ((values(idx) - y[idx]) ** 2).mean()

    best_loss, best_epoch, best_state = math.inf, 0, [p.detach().clone() for p in params]
    val_initial = None
    if len(val):
        with th.no_grad():
            val_initial = best_loss = float(loss_on(val))

    def after_epoch(epoch: int) -> bool:
        nonlocal best_loss, best_epoch, best_state
        with th.no_grad():
            loss = float(loss_on(val))
        if loss < best_loss:
            best_loss, best_epoch, best_state = loss, epoch, [p.detach().clone() for p in params]
        return epoch - best_epoch >= config.patience

    report = _fit(
        params,
        loss_on,
        train,
        epochs=config.epochs,
        batch_size=config.batch_size,
        learning_rate=config.learning_rate,
        seed=seed,
        after_epoch=after_epoch if len(val) else None,
    )
    if len(val):  # keep the critic of the epoch with the lowest validation loss
        with th.no_grad():
            for p, kept in zip(params, best_state):
                p.copy_(kept)
    with th.no_grad():
        final = float(loss_on(train))
        train_ev = _explained_variance(values(train), y[train])
        val_ev = _explained_variance(values(val), y[val]) if len(val) else None
    policy.set_training_mode(False)
    return dataclasses.replace(
        report,
        final_loss=final,
        best_epoch=best_epoch if len(val) else report.epochs,
        validation_samples=len(val),
        validation_split=split,
        validation_initial_loss=val_initial,
        validation_loss=best_loss if len(val) else None,
        explained_variance=train_ev,
        validation_explained_variance=val_ev,
        validation_target_std=float(th.std(y[val], unbiased=False)) if len(val) else None,
    )
