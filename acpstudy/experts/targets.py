"""What an expert must score: the window ``[c, c + w]`` of the normalised return.

The paper stops expert training once the return reaches ``G_exp = c · G_tar`` (c = 0.65), "ensuring
that further performance gains through PPO fine-tuning are possible". An expert that jumps past
``G_tar`` between two evaluations breaks that premise (BC alone then solves the task), so an
expert here must land *inside* a window of the normalised return

    ``x(R) = (R - R_0) / (G_tar - R_0)``,   ``c <= x(R) <= c + w``   (w = 0.1 by default).

``R_0``, the return of doing nothing useful, is the better of two trivial policies, uniformly
random actions and the constant action at the centre of the box (zero torques), for every task.
The paper's rule ``c · G_tar`` is ``x = c`` with ``R_0 = 0``, and where doing nothing scores
about nothing the two agree within a few percent (InvertedPendulum: zero actions score 24 of
G_tar 950, Hopper 148 of 2,410). Where it does not, ``c · G_tar`` is no expert: on Ant zero
torques score 995, above ``c · G_tar = 863`` (the ant just stands, collecting its healthy
reward); lying still on HumanoidStandup scores 30-34k; for targets at or below zero (Reacher,
the Fetch tasks) ``c · G_tar`` lies *above* ``G_tar``, and on Reacher ``c`` of the way from random
actions alone (-42.9) was an "expert" worse than zero torques (-13.1)
(``benchmarks/results/reacher_diagnosis/``, ``benchmarks/results/trivial_returns.json``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from ..config import EvalConfig, check_fraction
from ..discrete import middle_action
from ..errors import ConfigError
from ..evaluation import Evaluation, VectorEvaluator
from ..tasks import TaskSpec
from .recipe import Recipe

__all__ = ["ExpertWindow", "SearchSettings", "centre_return", "confirm", "expert_target", "expert_window",
           "far_threshold", "near_window", "random_return", "screen_threshold", "task_trivial_return", "trivial_return"]


def random_return(task: TaskSpec, *, episodes: int = 30, seed: int = 0) -> float:
    """Mean return of uniformly random actions (a reference point, never counted as steps)."""
    return _trivial_policy_return(task, centre=False, episodes=episodes, seed=seed)


def centre_return(task: TaskSpec, *, episodes: int = 30, seed: int = 0) -> float:
    """Mean return of the constant action at the centre of the action box (zero torques); for a
    Discrete task, of the middle action ``start + K // 2`` (Acrobot, MountainCar: no torque, no push)."""
    return _trivial_policy_return(task, centre=True, episodes=episodes, seed=seed)


def trivial_return(task: TaskSpec, *, episodes: int = 30, seed: int = 0) -> float:
    """The better of random actions and the centre action: what any expert must beat."""
    return max(random_return(task, episodes=episodes, seed=seed), centre_return(task, episodes=episodes, seed=seed))


def _trivial_policy_return(task: TaskSpec, *, centre: bool, episodes: int, seed: int) -> float:
    with VectorEvaluator(task.env_id, n_episodes=episodes, seed=seed, flatten=not task.goal_conditioned) as ev:
        rng = np.random.default_rng(seed)
        space = ev.action_space
        if isinstance(space, spaces.Discrete):  # the middle index, or uniform indices
            start, k, mid = int(space.start), int(space.n), middle_action(space)

            def act_discrete(obs: Any) -> np.ndarray:
                n = len(obs)
                return np.full(n, mid, dtype=np.int64) if centre else rng.integers(start, start + k, size=n)

            return ev.evaluate(act_discrete).mean
        if not isinstance(space, spaces.Box):
            raise ConfigError(f"{task.env_id} has neither a continuous nor a discrete action space")
        middle = ((space.low + space.high) / 2).astype(np.float32)

        def act(obs: Any) -> np.ndarray:
            n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
            if centre:
                return np.broadcast_to(middle, (n, *space.shape)).copy()
            return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)

        return ev.evaluate(act).mean


@dataclass(frozen=True)
class ExpertWindow:
    """The returns an expert may score: normalised ``[c, c + width]`` between ``R_0`` and ``G_tar``."""

    target: float  #: G_tar
    baseline: float  #: R_0 (0 for positive targets)
    fraction: float  #: c
    width: float  #: w

    def __post_init__(self) -> None:
        if not (math.isfinite(self.target) and math.isfinite(self.baseline)) or self.baseline >= self.target:
            raise ConfigError(
                f"a trivial policy already reaches G_tar={self.target:.4g} (it scores {self.baseline:.4g}): "
                "no expert window exists"
            )

    def normalise(self, ret: float) -> float:
        return (ret - self.baseline) / (self.target - self.baseline)

    def at(self, x: float) -> float:
        """The return of normalised score ``x``."""
        return self.baseline + x * (self.target - self.baseline)

    @property
    def low(self) -> float:
        return self.at(self.fraction)

    @property
    def high(self) -> float:
        return self.at(self.fraction + self.width)

    def position(self, ret: float) -> str:
        """``"below"``, ``"in"`` or ``"above"`` the window."""
        x = self.normalise(ret)
        if x < self.fraction:
            return "below"
        return "in" if x <= self.fraction + self.width else "above"

    def to_dict(self) -> dict[str, float]:
        return {"target": self.target, "baseline": self.baseline, "fraction": self.fraction, "width": self.width,
                "low": self.low, "high": self.high}


def expert_window(
    task: TaskSpec, fraction: float = 0.65, width: float = 0.1, *, baseline: Callable[[], float] | None = None
) -> ExpertWindow:
    """The window of ``task``; ``baseline`` gives ``R_0`` (default :func:`trivial_return`)."""
    check_fraction("expert.fraction (c)", fraction, high=1.0)
    if not (width > 0 and fraction + width <= 1.0):
        raise ConfigError(f"expert.window must be > 0 with c + window <= 1, got c={fraction:g}, window={width:g}")
    if task.target_return is None:
        raise ConfigError(f"{task.env_id} has no target return ({task.target_note or 'none known'})")
    g_0 = (baseline or (lambda: trivial_return(task)))()
    return ExpertWindow(target=task.target_return, baseline=g_0, fraction=fraction, width=width)


def expert_target(task: TaskSpec, fraction: float, *, baseline: Callable[[], float] | None = None) -> float:
    """``G_exp = R_0 + c (G_tar - R_0)``, the window's lower edge."""
    return expert_window(task, fraction, min(0.1, 1.0 - fraction) or 1e-9, baseline=baseline).low


def screen_threshold(task: TaskSpec, eval_config: EvalConfig) -> float:
    """The mean return a screened evaluation's first episodes must reach for the full evaluation:
    ``eval.screen_at`` of the way from the task's trivial return R_0 to G_tar; -inf (every
    evaluation in full) without a screen or where G_tar does not lie above R_0."""
    if not eval_config.screen:
        return -math.inf
    return _normalised_return(task, eval_config.screen_at)


def far_threshold(task: TaskSpec, eval_config: EvalConfig) -> float:
    """The mean return below which the next evaluation is ``eval.far_every`` steps away:
    ``eval.far_at`` of the way from R_0 to G_tar; -inf (never far) while off or where G_tar does
    not lie above R_0."""
    if not eval_config.far_every:
        return -math.inf
    return _normalised_return(task, eval_config.far_at)


def _normalised_return(task: TaskSpec, fraction: float) -> float:
    """The return ``fraction`` of the way from R_0 to G_tar (-inf where G_tar is not above R_0)."""
    if task.target_return is None:
        return -math.inf
    r0 = task_trivial_return(task)
    target = float(task.target_return)
    if not target > r0:
        return -math.inf
    return r0 + fraction * (target - r0)


@functools.cache
def task_trivial_return(task: TaskSpec) -> float:
    """:func:`trivial_return` (30 episodes, seed 0), once per task and process: the ``R_0`` of the
    evaluation screen and of the shortfall value of a missed seed (``StudySpec.miss_value``)."""
    return trivial_return(task)


def confirm(evaluate: Callable[[], Evaluation], window: ExpertWindow, *, max_episodes: int) -> Evaluation:
    """Fresh evaluations of one actor, pooled until the pooled mean lies in ``window``, or its
    interval (mean ± 2 standard errors) clears the window, or the next batch would pass
    ``max_episodes``. The first batch alone decides when it is in the window or clearly outside,
    so a precise task (InvertedPendulum: std 9) spends one batch, as before pooling."""
    returns: list[float] = []
    lengths: list[int] = []
    while True:
        batch = evaluate()
        returns += batch.returns
        lengths += batch.lengths
        pooled = Evaluation(tuple(returns), tuple(lengths))
        if window.position(pooled.mean) == "in" or len(returns) + len(batch.returns) > max_episodes:
            return pooled
        half = 2 * pooled.std / math.sqrt(len(returns))
        if pooled.mean + half < window.low or pooled.mean - half > window.high:
            return pooled


def near_window(quick: Evaluation, window: ExpertWindow) -> bool:
    """The quick evaluation's mean ± one standard error overlaps the window."""
    half = quick.std / math.sqrt(max(len(quick.returns), 1))
    return quick.mean + half >= window.low and quick.mean - half <= window.high


@dataclass(frozen=True)
class SearchSettings:
    """How densely to evaluate and how often to write a disk snapshot."""

    eval_every: int  #: steps between evaluations far below the window
    eval_near: int  #: ... within ``near`` of it
    eval_min: int  #: the densest, after jumps past the window
    near: float = 0.2  #: normalised distance below c that counts as near
    eval_episodes: int = 30
    final_episodes: int = 100
    #: a confirmation in the window is checked once more on this many fresh episodes (0: not)
    holdout_episodes: int = 400
    confirm_max: int = 400  #: fresh episodes one confirmation pools at most
    snapshot_every: int = 25_000  #: path steps between disk snapshots (also every 10 minutes)
    snapshot_seconds: float = 600.0
    spend_factor: float = 3.0  #: give up after this many budgets of steps spent

    @classmethod
    def for_recipe(cls, recipe: Recipe, *, rollout: int, eval_every: int | None, eval_episodes: int,
                   final_episodes: int, snapshot_every: int | None, holdout_episodes: int = 400) -> SearchSettings:
        if recipe.off_policy:
            base, near, low = eval_every or 2000, min(eval_every or 1000, 1000), 250
        else:
            # far below: every 4th update, at least 2,048 steps (30 evaluation episodes of 1,000
            # steps cost 15x an update of 2,048: Ant's expert trained at 70 steps/s evaluating each)
            base, near, low = eval_every or max(4 * rollout, 2048), rollout, rollout
        return cls(
            eval_every=base, eval_near=min(near, base), eval_min=min(low, near, base), eval_episodes=eval_episodes,
            final_episodes=final_episodes, holdout_episodes=holdout_episodes,
            snapshot_every=snapshot_every or max(5_000, min(25_000, recipe.budget // 20)),
        )
