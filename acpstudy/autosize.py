"""``n_exp`` and ``n_rol`` chosen by the pipeline: collect until more data stops improving the fit.

The paper leaves open how much expert or rollout data ACP needs ("there is no clear method to
determine the required amount of expert or rollout data"). The rule here is progressive
sampling with a paired held-out test. Round ``k`` grows the data to ``s_k`` steps (``s_1`` the
start, ``s_{k+1} = growth * s_k``, :meth:`~acpstudy.auto_config.AutoConfig.sizes`). Then the fit on
the first ``s_{k-1}`` steps and the fit one round earlier, on the first ``s_{k-2}``, are both
scored on the steps of round ``k``, which neither has seen (a round without two fits before it,
the first two among them, is not judged):

    improvement_k = 1 - L(fit on s_{k-1}) / L(fit on s_{k-2})

Once it is below ``tolerance`` for ``patience`` rounds in a row, the last round's data no longer
made a better fit, and collection stops with everything collected so far: ``s_k`` steps, every
one counted in ``n_exp`` or ``n_rol``. The data is then exactly that of a run with the size fixed
at ``s_k`` (:mod:`acpstudy.streams`), and the pipeline goes on as that run would.

* ``n_exp``: the fit is BC as the pipeline does it (so through the BC cache); the loss BC's own
  (squared error of the action mean, or the smoothed cross-entropy) on the round's expert steps.
* ``n_rol``: the fit is critic pretraining on the targets of the first ``s`` steps (held-out
  early stopping included); the loss its squared error, in raw-return units (the predictions
  divided by the reward scale, which the fits' own return statistics set), on the round's steps
  that are targets. A round whose steps hold no target yet (tails too short) is not judged.
  Before any rollout, the BC policy is evaluated once (the step-0 evaluation, whose steps are
  not counted as every evaluation's): if it already reaches ``G_tar``, no rollout can lower
  ``n_tot`` and none is made (``auto.skip_if_reached``).

Steps of a round that shares an episode with the round before are not independent of the fit's
data; rounds of at least one episode keep that small. Every round is recorded
(:class:`AutoReport`, ``PipelineResult.auto``).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import numpy as np
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd

from .auto_config import AutoConfig
from .bc_cache import cached_behavioural_cloning
from .config import BCConfig, CriticConfig, PPOConfig
from .data import Trajectories
from .evaluation import VectorEvaluator, policy_actor
from .normalization import Normalizer, observation_statistics, rollout_normalizer
from .pretraining import bc_loss, critic_loss, critic_targets, pretrain_critic
from .streams import TrajectoryStream
from .tasks import TaskSpec

__all__ = ["AUTO", "AutoReport", "AutoRound", "auto_demonstrations", "auto_rollouts", "is_auto"]

AUTO = "auto"
M = TypeVar("M")


def is_auto(value: object) -> bool:
    return isinstance(value, str) and value == AUTO


@dataclass(frozen=True)
class AutoRound:
    """One round: the data size after it and the two fits' losses on its new steps."""

    steps: int
    scored: int  #: samples of the round the fits were scored on (0: the round was not judged)
    loss_before: float | None  #: of the fit one round earlier
    loss_after: float | None  #: of the fit on all data before this round
    improvement: float | None  #: 1 - loss_after / loss_before


@dataclass(frozen=True)
class AutoReport:
    """How an automatic size was chosen."""

    kind: str  #: "n_exp" or "n_rol"
    chosen: int  #: steps collected (all of them counted)
    stopped: str  #: "converged", "max" (the cap), "exhausted" (given data ran out), "reached" (no rollout needed)
    rounds: tuple[AutoRound, ...]
    fits: int  #: fits made to decide (the pipeline's own fit on the chosen data comes after)
    wall_seconds: float
    config: dict[str, Any]
    start: int = 0  #: the first round's size (auto.exp_start, or the task's T when that is None)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _grow(
    sizes: list[int],
    extend: Callable[[int], Trajectories],
    fit: Callable[[Trajectories], M | None],
    score: Callable[[M, Trajectories, int], tuple[float, int] | None],
    cfg: AutoConfig,
) -> tuple[Trajectories, list[AutoRound], str, int]:
    """The progressive-sampling loop of the module docstring: (data, rounds, why it stopped, fits).

    ``fit`` returns None where the data holds nothing to fit; a round is judged only when both
    fits exist (two fitted models, never a fit against the untrained network: on a few hundred
    steps a fit can lose to a network that outputs zero and would stop the search at once).
    """
    data = extend(sizes[0])
    older: M | None = None
    newer: M | None = None
    rounds: list[AutoRound] = []
    stale = fits = 0
    for size in sizes[1:]:
        older, newer = newer, fit(data)
        fits += newer is not None
        before = len(data)
        data = extend(size)
        if len(data) == before:
            return data, rounds, "exhausted", fits
        after = score(newer, data, before) if newer is not None else None
        prior = score(older, data, before) if older is not None else None
        if after is None or prior is None:
            rounds.append(AutoRound(len(data), 0, None, None, None))
            continue
        improvement = 1.0 - after[0] / prior[0] if prior[0] > 0 else 0.0
        rounds.append(AutoRound(len(data), after[1], prior[0], after[0], improvement))
        stale = stale + 1 if improvement < cfg.tolerance else 0
        if stale >= cfg.patience:
            return data, rounds, "converged", fits
    return data, rounds, "max", fits


def _report(kind: str, data: Trajectories, rounds: list[AutoRound], stopped: str, fits: int,
            t0: float, cfg: AutoConfig, start: int) -> AutoReport:
    return AutoReport(kind, len(data), stopped, tuple(rounds), fits, time.perf_counter() - t0, asdict(cfg), start)


def auto_demonstrations(
    source: TrajectoryStream | Trajectories,
    policy: ActorCriticPolicy,
    *,
    bc: BCConfig,
    normalize_obs: bool,
    min_std: float,
    cfg: AutoConfig,
    seed: int,
    cache_dir: Any,
    time_limit: int,
) -> tuple[Trajectories, AutoReport]:
    """``D_exp`` of automatic size from an expert's stream (or the head of given demonstrations).

    ``policy`` is the freshly built (untrained) policy; BC fits run on copies of it, each as the
    pipeline would fit it with the data at hand (its own observation statistics), so through the
    BC cache a later run with the chosen ``n_exp`` reuses them.
    """
    t0 = time.perf_counter()

    def extend(n: int) -> Trajectories:
        if isinstance(source, Trajectories):
            return source.head(min(n, len(source)))
        source.extend(n)
        return source.snapshot()

    def normalizer(demos: Trajectories) -> Normalizer:
        stats = observation_statistics(demos.observations, min_std=min_std) if normalize_obs else None
        return Normalizer(obs_rms=stats)

    def fit(demos: Trajectories) -> tuple[ActorCriticPolicy, Normalizer]:
        twin, norm = copy.deepcopy(policy), normalizer(demos)
        cached_behavioural_cloning(twin, demos, norm, bc, seed=seed, cache_dir=cache_dir)
        return twin, norm

    def score(model: tuple[ActorCriticPolicy, Normalizer], demos: Trajectories, start: int) -> tuple[float, int]:
        obs, act = demos.observations[start:], demos.actions[start:]
        return bc_loss(model[0], obs, act, model[1], bc), len(obs)

    sizes = cfg.sizes("exp", time_limit=time_limit)
    data, rounds, stopped, fits = _grow(sizes, extend, fit, score, cfg)
    return data, _report("n_exp", data, rounds, stopped, fits, t0, cfg, sizes[0])


def auto_rollouts(
    stream: TrajectoryStream,
    policy: ActorCriticPolicy,
    task: TaskSpec,
    *,
    obs_rms: RunningMeanStd | None,
    ppo: PPOConfig,
    critic: CriticConfig,
    min_tail: int,
    cfg: AutoConfig,
    seed: int,
    reached: Callable[[], bool] | None = None,
) -> tuple[Trajectories | None, AutoReport]:
    """``D_rol`` of automatic size from the BC policy's ``stream`` (None: no rollout needed).

    ``reached()`` evaluates the BC policy against ``G_tar`` (see :func:`bc_reaches`); with
    ``auto.skip_if_reached`` a True answer means no rollout at all.
    """
    t0 = time.perf_counter()
    if cfg.skip_if_reached and reached is not None and reached():
        return None, AutoReport("n_rol", 0, "reached", (), 0, time.perf_counter() - t0, asdict(cfg))

    def normalizer(rollouts: Trajectories) -> Normalizer:
        return rollout_normalizer(rollouts, obs_rms, ppo, time_limit=task.time_limit)

    def targets(rollouts: Trajectories, norm: Normalizer) -> Any:
        return critic_targets(rollouts, gamma=ppo.gamma, time_limit=task.time_limit, normalizer=norm,
                              min_tail=min_tail)

    def extend(n: int) -> Trajectories:
        stream.extend(n)
        return stream.snapshot(requested_steps=n, whole_episodes=False)

    def fit(rollouts: Trajectories) -> tuple[ActorCriticPolicy, Normalizer] | None:
        twin, norm = copy.deepcopy(policy), normalizer(rollouts)
        data = targets(rollouts, norm)
        if not len(data):  # nothing to fit yet (every tail too short)
            return None
        pretrain_critic(twin, data, norm, critic, seed=seed)
        return twin, norm

    def score(model: tuple[ActorCriticPolicy, Normalizer], rollouts: Trajectories, start: int) -> Any:
        twin, norm = model
        data = targets(rollouts, norm)
        assert data.steps is not None
        fresh = data.subset(data.steps >= start)
        if not len(fresh):
            return None
        return critic_loss(twin, fresh, norm) / norm.reward_scale**2, len(fresh)

    sizes = cfg.sizes("rol", time_limit=task.time_limit)
    data, rounds, stopped, fits = _grow(sizes, extend, fit, score, cfg)
    return data, _report("n_rol", data, rounds, stopped, fits, t0, cfg, sizes[0])


def bc_reaches(policy: ActorCriticPolicy, task: TaskSpec, obs_rms: RunningMeanStd | None, *, episodes: int,
               deterministic: bool, seed: int) -> tuple[bool, int]:
    """Whether the BC policy's evaluation (as fine-tuning's step-0 one: same seed, same episodes)
    reaches ``G_tar``, and the evaluation steps it took."""
    assert task.target_return is not None
    with VectorEvaluator(task.env_id, n_episodes=episodes, seed=seed) as evaluator:
        ev = evaluator.evaluate(policy_actor(policy, Normalizer(obs_rms=obs_rms), deterministic=deterministic))
    return bool(np.mean(ev.returns) >= task.target_return), ev.steps
