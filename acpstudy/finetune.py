"""Fine-tuning with Stable-Baselines3 PPO until the target return (paper, Evaluation).

PPO is SB3's. :class:`FineTunePPO` subclasses it only to add two seams: a hook after each update
(evaluation, the PIRL freeze schedule, progress) and a stop *before* the next rollout once the
target is reached, so that no environment step is taken that the result does not count.

* The policy is evaluated on the pretrained weights (step 0), then after the first update at or
  past every ``eval.every`` training steps, over ``eval.episodes`` episodes at once
  (:class:`~acpstudy.evaluation.VectorEvaluator`). ``n_fine`` is the training step count at the
  first evaluation whose mean return reaches ``G_tar``; evaluation steps are counted apart.
* PIRL: the actor (mean and log-std) stays frozen until the value loss converges, i.e. its
  relative change between two consecutive updates falls under ``pirl_threshold`` (10%); those
  steps are ``n_fro``. The actor does not change while frozen, so no evaluation runs then.
* ACP with the residual architecture: the actor backbone stays frozen throughout.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from .config import EvalConfig, PPOConfig, check_fraction, check_positive_int
from .errors import ConfigError
from .evaluation import Evaluation, VectorEvaluator, policy_actor
from .normalization import Normalizer
from .policies import actor_parameters, backbone_parameters, set_trainable

__all__ = ["CurvePoint", "FineTuneConfig", "FineTunePPO", "FineTuneResult", "fine_tune"]

log = logging.getLogger(__name__)

#: Called after every evaluation with (training steps, mean return); may raise to stop the run
#: (Optuna's ``TrialPruned``).
Reporter = Callable[[int, float], None]


@dataclass(frozen=True)
class FineTuneConfig:
    """Budget, target and schedule of one fine-tuning run."""

    target: float
    budget: int = 1_000_000
    eval: EvalConfig = field(default_factory=EvalConfig)
    pirl: bool = False  #: freeze the actor until the value loss converges
    pirl_threshold: float = 0.1
    freeze_backbone: bool = False  #: residual architecture: keep the actor backbone frozen

    def __post_init__(self) -> None:
        if not math.isfinite(self.target):
            raise ConfigError(f"target return must be finite, got {self.target!r}")
        check_positive_int("budget", self.budget)
        check_fraction("pirl_threshold", self.pirl_threshold, high=10.0)


@dataclass(frozen=True)
class CurvePoint:
    """One evaluation: training steps so far, mean and std of the episode returns."""

    steps: int
    mean: float
    std: float
    eval_steps: int = 0  #: environment steps this evaluation took


@dataclass(frozen=True)
class FineTuneResult:
    n_fro: int  #: steps with the actor frozen (PIRL), else 0
    n_fine: int  #: training steps after that, up to the evaluation that reached G_tar (or all)
    reached: bool
    final_return: float  #: mean return of the last evaluation
    eval_steps: int  #: environment steps spent in evaluations (not part of n_tot)
    curve: tuple[CurvePoint, ...]
    value_losses: tuple[float, ...]
    updates: int
    wall_seconds: float
    eval_seconds: float


class FineTunePPO(PPO):
    """SB3 PPO plus an after-update hook and a stop before the next rollout."""

    after_update: Callable[[FineTunePPO], None] | None = None
    stop_requested: bool = False

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> bool:
        if self.stop_requested:
            return False
        return super().collect_rollouts(*args, **kwargs)

    def train(self) -> None:
        super().train()
        if self.after_update is not None:
            self.after_update(self)


class _Schedule:
    """Evaluations, the PIRL freeze and the stop rule, driven from PPO's after-update hook."""

    def __init__(
        self,
        model: FineTunePPO,
        policy: ActorCriticPolicy,
        cfg: FineTuneConfig,
        evaluator: VectorEvaluator,
        normalizer: Normalizer,
        reporter: Reporter | None,
        bar: Any,
    ) -> None:
        self.model, self.cfg, self.evaluator, self.reporter, self.bar = model, cfg, evaluator, reporter, bar
        self.actor = policy_actor(policy, normalizer, deterministic=cfg.eval.deterministic)
        self.pirl_params = [*actor_parameters(policy), policy.log_std]
        self.frozen = False
        self.n_fro = 0
        self.next_eval = cfg.eval.every
        self.curve: list[CurvePoint] = []
        self.eval_steps = 0
        self.eval_seconds = 0.0
        self.value_losses: list[float] = []
        self.reached_at: int | None = None
        self.updates = 0

    def evaluate(self, steps: int) -> Evaluation:
        t0 = time.perf_counter()
        ev = self.evaluator.evaluate(self.actor)
        self.eval_seconds += time.perf_counter() - t0
        self.eval_steps += ev.steps
        self.curve.append(CurvePoint(steps, ev.mean, ev.std, ev.steps))
        if self.bar is not None:
            self.bar.set_postfix(ret=f"{ev.mean:.4g}", target=f"{self.cfg.target:.4g}")
        if ev.mean >= self.cfg.target and self.reached_at is None:
            self.reached_at = steps
            self.model.stop_requested = True
        if self.reporter is not None:
            self.reporter(steps, ev.mean)
        return ev

    def freeze_actor(self) -> None:
        self.frozen = True
        set_trainable(self.pirl_params, False)

    def after_update(self, model: FineTunePPO) -> None:
        steps = int(model.num_timesteps)
        self.updates += 1
        if self.bar is not None:
            self.bar.update(steps - self.bar.n)
        loss = model.logger.name_to_value.get("train/value_loss")
        if loss is not None:
            self.value_losses.append(float(loss))
        if self.frozen:
            if len(self.value_losses) >= 2 and _converged(
                self.value_losses[-2], self.value_losses[-1], self.cfg.pirl_threshold
            ):
                self.frozen = False
                self.n_fro = steps
                set_trainable(self.pirl_params, True)
                # The backbone of a residual actor stays frozen even after PIRL's phase.
                if self.cfg.freeze_backbone:
                    set_trainable(backbone_parameters(model.policy), False)
                log.debug("PIRL: value loss converged after %d steps; actor unfrozen", steps)
            elif steps < self.cfg.budget:
                return  # the actor is unchanged: nothing new to evaluate
        if steps >= self.next_eval or steps >= self.cfg.budget:
            self.next_eval = (steps // self.cfg.eval.every + 1) * self.cfg.eval.every
            self.evaluate(steps)


def _converged(previous: float, current: float, threshold: float) -> bool:
    if previous == 0.0:
        return current == 0.0
    return abs(current - previous) / abs(previous) < threshold


def fine_tune(
    policy: ActorCriticPolicy,
    policy_kwargs: dict[str, Any],
    venv: VecEnv,
    ppo: PPOConfig,
    cfg: FineTuneConfig,
    evaluator: VectorEvaluator,
    *,
    seed: int,
    reporter: Reporter | None = None,
    progress: bool = False,
) -> tuple[FineTuneResult, FineTunePPO]:
    """Fine-tune ``policy`` (its weights are copied into SB3's PPO) on ``venv`` until ``cfg.target``.

    ``venv`` carries the normalisation (``VecNormalize``) fine-tuning uses; evaluation normalises
    observations with its current statistics. Returns the result and the trained model.
    """
    start = time.perf_counter()
    model = FineTunePPO(
        type(policy), venv, seed=seed, verbose=0, device="cpu", policy_kwargs=policy_kwargs, **ppo.ppo_kwargs()
    )
    model.policy.load_state_dict(policy.state_dict(), strict=True)
    obs_rms = venv.obs_rms if isinstance(venv, VecNormalize) and venv.norm_obs else None
    if isinstance(obs_rms, dict):  # pragma: no cover - dict observations are flattened before PPO
        raise TypeError("fine-tuning expects flattened (Box) observations")
    # The live statistics object: with frozen statistics it never changes, otherwise evaluation
    # sees what training currently normalises with.
    normalizer = Normalizer(obs_rms=obs_rms)
    bar = _progress_bar(progress, cfg.budget)
    schedule = _Schedule(model, model.policy, cfg, evaluator, normalizer, reporter, bar)
    if cfg.freeze_backbone:
        set_trainable(backbone_parameters(model.policy), False)
    try:
        schedule.evaluate(0)
        if schedule.reached_at is None:
            if cfg.pirl:
                schedule.freeze_actor()
            model.after_update = schedule.after_update
            model.learn(total_timesteps=cfg.budget)
            if schedule.frozen:  # the value loss never converged within the budget
                schedule.n_fro = int(model.num_timesteps)
    finally:
        if bar is not None:
            bar.close()
    steps = int(model.num_timesteps)
    reached = schedule.reached_at is not None
    total = schedule.reached_at if schedule.reached_at is not None else steps
    n_fro = min(schedule.n_fro, total)
    result = FineTuneResult(
        n_fro=n_fro,
        n_fine=total - n_fro,
        reached=reached,
        final_return=schedule.curve[-1].mean,
        eval_steps=schedule.eval_steps,
        curve=tuple(schedule.curve),
        value_losses=tuple(schedule.value_losses),
        updates=schedule.updates,
        wall_seconds=time.perf_counter() - start,
        eval_seconds=schedule.eval_seconds,
    )
    return result, model


def _progress_bar(enabled: bool, total: int) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="fine-tune", unit="step", dynamic_ncols=True, leave=False)
