"""Observation and reward normalisation that stays consistent from pretraining to fine-tuning.

The zoo wraps most MuJoCo tasks in SB3's ``VecNormalize``. Two facts decide whether ACP helps
(DESIGN.md, pitfalls):

* BC and the critic learn on observations normalised with the demonstration statistics, so
  fine-tuning must start from those statistics and, by default, keep them: letting them drift
  undid the pretrained critic (InvertedPendulum: median ACP n_tot ~35k with drifting statistics,
  ~5k with frozen ones). SB3's ``training`` flag freezes observations and rewards together;
  :class:`FrozenRunningMeanStd` freezes only the observation statistics.
* With ``norm_reward``, SB3's critic learns returns of rewards divided by the running std of the
  discounted return (clipped at ±10). Critic targets therefore use rewards scaled the same way,
  and fine-tuning's ``VecNormalize`` starts with that same return statistic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from .config import PPOConfig

if TYPE_CHECKING:
    from .data import Trajectories

__all__ = [
    "CLIP_OBS",
    "CLIP_REWARD",
    "EPSILON",
    "FrozenRunningMeanStd",
    "Normalizer",
    "observation_statistics",
    "renormalisation",
    "return_statistics",
    "wrap_vec_normalize",
]

#: SB3 VecNormalize defaults, which the zoo keeps.
CLIP_OBS = 10.0
CLIP_REWARD = 10.0
EPSILON = 1e-8


class FrozenRunningMeanStd(RunningMeanStd):
    """Statistics that ignore updates: ``VecNormalize`` keeps normalising with them unchanged."""

    @classmethod
    def of(cls, rms: RunningMeanStd) -> FrozenRunningMeanStd:
        frozen = cls(shape=rms.mean.shape)
        frozen.mean = np.array(rms.mean, dtype=np.float64, copy=True)
        frozen.var = np.array(rms.var, dtype=np.float64, copy=True)
        frozen.count = float(rms.count)
        return frozen

    def update(self, arr: np.ndarray) -> None:  # noqa: ARG002 - deliberately ignored
        return None

    def update_from_moments(self, batch_mean: np.ndarray, batch_var: np.ndarray, batch_count: float) -> None:  # noqa: ARG002
        return None


def observation_statistics(observations: np.ndarray, *, min_std: float = 0.0) -> RunningMeanStd:
    """Mean and variance of the given observations, as SB3's ``RunningMeanStd``; each dimension's
    standard deviation at least ``min_std``.

    The floor matters for BC: a dimension the demonstrations barely vary (InvertedDoublePendulum's
    pole cosines: std 3e-4) turns a small deviation off the demonstrated states into tens of
    standard deviations, clipped at ±10, on which the cloned actor was never trained.
    """
    rms = RunningMeanStd(shape=observations.shape[1:])
    rms.update(np.asarray(observations, dtype=np.float64))
    if min_std > 0:
        rms.var = np.maximum(rms.var, min_std**2)
    return rms


def renormalisation(current: RunningMeanStd, fixed: RunningMeanStd) -> tuple[np.ndarray, np.ndarray]:
    """``scale, shift`` that turn observations normalised with ``current`` into ones normalised with
    ``fixed`` (before clipping): ``(o - m_c) / s_c * scale + shift == (o - m_f) / s_f``."""
    s_current, s_fixed = np.sqrt(current.var + EPSILON), np.sqrt(fixed.var + EPSILON)
    return s_current / s_fixed, (current.mean - fixed.mean) / s_fixed


def return_statistics(
    rewards: np.ndarray, episode_ends: np.ndarray, timesteps: np.ndarray, *, gamma: float, time_limit: int
) -> RunningMeanStd:
    """The return statistic ``VecNormalize`` would hold after seeing these steps in fine-tuning.

    ``VecNormalize`` keeps ``ret = ret * gamma + r`` per environment, resets it at episode ends
    and tracks the variance of ``ret``. Fine-tuning episodes end at the time limit ``T``, so
    steps at ``t >= T`` (rollouts run to ``T_ext``) are left out and ``t = T - 1`` ends an episode.
    """
    keep = timesteps < time_limit
    ends = np.logical_or(episode_ends, timesteps == time_limit - 1)
    running = np.empty(int(keep.sum()), dtype=np.float64)
    ret, j = 0.0, 0
    for r, end, k in zip(rewards, ends, keep):
        if not k:
            continue
        ret = ret * gamma + float(r)
        running[j] = ret
        j += 1
        if end:
            ret = 0.0
    rms = RunningMeanStd(shape=())
    # Batch update == SB3's one-sample-at-a-time updates (Chan et al.'s formula is exact).
    rms.update(running)
    return rms


@dataclass(frozen=True)
class Normalizer:
    """The observation normalisation and reward scale of one pipeline, fixed by pretraining."""

    obs_rms: RunningMeanStd | None  #: None: observations are not normalised
    ret_rms: RunningMeanStd | None = None  #: None: rewards are not normalised
    clip_obs: float = CLIP_OBS
    clip_reward: float = CLIP_REWARD

    def observations(self, obs: np.ndarray) -> np.ndarray:
        """Exactly ``VecNormalize.normalize_obs``."""
        if self.obs_rms is None:
            return np.asarray(obs, dtype=np.float32)
        out: np.ndarray = np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + EPSILON),
                                  -self.clip_obs, self.clip_obs)
        return out.astype(np.float32)

    @property
    def reward_scale(self) -> float:
        """Factor ``VecNormalize.normalize_reward`` multiplies rewards by (before clipping)."""
        return 1.0 if self.ret_rms is None else float(1.0 / np.sqrt(float(self.ret_rms.var) + EPSILON))

    @property
    def reward_clip(self) -> float | None:
        return None if self.ret_rms is None else self.clip_reward


def wrap_vec_normalize(
    venv: VecEnv,
    ppo: PPOConfig,
    *,
    obs_rms: RunningMeanStd | None = None,
    ret_rms: RunningMeanStd | None = None,
    freeze_obs: bool = False,
) -> VecEnv:
    """Wrap ``venv`` in ``VecNormalize`` as the zoo does, starting from the given statistics.

    ``freeze_obs`` keeps the observation statistics fixed while the return statistic keeps
    updating. Returns ``venv`` unchanged when the task is not normalised.
    """
    if not (ppo.normalize_obs or ppo.normalize_reward):
        return venv
    vn = VecNormalize(
        venv,
        norm_obs=ppo.normalize_obs,
        norm_reward=ppo.normalize_reward,
        gamma=ppo.gamma,
        clip_obs=CLIP_OBS,
        clip_reward=CLIP_REWARD,
        epsilon=EPSILON,
    )
    set_observation_statistics(vn, obs_rms, freeze=freeze_obs)
    if ppo.normalize_reward and ret_rms is not None:
        vn.ret_rms = ret_rms.copy()
    return vn


def set_observation_statistics(venv: VecEnv, obs_rms: RunningMeanStd | None, *, freeze: bool = False,
                               weight: float | None = None) -> None:
    """Give a :func:`wrap_vec_normalize` env the observation statistics (frozen with ``freeze``);
    nothing when it does not normalise observations or ``obs_rms`` is None.

    Statistics that keep updating weigh ``weight`` steps against the steps fine-tuning adds (None:
    their own count). HumanoidStandup's one demonstration episode weighs 1,000 steps, so PPO's first
    512 steps move them a third of the way to the policy's states, under an actor cloned on the old
    ones (benchmarks/results/obs_stats/).
    """
    if isinstance(venv, VecNormalize) and venv.norm_obs and obs_rms is not None:
        if freeze:
            venv.obs_rms = FrozenRunningMeanStd.of(obs_rms)  # type: ignore[assignment]
            return
        rms = obs_rms.copy()
        if weight is not None:
            rms.count = float(weight)
        venv.obs_rms = rms  # type: ignore[assignment]


def rollout_normalizer(rollouts: Trajectories, obs_rms: RunningMeanStd | None, ppo: PPOConfig, *,
                       time_limit: int) -> Normalizer:
    """The normalisation critic pretraining uses on ``rollouts``: the given observation statistics
    and, where PPO normalises rewards, the return statistic fine-tuning would hold after them."""
    ret_rms = None
    if ppo.normalize_reward:
        ret_rms = return_statistics(rollouts.rewards, rollouts.episode_ends, rollouts.timesteps,
                                    gamma=ppo.gamma, time_limit=time_limit)
    return Normalizer(obs_rms=obs_rms, ret_rms=ret_rms)
