"""Vectorised evaluation: ``n`` episodes stepped in lock-step with one batched forward pass.

Sequential evaluation of 30 episodes of a 1,000-step task is 30,000 environment steps, one
policy call each; at every evaluation point it can cost more than the training between two
points. Here the 30 episodes run side by side and the policy is called once per step on the
batch of still-running episodes (DESIGN.md measured 29-116 µs per step this way against
231-383 µs through SB3's ``evaluate_policy``; ``benchmarks/`` re-measures it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.policies import BasePolicy

from .envs import make_env
from .normalization import Normalizer

__all__ = ["Evaluation", "VectorEvaluator", "policy_actor"]

#: Maps a batch of observations (raw, as the environment returns them) to a batch of actions.
Actor = Callable[[np.ndarray | dict[str, np.ndarray]], np.ndarray]


@dataclass(frozen=True)
class Evaluation:
    """Undiscounted returns of one evaluation."""

    returns: tuple[float, ...]
    lengths: tuple[int, ...]

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def steps(self) -> int:
        """Environment steps the evaluation took (reported apart from training steps)."""
        return int(sum(self.lengths))


class VectorEvaluator:
    """Runs ``n_episodes`` evaluation episodes of a task at once, one episode per environment.

    Each call resets the environments with fresh seeds drawn from ``seed`` and the call's index,
    so evaluations are reproducible and never replay the same initial states.
    """

    def __init__(self, env_id: str, *, n_episodes: int = 30, seed: int = 0, flatten: bool = True) -> None:
        self.env_id = env_id
        self.n_episodes = n_episodes
        self.seed = seed
        self.envs = [make_env(env_id, flatten=flatten) for _ in range(n_episodes)]
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        self.calls = 0

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def __enter__(self) -> VectorEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def evaluate(self, actor: Actor) -> Evaluation:
        seeds = np.random.SeedSequence([self.seed, self.calls]).generate_state(self.n_episodes)
        self.calls += 1
        obs = [env.reset(seed=int(s))[0] for env, s in zip(self.envs, seeds)]
        returns = np.zeros(self.n_episodes)
        lengths = np.zeros(self.n_episodes, dtype=np.int64)
        active = list(range(self.n_episodes))
        while active:
            actions = actor(_stack([obs[i] for i in active]))
            still = []
            for k, i in enumerate(active):
                o, r, terminated, truncated, _ = self.envs[i].step(actions[k])
                returns[i] += float(r)
                lengths[i] += 1
                obs[i] = o
                if not (terminated or truncated):
                    still.append(i)
            active = still
        return Evaluation(returns=tuple(float(r) for r in returns), lengths=tuple(int(n) for n in lengths))


def _stack(batch: list[np.ndarray | dict[str, np.ndarray]]) -> np.ndarray | dict[str, np.ndarray]:
    if isinstance(batch[0], dict):
        return {k: np.stack([b[k] for b in batch]) for k in batch[0]}
    return np.stack(batch)  # type: ignore[arg-type]


def policy_actor(policy: BasePolicy, normalizer: Normalizer, *, deterministic: bool = True) -> Actor:
    """An actor that normalises raw observations as in training and asks the SB3 policy.

    SB3's ``predict`` clips Gaussian actions to the action bounds, as ``evaluate_policy`` does.
    """

    def act(obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        actions, _ = policy.predict(normalizer.observations(obs), deterministic=deterministic)  # type: ignore[arg-type]
        return actions

    return act
