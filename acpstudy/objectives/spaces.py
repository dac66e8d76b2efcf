"""Search spaces: registered per parameter group, sampled in reparametrised spaces.

A :class:`Dimension` samples one named pipeline parameter. Some sample a transformed quantity
(the zoo's way): ``gamma`` as ``1 - gamma`` on a log scale, ``n_steps`` and batch sizes as powers
of two, ``tau`` as a fraction of its bound ``r_max / (1 - gamma)``. Optuna stores the sampled
quantity under the dimension's ``optuna_name``; the true value goes into the trial's ``params``
user attribute, so that a study describes itself.

Groups are registered functions of the task (bounds can depend on it): ``ppo`` for every method,
``bc`` and ``guards`` (the fine-tuning guards, the same for AP, PIRL and ACP: a fair comparison
gives every pretrained method the same protection) for the pretrained ones, ``critic`` and
``rollouts`` for ACP, ``pirl`` for PIRL. A method's
space is the union of its groups; any dimension can be fixed or given new bounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any, Literal

import optuna

from ..errors import ConfigError
from ..methods import METHODS, PIRL, get_method
from ..params import convert, lookup
from ..tasks import TaskSpec

__all__ = ["GROUPS", "METHOD_GROUPS", "Dimension", "SearchSpace", "register_group", "search_space"]

Kind = Literal["float", "log_float", "int", "log_int", "pow2", "one_minus_log", "tau_fraction", "categorical"]


@dataclass(frozen=True)
class Dimension:
    """One searched parameter: its pipeline name, how it is sampled, and its bounds (true units)."""

    name: str  #: pipeline parameter name, e.g. "ppo.gamma"
    kind: Kind
    low: float = 0.0
    high: float = 1.0
    choices: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        if self.kind == "categorical":
            if not self.choices:
                raise ConfigError(f"search space of {self.name} has no choices")
            return
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ConfigError(f"search space of {self.name}: bounds must be finite, got [{self.low}, {self.high}]")
        if self.low >= self.high:
            raise ConfigError(f"search space of {self.name}: inverted or empty bounds [{self.low}, {self.high}]")
        if self.kind in ("log_float", "log_int", "pow2", "tau_fraction") and self.low <= 0:
            raise ConfigError(f"search space of {self.name}: log-scale bounds must be > 0, got {self.low}")
        if self.kind == "one_minus_log" and not (0 <= self.low < self.high < 1):
            raise ConfigError(f"search space of {self.name}: bounds must lie in [0, 1), got [{self.low}, {self.high}]")
        if self.kind == "tau_fraction" and self.high > 1:
            raise ConfigError(f"search space of {self.name}: a fraction of the bound r_max/(1-gamma) is at most 1")

    @property
    def optuna_name(self) -> str:
        """Name of the quantity Optuna samples (differs where the space is reparametrised)."""
        return {
            "pow2": f"log2_{self.name}",
            "one_minus_log": f"one_minus_{self.name}",
            "tau_fraction": f"{self.name}_fraction",
        }.get(self.kind, self.name)

    def with_bounds(self, low: float, high: float) -> Dimension:
        return replace(self, low=low, high=high)

    def suggest(self, trial: optuna.Trial) -> Any:
        """The sampled quantity's true value (tau_fraction: the fraction; resolved later)."""
        n = self.optuna_name
        if self.kind == "float":
            return trial.suggest_float(n, self.low, self.high)
        if self.kind == "log_float" or self.kind == "tau_fraction":
            return trial.suggest_float(n, self.low, self.high, log=True)
        if self.kind == "int":
            return trial.suggest_int(n, int(self.low), int(self.high))
        if self.kind == "log_int":
            return trial.suggest_int(n, int(self.low), int(self.high), log=True)
        if self.kind == "pow2":
            return 2 ** trial.suggest_int(n, int(math.log2(self.low)), int(math.log2(self.high)))
        if self.kind == "one_minus_log":
            return 1.0 - trial.suggest_float(n, max(1.0 - self.high, 1e-12), 1.0 - self.low, log=True)
        return trial.suggest_categorical(n, list(self.choices))

    def internal(self, value: Any, tau_bound: float | None = None) -> Any:
        """The value Optuna would sample for the true ``value`` (the inverse of :meth:`suggest`),
        clipped into this dimension's bounds (the zoo's ``ent_coef = 0`` becomes the log scale's
        lowest value); None where there is no value, no such choice or, for τ, no bound."""
        if value is None:
            return None
        if self.kind == "categorical":
            return value if value in self.choices else None
        if self.kind == "tau_fraction":
            if not tau_bound:
                return None
            value = self._tidy(float(value) / tau_bound)
        value = min(max(float(value), self.low), self.high)
        if self.kind == "pow2":
            return min(max(round(math.log2(value)), math.ceil(math.log2(self.low))), math.floor(math.log2(self.high)))
        if self.kind == "one_minus_log":
            return min(max(self._tidy(1.0 - value), max(1.0 - self.high, 1e-12)), 1.0 - self.low)  # as suggest()
        if self.kind in ("int", "log_int"):
            return min(max(round(value), math.ceil(self.low)), math.floor(self.high))
        return value

    @staticmethod
    def _tidy(x: float) -> float:
        return float(f"{x:.12g}")  # 1 - 0.999 is 0.0010000000000000009

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "kind": self.kind}
        if self.kind == "categorical":
            d["choices"] = list(self.choices)
        else:
            d.update(low=self.low, high=self.high)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Dimension:
        return cls(
            name=d["name"],
            kind=d["kind"],
            low=float(d.get("low", 0.0)),
            high=float(d.get("high", 1.0)),
            choices=tuple(d.get("choices", ())),
        )


GroupFn = Callable[[TaskSpec], list[Dimension]]

#: Registered parameter groups.
GROUPS: dict[str, GroupFn] = {}


def register_group(name: str) -> Callable[[GroupFn], GroupFn]:
    def deco(fn: GroupFn) -> GroupFn:
        GROUPS[name] = fn
        return fn

    return deco


@register_group("ppo")
def ppo_group(task: TaskSpec) -> list[Dimension]:
    """PPO's hyperparameters, in the zoo's ranges (``rl_zoo3/hyperparams_opt.py``)."""
    return [
        Dimension("ppo.learning_rate", "log_float", 1e-5, 1e-3),
        Dimension("ppo.n_steps", "pow2", 32, 2048),
        Dimension("ppo.batch_size", "pow2", 32, 512),
        Dimension("ppo.n_epochs", "int", 1, 20),
        Dimension("ppo.gamma", "one_minus_log", 0.9, 0.9999),
        Dimension("ppo.gae_lambda", "one_minus_log", 0.8, 0.999),
        Dimension("ppo.clip_range", "float", 0.05, 0.4),
        Dimension("ppo.ent_coef", "log_float", 1e-8, 1e-2),
        Dimension("ppo.vf_coef", "float", 0.1, 1.0),
        Dimension("ppo.max_grad_norm", "log_float", 0.3, 5.0),
    ]


@register_group("bc")
def bc_group(task: TaskSpec) -> list[Dimension]:
    return [
        Dimension("bc.learning_rate", "log_float", 1e-4, 1e-2),
        Dimension("bc.epochs", "log_int", 10, 500),
        Dimension("bc.batch_size", "pow2", 32, 512),
    ]


@register_group("expert_steps")
def expert_steps_group(task: TaskSpec) -> list[Dimension]:
    """``n_exp`` around the task's default (a tenth to ten times it)."""
    return [Dimension("n_exp", "log_int", max(10, task.n_exp // 10), max(100, task.n_exp * 10))]


@register_group("critic")
def critic_group(task: TaskSpec) -> list[Dimension]:
    return [
        Dimension("critic.learning_rate", "log_float", 1e-4, 1e-2),
        Dimension("critic.epochs", "log_int", 10, 500),
    ]


@register_group("rollouts")
def rollouts_group(task: TaskSpec) -> list[Dimension]:
    """``n_rol`` over the paper's sweep range (Fig. 3b: up to 50k)."""
    return [Dimension("n_rol", "log_int", 100, 50_000)]


@register_group("extended")
def extended_group(task: TaskSpec) -> list[Dimension]:
    """τ of the extended step limit, as a fraction of its bound ``r_max / (1 - gamma)``."""
    return [Dimension("tau", "tau_fraction", 1e-3, 1.0)]


@register_group(PIRL)
def pirl_group(task: TaskSpec) -> list[Dimension]:
    return [Dimension("pirl_threshold", "log_float", 0.01, 0.5), Dimension("pirl_patience", "int", 1, 5)]


@register_group("guards")
def guards_group(task: TaskSpec) -> list[Dimension]:
    """The fine-tuning guards of :class:`~acpstudy.config.GuardConfig` (issue 12)."""
    return [
        # categorical so that "off" (None, the default) is a value the default trial can enqueue
        Dimension("guard.target_kl", "categorical", choices=(None, 0.003, 0.01, 0.03, 0.1)),
        Dimension("guard.lr_warmup", "int", 0, 20),
        Dimension("guard.actor_lr_scale", "log_float", 0.01, 1.0),
        Dimension("guard.actor_frozen_updates", "int", 0, 20),
        Dimension("guard.normalize_advantage", "categorical", choices=(True, False)),
        Dimension("guard.log_std_trainable", "categorical", choices=(True, False)),
    ]


#: The groups each objective searches (read from the method registry).
METHOD_GROUPS: Mapping[str, tuple[str, ...]] = MappingProxyType({name: v.groups for name, v in METHODS.items()})


@dataclass(frozen=True)
class SearchSpace:
    """The searched dimensions and the fixed values of one study."""

    dimensions: tuple[Dimension, ...]
    fixed: dict[str, Any]

    def sample(self, trial: optuna.Trial) -> dict[str, Any]:
        """Named parameter values for one trial (fixed ones included, tau resolved later)."""
        values = {d.name: d.suggest(trial) for d in self.dimensions}
        return {**self.fixed, **values}

    def internal_point(self, values: Mapping[str, Any], tau_bound: float | None = None) -> dict[str, Any]:
        """``values`` (true values by parameter name) as Optuna parameters of this space, for
        ``Study.enqueue_trial``; dimensions without a value are left out (the sampler fills them in)."""
        out = {}
        for d in self.dimensions:
            if d.name not in values:
                continue
            if d.kind == "categorical":  # None may be a choice ("off"), so not "no value" here
                if values[d.name] in d.choices:
                    out[d.optuna_name] = values[d.name]
            elif (v := d.internal(values[d.name], tau_bound)) is not None:
                out[d.optuna_name] = v
        return out

    @property
    def grid(self) -> dict[str, list[Any]]:
        """For Optuna's GridSampler: categorical dimensions only, under their Optuna names."""
        return {d.optuna_name: list(d.choices) for d in self.dimensions if d.kind == "categorical"}

    def to_dict(self) -> dict[str, Any]:
        return {"dimensions": [d.to_dict() for d in self.dimensions], "fixed": dict(self.fixed)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SearchSpace:
        return cls(tuple(Dimension.from_dict(x) for x in d["dimensions"]), dict(d["fixed"]))


def search_space(
    method: str,
    task: TaskSpec,
    *,
    fixed: Mapping[str, Any] | None = None,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    grid: Mapping[str, list[Any]] | None = None,
    groups: tuple[str, ...] | None = None,
    only: tuple[str, ...] | None = None,
) -> SearchSpace:
    """The space of ``method``'s objective on ``task``.

    ``fixed`` removes dimensions (any pipeline parameter may be fixed, searched or not);
    ``ranges`` replaces bounds; ``grid`` turns dimensions into categorical ones (for sweeps);
    ``only`` keeps just the named dimensions, every other parameter at its default (the zoo's
    hyperparameters, Table I's ``n_exp``): a few trials search a small space better.
    Raises :class:`ConfigError` for unknown names or bad bounds.
    """
    names = groups if groups is not None else get_method(method).groups
    unknown = [g for g in names if g not in GROUPS]
    if unknown:
        raise ConfigError(f"unknown search-space group(s) {', '.join(unknown)}; registered: {', '.join(GROUPS)}")
    dims = {d.name: d for g in names for d in GROUPS[g](task)}
    if only is not None:
        if outside := [name for name in only if name not in dims]:
            searched = ", ".join(dims)
            raise ConfigError(f"only={','.join(outside)}: not a searched dimension of {method} ({searched})")
        dims = {name: d for name, d in dims.items() if name in only}
    fixed = {name: convert(lookup(name), value) for name, value in (fixed or {}).items()}
    for name, (low, high) in (ranges or {}).items():
        if name not in dims:
            raise ConfigError(f"ranges={name}: not a searched dimension of {method} ({', '.join(dims)})")
        dims[name] = dims[name].with_bounds(float(low), float(high))
    for name, values in (grid or {}).items():
        param = lookup(name)
        dims[name] = Dimension(name, "categorical", choices=tuple(convert(param, v) for v in values))
    for name in fixed:
        dims.pop(name, None)
    return SearchSpace(tuple(dims.values()), fixed)
