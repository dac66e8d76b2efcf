"""Vectorised evaluation: ``n`` episodes stepped in lock-step with one batched forward pass.

Sequential evaluation of 30 episodes of a 1,000-step task is 30,000 environment steps, one
policy call each; at every evaluation point it can cost more than the training between two
points. Here the 30 episodes run side by side and the policy is called once per step on the
batch of still-running episodes (DESIGN.md measured 29-116 µs per step this way against
231-383 µs through SB3's ``evaluate_policy``; ``benchmarks/`` re-measures it).

Even so, on a 1,000-step task evaluated every 2,000 training steps the evaluations took 47% of
fine-tuning's time (HalfCheetah, NP; 77% on InvertedDoublePendulum, docs/measured.md). A *screened*
evaluation runs the first ``screen`` of its episodes and the rest only when their mean reaches a
threshold: a point far below the target costs ``screen`` episodes, and a point that runs in full
starts its episodes from the same seeds as an unscreened evaluation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.policies import BasePolicy

from .envs import make_env
from .normalization import Normalizer

__all__ = ["Evaluation", "VectorEvaluator", "policy_actor", "screen_passes"]

#: Maps a batch of observations (raw, as the environment returns them) to a batch of actions.
Actor = Callable[[np.ndarray | dict[str, np.ndarray]], np.ndarray]


@dataclass(frozen=True)
class Evaluation:
    """Undiscounted returns of one evaluation."""

    returns: tuple[float, ...]
    lengths: tuple[int, ...]
    screened: bool = False  #: only the screen's episodes ran: their mean was below the threshold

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


def screen_passes(head: Sequence[float] | np.ndarray, threshold: float, target: float = np.inf, z: float = 0.0) -> bool:
    """Whether a screen's returns ``head`` let the full evaluation run: their mean reaches
    ``threshold`` and, with ``z`` > 0, ``target`` lies within ``z`` standard errors above it."""
    mean = float(np.mean(head))
    out_of_reach = z > 0 and mean + z * float(np.std(head, ddof=1)) / np.sqrt(len(head)) < target
    return mean >= threshold and not out_of_reach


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

    def evaluate(self, actor: Actor, *, screen: int = 0, threshold: float = -np.inf, repeat: int = 0,
                 target: float = np.inf, z: float = 0.0) -> Evaluation:
        """All episodes; with ``screen`` = k > 0 the first k first, and the others only if the
        mean of those k reaches ``threshold`` and, with ``z`` > 0, ``target`` lies within ``z``
        standard errors above it (else the evaluation is ``screened``: k returns).

        ``repeat`` = j > 0 runs fresh episodes for the last call instead of a new call: their
        seeds come from (``seed``, last call, j), so the calls after it keep the initial states
        they would have had without it (two runs evaluated at the same points still share them).
        """
        if not 0 <= screen <= self.n_episodes:
            raise ValueError(f"screen must be in [0, {self.n_episodes}], got {screen}")
        if repeat:
            if repeat < 0 or not self.calls:
                raise ValueError(f"repeat needs an earlier call and a positive index, got {repeat}")
            seeds = np.random.SeedSequence([self.seed, self.calls - 1, repeat]).generate_state(self.n_episodes)
        else:
            seeds = np.random.SeedSequence([self.seed, self.calls]).generate_state(self.n_episodes)
            self.calls += 1
        returns = np.zeros(self.n_episodes)
        lengths = np.zeros(self.n_episodes, dtype=np.int64)
        first = range(screen) if screen else range(self.n_episodes)
        self._run(actor, first, seeds, returns, lengths)
        if screen and screen < self.n_episodes:
            if not screen_passes(returns[:screen], threshold, target, z):
                return Evaluation(returns=tuple(float(r) for r in returns[:screen]),
                                  lengths=tuple(int(n) for n in lengths[:screen]), screened=True)
            self._run(actor, range(screen, self.n_episodes), seeds, returns, lengths)
        return Evaluation(returns=tuple(float(r) for r in returns), lengths=tuple(int(n) for n in lengths))

    def confirm(self, actor: Actor, first: Evaluation, batches: int) -> Evaluation:
        """``first`` (the last call's full evaluation) pooled with ``batches`` fresh batches of
        ``n_episodes`` episodes each (:meth:`evaluate` with ``repeat``): a confirmation that the
        mean of a single evaluation was not the luck of its initial states."""
        evaluations = [first, *(self.evaluate(actor, repeat=j) for j in range(1, batches + 1))]
        return Evaluation(returns=tuple(r for e in evaluations for r in e.returns),
                          lengths=tuple(n for e in evaluations for n in e.lengths))

    def _run(self, actor: Actor, episodes: range, seeds: np.ndarray, returns: np.ndarray, lengths: np.ndarray) -> None:
        """Episodes ``episodes`` (indices into the environments and ``seeds``), side by side."""
        obs = {i: self.envs[i].reset(seed=int(seeds[i]))[0] for i in episodes}
        active = list(episodes)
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
