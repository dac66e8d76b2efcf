"""Typed configuration values shared by the stages: PPO, pretraining, evaluation.

Every config is a frozen dataclass validated in ``__post_init__``; a bad value raises
:class:`~acpstudy.errors.ConfigError` naming the field, its value and the allowed range. The only
``dict[str, Any]`` built from them is the keyword set SB3 wants, made by one method each.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Any, Literal, TypeVar

from torch import nn

from .errors import ConfigError

__all__ = [
    "ACTIVATIONS",
    "BCConfig",
    "CriticConfig",
    "EvalConfig",
    "GuardConfig",
    "PPOConfig",
    "check_fraction",
    "check_positive",
    "check_positive_int",
    "replace",
]

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}

Schedule = Literal["constant", "linear"]
T = TypeVar("T")


def check_positive_int(name: str, value: int, *, minimum: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be a finite number {bound}, got {value!r}")


def check_fraction(name: str, value: float, *, low: float = 0.0, high: float = 1.0, closed_low: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value > high or value < low or (value == low and not closed_low):
        lo = "[" if closed_low else "("
        raise ConfigError(f"{name} must lie in {lo}{low}, {high}], got {value!r}")


def _check_arch(name: str, arch: tuple[int, ...]) -> None:
    if not isinstance(arch, tuple) or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in arch):
        raise ConfigError(f"{name} must be a tuple of positive layer widths, got {arch!r}")


def replace(config: T, **changes: Any) -> T:
    """``dataclasses.replace`` that re-runs validation (it does: ``__post_init__`` is called)."""
    return dataclasses.replace(config, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of Stable-Baselines3 PPO, the network and the observation normalisation.

    Defaults are SB3's; :func:`acpstudy.zoo.ppo_config` fills them from the RL Baselines3 Zoo.
    """

    learning_rate: float = 3e-4
    learning_rate_schedule: Schedule = "constant"
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    clip_range_schedule: Schedule = "constant"
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    n_envs: int = 1
    normalize_obs: bool = False
    normalize_reward: bool = False
    net_pi: tuple[int, ...] = (64, 64)
    net_vf: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = 0.0
    ortho_init: bool = True
    source: str = "stable-baselines3 defaults"

    def __post_init__(self) -> None:
        check_positive("ppo.learning_rate", self.learning_rate)
        check_positive_int("ppo.n_steps", self.n_steps, minimum=2)
        check_positive_int("ppo.batch_size", self.batch_size, minimum=2)
        check_positive_int("ppo.n_epochs", self.n_epochs)
        check_positive_int("ppo.n_envs", self.n_envs)
        check_fraction("ppo.gamma", self.gamma, high=1.0)
        check_fraction("ppo.gae_lambda", self.gae_lambda, closed_low=True)
        check_positive("ppo.clip_range", self.clip_range)
        check_positive("ppo.ent_coef", self.ent_coef, allow_zero=True)
        check_positive("ppo.vf_coef", self.vf_coef)
        check_positive("ppo.max_grad_norm", self.max_grad_norm)
        _check_arch("ppo.net_pi", self.net_pi)
        _check_arch("ppo.net_vf", self.net_vf)
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"ppo.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        for name in ("learning_rate_schedule", "clip_range_schedule"):
            if getattr(self, name) not in ("constant", "linear"):
                raise ConfigError(f"ppo.{name} must be 'constant' or 'linear', got {getattr(self, name)!r}")
        if not math.isfinite(self.log_std_init):
            raise ConfigError(f"ppo.log_std_init must be finite, got {self.log_std_init!r}")

    @property
    def rollout_size(self) -> int:
        """Environment steps PPO collects between two updates (``n_steps * n_envs``)."""
        return self.n_steps * self.n_envs

    def policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` for SB3's ``ActorCriticPolicy``."""
        return {
            "net_arch": {"pi": list(self.net_pi), "vf": list(self.net_vf)},
            "activation_fn": ACTIVATIONS[self.activation],
            "log_std_init": self.log_std_init,
            "ortho_init": self.ortho_init,
        }

    def ppo_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``stable_baselines3.PPO`` (without policy, env and seed)."""
        return {
            "learning_rate": _schedule(self.learning_rate, self.learning_rate_schedule),
            "n_steps": self.n_steps,
            # SB3 only warns when batch_size exceeds the rollout and then uses the whole rollout
            # (the zoo's InvertedPendulum entry asks for 64 of 32); do the same without the warning.
            "batch_size": min(self.batch_size, self.rollout_size),
            "n_epochs": self.n_epochs,
            "gamma": self.gamma,
            "gae_lambda": self.gae_lambda,
            "clip_range": _schedule(self.clip_range, self.clip_range_schedule),
            "ent_coef": self.ent_coef,
            "vf_coef": self.vf_coef,
            "max_grad_norm": self.max_grad_norm,
        }

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["net_pi"] = list(self.net_pi)
        d["net_vf"] = list(self.net_vf)
        return d


def _schedule(value: float, kind: Schedule) -> Any:
    if kind == "constant":
        return value
    # The zoo's ``lin_<x>``, as the zoo builds it: x * progress_remaining (1 -> 0 over training).
    from rl_zoo3.utils import linear_schedule

    return linear_schedule(value)


@dataclass(frozen=True)
class BCConfig:
    """Behavioural cloning of the actor (paper, Sec. Actor Pretraining)."""

    learning_rate: float = 1e-3
    epochs: int = 200
    batch_size: int = 64
    #: Gaussian log-std, fixed during BC and PPO's starting value afterwards (paper: e^-2).
    log_std: float = -2.0
    #: Discrete actions: label smoothing eps of the cross-entropy, what replaces the fixed log-std
    #: (the BC policy takes the expert's action with probability 1 - eps (K - 1) / K at best;
    #: see acpstudy.discrete). Unused for continuous actions.
    label_smoothing: float = 0.1

    def __post_init__(self) -> None:
        check_positive("bc.learning_rate", self.learning_rate)
        if not (math.isfinite(self.label_smoothing) and 0.0 <= self.label_smoothing < 1.0):
            raise ConfigError(f"bc.label_smoothing must lie in [0, 1), got {self.label_smoothing!r}")
        check_positive_int("bc.epochs", self.epochs)
        check_positive_int("bc.batch_size", self.batch_size)
        if not math.isfinite(self.log_std):
            raise ConfigError(f"bc.log_std must be finite, got {self.log_std!r}")


@dataclass(frozen=True)
class CriticConfig:
    """Critic regression onto Monte-Carlo returns of the rollouts (paper, Sec. Critic Pretraining).

    Whole rollout episodes (``validation_fraction`` of the targets, at least one episode) are
    held out; training stops once their loss has not improved for ``patience`` epochs and keeps
    the weights of the best epoch. A single episode is split in time instead (its last part held
    out). ``validation_fraction = 0`` trains on everything for ``epochs`` epochs (the paper).
    """

    learning_rate: float = 1e-3
    epochs: int = 100
    batch_size: int = 64
    validation_fraction: float = 0.2
    patience: int = 10  #: epochs without a better validation loss before stopping

    def __post_init__(self) -> None:
        check_positive("critic.learning_rate", self.learning_rate)
        check_positive_int("critic.epochs", self.epochs)
        check_positive_int("critic.batch_size", self.batch_size)
        check_fraction("critic.validation_fraction", self.validation_fraction, high=0.5, closed_low=True)
        check_positive_int("critic.patience", self.patience)


@dataclass(frozen=True)
class GuardConfig:
    """Fine-tuning guards: what keeps PPO from undoing a pretrained actor (issue 12).

    SB3 normalises advantages per minibatch, so a near-zero advantage signal from a well-fitted
    critic is blown up to unit scale, and Adam moves every actor weight by about one learning
    rate per gradient step whatever the critic says: with the zoo's from-scratch settings the
    pretrained InvertedDoublePendulum policy fell from ~9,200 to 623 within 1,408 steps. Each
    guard limits that first drift in its own way; all are off in :meth:`off` (plain SB3 PPO,
    which NP keeps), and the defaults are the ones measured best
    (``benchmarks/results/finetune_guards/``).

    The defaults here are all off (``GuardConfig() == GuardConfig.off()``); a task's measured
    guards are its ``TaskSpec.guard`` (``acpstudy/tasks.py``: the actor at 0.03x the critic's
    learning rate on InvertedDoublePendulum and Hopper, nothing elsewhere).
    """

    #: SB3 PPO's ``target_kl``: an update stops once the approximate KL to the rollout policy
    #: exceeds 1.5x this (None: no limit)
    target_kl: float | None = None
    #: the actor's learning rate rises linearly over the first ``lr_warmup`` updates (update u runs
    #: at u / lr_warmup of it); 0 or 1: no warm-up. The critic learns at the full rate throughout.
    lr_warmup: int = 0
    #: the actor's learning rate as a multiple of ``ppo.learning_rate`` (the critic's)
    actor_lr_scale: float = 1.0
    #: the actor (mean and log-std) stays frozen for the first k updates while the critic adapts
    #: (PIRL's idea with a fixed length; those steps are n_fro)
    actor_frozen_updates: int = 0
    #: SB3 PPO's ``normalize_advantage`` (per-minibatch advantage standardisation)
    normalize_advantage: bool = True
    #: whether PPO trains the Gaussian log-std; False keeps BC's e^-2 throughout
    log_std_trainable: bool = True

    def __post_init__(self) -> None:
        if self.target_kl is not None:
            check_positive("guard.target_kl", self.target_kl)
        check_positive_int("guard.lr_warmup", self.lr_warmup, minimum=0)
        check_fraction("guard.actor_lr_scale", self.actor_lr_scale, high=10.0)
        check_positive_int("guard.actor_frozen_updates", self.actor_frozen_updates, minimum=0)
        for name in ("normalize_advantage", "log_std_trainable"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"guard.{name} must be true or false, got {getattr(self, name)!r}")

    @classmethod
    def off(cls) -> GuardConfig:
        """No guard: SB3 PPO as the zoo configures it."""
        return cls(
            target_kl=None,
            lr_warmup=0,
            actor_lr_scale=1.0,
            actor_frozen_updates=0,
            normalize_advantage=True,
            log_std_trainable=True,
        )

    def changes(self) -> dict[str, Any]:
        """The guards this one switches on: its fields that differ from :meth:`off`."""
        off = dataclasses.asdict(GuardConfig.off())
        return {k: v for k, v in dataclasses.asdict(self).items() if v != off[k]}

    def actor_lr_factor(self, update: int) -> float:
        """The actor's learning rate in update ``update`` (1, 2, ...) relative to the critic's."""
        warm = 1.0 if self.lr_warmup <= 1 else min(1.0, update / self.lr_warmup)
        return self.actor_lr_scale * warm

    def ppo_kwargs(self) -> dict[str, Any]:
        """The guards SB3's PPO takes as keyword arguments; the others act through
        :class:`~acpstudy.finetune.FineTunePPO`."""
        return {"target_kl": self.target_kl, "normalize_advantage": self.normalize_advantage}


@dataclass(frozen=True)
class EvalConfig:
    """How fine-tuning is evaluated: ``episodes`` episodes at once, after every update while the
    actor has trained for at most ``dense_until`` steps, then every ``every`` training steps.

    Dense early evaluation removes the floor a sparse grid puts under n_fine: a pretrained policy
    that reaches G_tar after its first updates is seen there, not only at step ``every``.
    """

    every: int = 1000
    episodes: int = 30
    deterministic: bool = True
    dense_until: int = 1000  #: 0: no dense phase
    #: Screened evaluations (0: off): the first ``screen`` episodes run first, and the other
    #: ``episodes - screen`` only if their mean reaches the normalised return ``screen_at``,
    #: ``(R - R_0) / (G_tar - R_0)`` with R_0 the task's trivial return. The step-0 evaluation and
    #: the last one always run in full, and G_tar is only ever judged on all ``episodes``.
    screen: int = 0
    screen_at: float = 0.8
    #: With ``eval.screen``, a test as well (0: off): the full evaluation runs only if G_tar lies
    #: within ``screen_z`` standard errors above the screen's mean (``mean + z s / sqrt(screen)``,
    #: s the screen's sample standard deviation), so a policy hovering below G_tar with a tight
    #: spread is not evaluated in full at every point.
    screen_z: float = 0.0
    #: Confirmed crossings (0: off): a full evaluation at or above G_tar counts only if its mean
    #: pooled with ``confirm`` fresh batches of ``episodes`` episodes is still at or above it
    #: (the paper's "averaged over sufficiently many episodes"); else fine-tuning goes on. The
    #: confirmations' steps are evaluation steps (not counted), their seeds apart from the
    #: evaluations' own, so the later evaluations start where they would have without them.
    confirm: int = 0
    #: Far evaluations (0: off): while the last evaluation's mean is below the normalised return
    #: ``far_at``, the next comes ``far_every`` steps later (a multiple of ``every``), not ``every``.
    #: A policy far below G_tar rarely reaches it within a few evaluations: replayed on the Table I
    #: curves (``benchmarks/eval_far.py``), 5 x ``every`` sees no reached seed later but on the pendulums.
    far_every: int = 0
    far_at: float = 0.5

    def __post_init__(self) -> None:
        check_positive_int("eval.every", self.every)
        check_positive_int("eval.episodes", self.episodes)
        check_positive_int("eval.dense_until", self.dense_until, minimum=0)
        check_positive_int("eval.screen", self.screen, minimum=0)
        if self.screen >= self.episodes:
            raise ConfigError(f"eval.screen must be below eval.episodes ({self.episodes}), got {self.screen}")
        check_fraction("eval.screen_at", self.screen_at)
        check_positive("eval.screen_z", self.screen_z, allow_zero=True)
        if self.screen_z and self.screen < 2:
            raise ConfigError(f"eval.screen_z needs eval.screen of at least 2 episodes, got {self.screen}")
        check_positive_int("eval.confirm", self.confirm, minimum=0)
        check_positive_int("eval.far_every", self.far_every, minimum=0)
        if self.far_every and (self.far_every <= self.every or self.far_every % self.every):
            raise ConfigError(f"eval.far_every must be a multiple of eval.every ({self.every}) above it, "
                              f"got {self.far_every}")
        check_fraction("eval.far_at", self.far_at)

    def to_dict(self) -> dict[str, Any]:
        """As :func:`dataclasses.asdict`, without the screen's, the confirmation's and the far
        evaluations' fields while they are off, so that a configuration keeps the hash
        (checkpoints) and record (retries) it had before they existed."""
        d = asdict(self)
        if not self.screen:
            del d["screen"], d["screen_at"]
        if not self.screen_z:
            del d["screen_z"]
        if not self.confirm:
            del d["confirm"]
        if not self.far_every:
            del d["far_every"], d["far_at"]
        return d
