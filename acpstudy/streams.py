"""Trajectories collected in instalments: the same steps whether taken at once or round by round.

:func:`~acpstudy.pretraining.rollout_policy` (``D_rol``) and
:func:`~acpstudy.demonstrations.collect_demonstrations` (``D_exp``) are one :meth:`extend` of
these streams. The automatic ``n_rol`` and ``n_exp`` (:mod:`acpstudy.autosize`) extend a stream
round by round and look at it in between, so the first ``n`` steps of an automatic run are exactly
the data of a run with ``n`` fixed: same environment seed, same action samples.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from .data import Trajectories, TrajectoryRecorder
from .envs import make_env
from .experts import Expert
from .normalization import Normalizer
from .tasks import TaskSpec

__all__ = ["DemonstrationStream", "RolloutStream", "TrajectoryStream", "take"]


class TrajectoryStream:
    """Steps of ``act`` on one environment, episodes back to back, recorded as they come.

    ``act(obs)`` maps one raw observation to one action. ``record_next`` keeps each episode's
    final observation (demonstrations keep them; rollouts do not need them).
    """

    def __init__(
        self,
        env: Any,
        act: Callable[[Any], Any],
        *,
        seed: int,
        env_id: str,
        source: str,
        metadata: dict[str, Any],
        record_next: bool = False,
    ) -> None:
        self.env, self._act = env, act
        self._dict_space = env.observation_space if isinstance(env.observation_space, spaces.Dict) else None
        self._record_next = record_next
        self._env_id, self._source, self._metadata = env_id, source, metadata
        self._rec = TrajectoryRecorder()
        self._obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)

    def __len__(self) -> int:
        return len(self._rec)

    def _flat(self, obs: Any) -> np.ndarray:
        return np.asarray(spaces.flatten(self._dict_space, obs) if self._dict_space is not None else obs)

    def extend(self, n_steps: int, *, whole_episodes: bool = False) -> None:
        """Step on until the stream holds ``n_steps`` steps (and, with ``whole_episodes``, until
        the running episode has ended)."""
        rec, env = self._rec, self.env
        while len(rec) < n_steps or (whole_episodes and rec.in_episode):
            action = self._act(self._obs)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            nxt = self._flat(next_obs) if self._record_next else None
            rec.add(self._flat(self._obs), action, float(reward), terminated, truncated, next_obs=nxt)
            self._obs = env.reset()[0] if (terminated or truncated) else next_obs

    def snapshot(self, **metadata: Any) -> Trajectories:
        """Everything so far, the running episode cut (marked truncated); the stream goes on."""
        return self._rec.snapshot(env_id=self._env_id, source=self._source, metadata={**self._metadata, **metadata})

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> TrajectoryStream:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RolloutStream(TrajectoryStream):
    """``D_rol``: the (stochastic) policy's steps, episodes ending at termination or at
    ``max_episode_steps`` (``T_ext`` with the extended step limit).

    Actions are sampled from a torch generator of this stream alone, seeded with ``seed`` and
    carried between :meth:`extend` calls, so whatever the caller does with torch in between
    (critic fits) the steps are the ones one uninterrupted rollout takes.
    """

    def __init__(
        self, policy: ActorCriticPolicy, task: TaskSpec, normalizer: Normalizer, *, max_episode_steps: int, seed: int
    ) -> None:
        import torch

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self._rng_state = torch.get_rng_state()

        def act(obs: Any) -> Any:
            action, _ = policy.predict(normalizer.observations(obs[None]), deterministic=False)
            return action[0]

        super().__init__(
            make_env(task.env_id, max_episode_steps=max_episode_steps),
            act,
            seed=seed,
            env_id=task.env_id,
            source="bc-rollout",
            metadata={"max_episode_steps": max_episode_steps, "seed": seed},
        )

    def extend(self, n_steps: int, *, whole_episodes: bool = False) -> None:
        import torch

        with torch.random.fork_rng(devices=[]):  # predict samples from torch's global generator
            torch.set_rng_state(self._rng_state)
            super().extend(n_steps, whole_episodes=whole_episodes)
            self._rng_state = torch.get_rng_state()


class DemonstrationStream(TrajectoryStream):
    """``D_exp``: the expert acting deterministically, observations flattened for
    goal-conditioned tasks (as PPO sees them), final observations kept."""

    def __init__(self, expert: Expert, task: TaskSpec, *, seed: int) -> None:
        env = make_env(task.env_id, flatten=False)

        def act(obs: Any) -> Any:
            batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
            return expert.act(batch)[0]

        super().__init__(
            env,
            act,
            seed=seed,
            env_id=task.env_id,
            source=f"expert {expert.info.algo} ({expert.info.cache_key or expert.info.source})",
            metadata={"expert": expert.info.to_dict(), "seed": seed},
            record_next=True,
        )


def take(
    stream: TrajectoryStream, n_steps: int, *, whole_episodes: bool = False, metadata: dict[str, Any] | None = None
) -> Trajectories:
    """``n_steps`` steps of a fresh ``stream`` (closed after), ``metadata`` added to its own."""
    with stream:
        stream.extend(n_steps, whole_episodes=whole_episodes)
        return stream.snapshot(**(metadata or {}))
