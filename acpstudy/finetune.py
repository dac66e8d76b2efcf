"""Fine-tuning with Stable-Baselines3 PPO until the target return (paper, Evaluation).

PPO is SB3's. :class:`FineTunePPO` subclasses it only to add three seams: a hook after each
update (evaluation, the freeze schedule, progress), a stop *before* the next rollout once the
target is reached, so that no environment step is taken that the result does not count, and a
per-parameter-group learning rate (the actor's may differ from the critic's and warm up).

* The policy is evaluated on the pretrained weights (step 0), then after every update while the
  actor has trained for at most ``eval.dense_until`` steps, then after the first update past every
  ``eval.every`` training steps (``eval.far_every`` after a mean below ``eval.far_at``), over
  ``eval.episodes`` episodes at once (:class:`~acpstudy.evaluation.VectorEvaluator`). ``n_fine`` is
  the training step count at the first evaluation whose mean return reaches ``G_tar`` (with
  ``eval.confirm`` = k, whose pooled mean with k fresh batches does); evaluation steps apart.
* Frozen phase (``n_fro``): the actor (mean and log-std) stays frozen while the critic adapts,
  for PIRL until the value loss converges (:func:`value_loss_converged`), and for any method for
  at least ``guard.actor_frozen_updates`` updates. The actor does not change while frozen, so
  no evaluation runs then.
* Guards (:class:`~acpstudy.config.GuardConfig`): SB3's ``target_kl`` and
  ``normalize_advantage``, the actor's learning rate scaled and warmed up, a fixed log-std.
* ACP with the residual architecture: the actor backbone stays frozen throughout and, under
  running statistics, sees observations normalised with the demonstrations' (``backbone_obs_rms``);
  or the whole actor does, of any pretrained method (``actor_obs_rms``), the critic seeing PPO's.

PIRL's convergence rule (a moving average of the value losses): :mod:`acpstudy.pirl`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from . import checkpoints as ckpt
from .config import EvalConfig, GuardConfig, PPOConfig, check_fraction, check_positive_int
from .errors import ConfigError
from .evaluation import Evaluation, VectorEvaluator, policy_actor
from .formatting import progress_bar
from .normalization import Normalizer, renormalisation
from .pirl import value_loss_converged
from .policies import (
    actor_parameters,
    backbone_parameters,
    grouped_optimizer,
    log_std_parameters,
    set_actor_input,
    set_backbone_input,
    set_trainable,
)
from .results import CurvePoint, UpdateStats

__all__ = ["CurvePoint", "FineTuneConfig", "FineTunePPO", "FineTuneResult", "UpdateStats", "fine_tune",
           "value_loss_converged"]

log = logging.getLogger(__name__)

#: Called after every evaluation with (training steps, mean return); may raise to stop the run
#: (Optuna's ``TrialPruned``).
Reporter = Callable[[int, float], None]

#: Per-update statistics are kept for this many first updates (the phase the guards act on).
EARLY_UPDATES = 64


@dataclass(frozen=True)
class FineTuneConfig:
    """Budget, target, evaluation, freeze schedule and guards of one fine-tuning run."""

    target: float
    budget: int = 1_000_000
    eval: EvalConfig = field(default_factory=EvalConfig)
    pirl: bool = False  #: freeze the actor until the value loss converges
    pirl_threshold: float = 0.1
    pirl_window: int = 3  #: moving average of this many value losses
    pirl_patience: int = 3  #: consecutive updates the criterion must hold
    freeze_backbone: bool = False  #: residual architecture: keep the actor backbone frozen
    #: the statistics the frozen backbone learned on, kept for it while fine-tuning's move (None: it sees PPO's)
    backbone_obs_rms: RunningMeanStd | None = None
    #: the same for the whole actor (its policy built with ``fixed_actor_input``; None: it sees PPO's)
    actor_obs_rms: RunningMeanStd | None = None
    guard: GuardConfig = field(default_factory=GuardConfig.off)
    #: With ``eval.screen``: the mean return the screen's episodes must reach for the full
    #: evaluation (the pipelines set it from ``eval.screen_at`` and the task's trivial return).
    screen_threshold: float = -math.inf
    far_threshold: float = -math.inf  #: with ``eval.far_every``: the mean below which evaluations are far apart

    def __post_init__(self) -> None:
        if not math.isfinite(self.target):
            raise ConfigError(f"target return must be finite, got {self.target!r}")
        check_positive_int("budget", self.budget)
        check_fraction("pirl_threshold", self.pirl_threshold, high=10.0)
        check_positive_int("pirl_window", self.pirl_window)
        check_positive_int("pirl_patience", self.pirl_patience)


@dataclass(frozen=True)
class FineTuneResult:
    n_fro: int  #: steps with the actor frozen (PIRL, guard.actor_frozen_updates), else 0
    n_fine: int  #: training steps after that, up to the evaluation that reached G_tar (or all)
    reached: bool
    final_return: float  #: mean return of the last evaluation
    eval_steps: int  #: environment steps spent in evaluations (not part of n_tot)
    curve: tuple[CurvePoint, ...]
    value_losses: tuple[float, ...]
    updates: int
    wall_seconds: float
    eval_seconds: float
    early_updates: tuple[UpdateStats, ...] = ()  #: the first EARLY_UPDATES updates
    resumed_at: tuple[int, ...] = ()  #: training steps of the checkpoints this run resumed from


class FineTunePPO(PPO):
    """SB3 PPO plus an after-update hook, a stop before the next rollout and an actor
    learning-rate factor (applied to the optimizer's ``"actor"`` parameter group)."""

    after_update: Callable[[FineTunePPO], None] | None = None
    stop_requested: bool = False
    actor_lr_factor: float = 1.0

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> bool:
        if self.stop_requested:
            return False
        return super().collect_rollouts(*args, **kwargs)

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        super()._update_learning_rate(optimizers)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in optimizer.param_groups:
                if group.get("name") == "actor":
                    group["lr"] *= self.actor_lr_factor
                    self.logger.record("train/actor_learning_rate", group["lr"])

    def train(self) -> None:
        super().train()
        if self.after_update is not None:
            self.after_update(self)


class _Schedule:
    """Evaluations, the frozen phase, the actor's learning rate and the stop rule, driven from
    PPO's after-update hook."""

    def __init__(
        self,
        model: FineTunePPO,
        cfg: FineTuneConfig,
        evaluator: VectorEvaluator,
        normalizer: Normalizer,
        reporter: Reporter | None,
        bar: Any,
    ) -> None:
        self.model, self.cfg, self.evaluator, self.reporter, self.bar = model, cfg, evaluator, reporter, bar
        self.normalizer = normalizer
        policy = model.policy
        self.actor = policy_actor(policy, normalizer, deterministic=cfg.eval.deterministic)
        self.actor_params = [*actor_parameters(policy), *log_std_parameters(policy)]
        self.frozen, self.n_fro = False, 0
        self.trainable_since = 0  #: training steps at which the actor became trainable
        self.actor_updates = 0  #: updates that trained the actor
        self.next_eval = cfg.eval.every
        self.curve: list[CurvePoint] = []
        self.eval_steps = 0
        self.eval_seconds = 0.0
        self.value_losses: list[float] = []
        self.early: list[UpdateStats] = []
        self.reached_at: int | None = None
        self.updates = 0
        self._n_updates_before = 0
        self.checkpointing: ckpt.Checkpointing | None = None
        self.resumed_at: list[int] = []
        self.wall_before = 0.0  #: seconds the runs before the last resume took
        self.started = time.perf_counter()
        self._saved = time.monotonic()

    # Checkpoints (acpstudy.checkpoints): what a stopped run needs to continue from this schedule.
    FIELDS = ("frozen", "n_fro", "trainable_since", "actor_updates", "next_eval", "eval_steps", "eval_seconds",
              "value_losses", "updates", "_n_updates_before")

    def save_checkpoint(self) -> None:
        assert self.checkpointing is not None
        self.checkpointing.save(*ckpt.capture(self))
        self._saved = time.monotonic()

    def restore(self, state: dict[str, Any], tensors: dict[str, Any]) -> None:
        ckpt.restore(self, state, tensors, CurvePoint, UpdateStats)
        self._fix_fixed_inputs()  # from the statistics restored: those the saved update set it from
        self._apply_trainable()
        self.model.actor_lr_factor = self.cfg.guard.actor_lr_factor(self.actor_updates + 1)
        if self.bar is not None:
            self.bar.update(int(self.model.num_timesteps))

    def evaluate(self, steps: int, *, full: bool = False) -> Evaluation:
        """Evaluate the actor after ``steps`` training steps: screened (``eval.screen``) unless
        ``full``; G_tar is judged only on a full evaluation."""
        t0 = time.perf_counter()
        screen = 0 if full else self.cfg.eval.screen
        ev = self.evaluator.evaluate(self.actor, screen=screen, threshold=self.cfg.screen_threshold,
                                     target=self.cfg.target, z=self.cfg.eval.screen_z)
        candidate = not ev.screened and ev.mean >= self.cfg.target and self.reached_at is None
        pooled = (self.evaluator.confirm(self.actor, ev, self.cfg.eval.confirm)
                  if candidate and self.cfg.eval.confirm else None)
        spent = ev.steps if pooled is None else pooled.steps
        self.eval_seconds += time.perf_counter() - t0
        self.eval_steps += spent
        self.curve.append(CurvePoint(steps, ev.mean, ev.std, spent, ev.screened,
                                     None if pooled is None else pooled.mean))
        if self.bar is not None:
            self.bar.set_postfix(ret=f"{ev.mean:.4g}", target=f"{self.cfg.target:.4g}")
        if candidate and (pooled is None or pooled.mean >= self.cfg.target):
            self.reached_at = steps
            self.model.stop_requested = True
        if self.reporter is not None:
            self.reporter(steps, ev.mean)
        return ev

    def start(self) -> None:
        """Before the first update: the frozen phase, if any, and the first update's actor rate."""
        self.frozen = self.cfg.pirl or self.cfg.guard.actor_frozen_updates > 0
        self._apply_trainable()
        self.model.actor_lr_factor = self.cfg.guard.actor_lr_factor(1)

    def _apply_trainable(self) -> None:
        set_trainable(self.actor_params, not self.frozen)
        # The backbone of a residual actor stays frozen even after a frozen phase, and a fixed
        # log-std stays fixed.
        if self.cfg.freeze_backbone:
            set_trainable(backbone_parameters(self.model.policy), False)
        if not self.cfg.guard.log_std_trainable:
            set_trainable(log_std_parameters(self.model.policy), False)

    def _fix_fixed_inputs(self) -> None:
        """Renormalise the backbone's input with ``cfg.backbone_obs_rms`` and the actor's with
        ``cfg.actor_obs_rms``, from the statistics PPO normalises with now. Set once per update, so
        a rollout and the update on it agree."""
        current = self.normalizer.obs_rms
        for fixed, set_input in ((self.cfg.backbone_obs_rms, set_backbone_input),
                                 (self.cfg.actor_obs_rms, set_actor_input)):
            if fixed is not None and current is not None:
                set_input(self.model.policy, *renormalisation(current, fixed), clip=self.normalizer.clip_obs)

    def _frozen_phase_over(self) -> bool:
        if self.updates < self.cfg.guard.actor_frozen_updates:
            return False
        if not self.cfg.pirl:
            return True
        return value_loss_converged(
            self.value_losses,
            threshold=self.cfg.pirl_threshold,
            window=self.cfg.pirl_window,
            patience=self.cfg.pirl_patience,
        )

    def _record(self, model: FineTunePPO, steps: int, actor_trained: bool) -> None:
        values = model.logger.name_to_value
        loss = values.get("train/value_loss")
        if loss is not None:
            self.value_losses.append(float(loss))
        epochs = int(model._n_updates) - self._n_updates_before
        self._n_updates_before = int(model._n_updates)
        if len(self.early) < EARLY_UPDATES:
            self.early.append(
                UpdateStats(
                    steps=steps,
                    value_loss=float(values.get("train/value_loss", math.nan)),
                    explained_variance=float(values.get("train/explained_variance", math.nan)),
                    approx_kl=float(values.get("train/approx_kl", math.nan)),
                    epochs=epochs,
                    actor_trainable=actor_trained,
                    actor_learning_rate=float(values.get("train/actor_learning_rate", math.nan))
                    if actor_trained
                    else 0.0,
                )
            )

    def after_update(self, model: FineTunePPO) -> None:
        steps = int(model.num_timesteps)
        self.updates += 1
        self._fix_fixed_inputs()
        actor_trained = not self.frozen
        if self.bar is not None:
            self.bar.update(steps - self.bar.n)
        self._record(model, steps, actor_trained)
        if actor_trained:
            self.actor_updates += 1
        elif self._frozen_phase_over():
            self.frozen = False
            self.n_fro = steps
            self.trainable_since = steps
            self._apply_trainable()
            log.debug("actor unfrozen after %d steps (%d updates)", steps, self.updates)
        model.actor_lr_factor = self.cfg.guard.actor_lr_factor(self.actor_updates + 1)
        if not actor_trained and steps < self.cfg.budget:
            self._maybe_checkpoint(steps)
            return  # the actor is unchanged: nothing new to evaluate
        dense = steps - self.trainable_since <= self.cfg.eval.dense_until
        if dense or steps >= self.next_eval or steps >= self.cfg.budget:
            far = self.evaluate(steps, full=steps >= self.cfg.budget).mean < self.cfg.far_threshold
            every = self.cfg.eval.far_every if far else self.cfg.eval.every  # far_threshold is -inf while off
            self.next_eval = (steps // every + 1) * every
        self._maybe_checkpoint(steps)

    def _maybe_checkpoint(self, steps: int) -> None:
        c = self.checkpointing
        if c is None or self.reached_at is not None or steps >= self.cfg.budget:
            return
        if time.monotonic() - self._saved >= c.every_seconds:
            self.save_checkpoint()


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
    checkpointing: ckpt.Checkpointing | None = None,
) -> tuple[FineTuneResult, FineTunePPO]:
    """Fine-tune ``policy`` (its weights are copied into SB3's PPO) on ``venv`` until ``cfg.target``.

    ``venv`` carries the normalisation (``VecNormalize``) fine-tuning uses; evaluation normalises
    observations with its current statistics. Returns the result and the trained model.
    With ``checkpointing``, the run saves checkpoints there and continues from one it finds
    (:mod:`acpstudy.checkpoints`); the folder is removed once the run ends.
    """
    start = time.perf_counter()
    model = FineTunePPO(
        type(policy),
        venv,
        seed=seed,
        verbose=0,
        device="cpu",
        policy_kwargs=policy_kwargs,
        **ppo.ppo_kwargs(),
        **cfg.guard.ppo_kwargs(),
    )
    model.policy.load_state_dict(policy.state_dict(), strict=True)
    # Actor and critic in their own parameter groups, so that their learning rates can differ.
    model.policy.optimizer = grouped_optimizer(model.policy)
    obs_rms = venv.obs_rms if isinstance(venv, VecNormalize) and venv.norm_obs else None
    if isinstance(obs_rms, dict):  # pragma: no cover - dict observations are flattened before PPO
        raise TypeError("fine-tuning expects flattened (Box) observations")
    # The live statistics object: with frozen statistics it never changes, otherwise evaluation
    # sees what training currently normalises with.
    normalizer = Normalizer(obs_rms=obs_rms)
    bar = progress_bar(progress, cfg.budget, desc="fine-tune")
    schedule = _Schedule(model, cfg, evaluator, normalizer, reporter, bar)
    schedule.checkpointing = checkpointing
    saved = checkpointing.load() if checkpointing is not None and checkpointing.exists() else None
    try:
        if saved is not None:
            schedule.restore(*saved)
        else:
            schedule.evaluate(0, full=True)
        if schedule.reached_at is None:
            if saved is None:
                schedule.start()
            model.after_update = schedule.after_update
            done = int(model.num_timesteps)
            model.learn(total_timesteps=cfg.budget - done, reset_num_timesteps=saved is None)
            if schedule.frozen:  # the frozen phase outlasted the budget
                schedule.n_fro = int(model.num_timesteps)
    finally:
        if bar is not None:
            bar.close()
    if checkpointing is not None:
        checkpointing.remove()  # the run ended (a stop or a failure raises before this line)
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
        wall_seconds=schedule.wall_before + time.perf_counter() - start,
        eval_seconds=schedule.eval_seconds,
        early_updates=tuple(schedule.early),
        resumed_at=tuple(schedule.resumed_at),
    )
    return result, model
