"""Named pipeline parameters: the one vocabulary of the CLI, config files and Optuna studies.

A parameter is addressed by a dotted name (``ppo.learning_rate``, ``bc.epochs``, ``n_rol``) and
applied to a :class:`~acpstudy.pipelines.PipelineConfig` with :func:`apply_params`, which builds
new frozen configs (so every value is validated again).
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .auto_config import AutoConfig
from .config import BCConfig, CriticConfig, EvalConfig, GuardConfig, PPOConfig
from .errors import ConfigError
from .experts import ExpertConfig
from .methods import Method
from .tasks import TaskSpec

if TYPE_CHECKING:  # at run time on first use: the pipelines import torch and Stable-Baselines3
    from .pipelines import PipelineConfig

__all__ = [
    "PARAMETERS", "Parameter", "apply_params", "convert", "lookup", "make_config", "parse_assignment", "read_param",
]


@dataclass(frozen=True)
class Parameter:
    name: str
    kind: type  #: int, float, bool or str
    help: str
    optional: bool = False  #: accepts "none" (None: off, or the default)
    auto: bool = False  #: accepts "auto" (chosen by the pipeline, acpstudy.autosize)


def _fields(prefix: str, cls: type, skip: tuple[str, ...] = ()) -> dict[str, Parameter]:
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind = f.type if isinstance(f.type, type) else eval_type(str(f.type))
        optional = "None" in str(f.type)
        out[f"{prefix}.{f.name}"] = Parameter(f"{prefix}.{f.name}", kind, f"{cls.__name__}.{f.name}", optional)
    return out


def eval_type(annotation: str) -> type:
    """The scalar type of a dataclass annotation string (``"int | None"`` -> int)."""
    for name, kind in (("bool", bool), ("int", int), ("float", float), ("str", str)):
        if annotation.split("|")[0].strip() == name:
            return kind
    if "tuple[int" in annotation:
        return tuple
    return str


_TOP = {
    "n_exp": Parameter("n_exp", int, "expert demonstration steps, or auto", auto=True),
    "n_rol": Parameter("n_rol", int, "ACP rollout steps, or auto", auto=True),
    "rollout_mode": Parameter("rollout_mode", str, "ACP rollouts: steps (stop at n_rol) or episodes (finish the last)"),
    "budget": Parameter("budget", int, "fine-tuning steps at most"),
    "tau": Parameter("tau", float, "extended step limit tolerance"),
    "extended_step_limit": Parameter("extended_step_limit", bool, "ACP: roll out to T_ext"),
    "residual": Parameter("residual", bool, "ACP: residual actor, backbone frozen"),
    "head_arch": Parameter("head_arch", tuple, "residual head hidden layers, e.g. 64 or 64,64"),
    "backbone_fixed_stats": Parameter("backbone_fixed_stats", bool,
                                      "ACP: the frozen backbone keeps the demonstrations' statistics when PPO's run"),
    "actor_fixed_stats": Parameter("actor_fixed_stats", bool,
                                   "the whole actor keeps the demonstrations' statistics when PPO's run"),
    "freeze_obs_stats": Parameter("freeze_obs_stats", bool,
                                  "keep pretraining's observation statistics (default: the task's)"),
    "obs_min_std": Parameter("obs_min_std", float, "floor of the demonstration statistics' std (default: the task's)"),
    "obs_stats_weight": Parameter("obs_stats_weight", int, "steps the demonstration statistics weigh once they update"),
    "pirl_threshold": Parameter("pirl_threshold", float, "PIRL: relative value-loss change to unfreeze"),
    "pirl_window": Parameter("pirl_window", int, "PIRL: value losses averaged before comparing"),
    "pirl_patience": Parameter("pirl_patience", int, "PIRL: consecutive updates within the threshold"),
}

#: Every parameter a pipeline takes by name.
PARAMETERS: dict[str, Parameter] = {
    **_TOP,
    **_fields("ppo", PPOConfig, skip=("source",)),
    **_fields("bc", BCConfig),
    **_fields("critic", CriticConfig),
    **_fields("eval", EvalConfig),
    **_fields("guard", GuardConfig),
    **_fields("expert", ExpertConfig),
    **_fields("auto", AutoConfig),
}


def convert(param: Parameter, value: Any) -> Any:
    if value is None:
        return None
    if param.optional and isinstance(value, str) and value.strip().lower() in ("none", "null", "off"):
        return None
    if param.auto and isinstance(value, str) and value.strip().lower() == "auto":
        return "auto"
    if param.kind is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{param.name} must be true or false, got {value!r}")
    if param.kind is tuple:
        items = value if isinstance(value, (list, tuple)) else str(value).replace(" ", "").split(",")
        try:
            return tuple(int(w) for w in items if str(w) != "")
        except ValueError:
            raise ConfigError(f"{param.name} must be comma-separated layer widths, got {value!r}") from None
    if param.kind is int:
        if isinstance(value, float) and value.is_integer():
            return int(value)
        try:
            return int(str(value).replace("_", "")) if not isinstance(value, int) else value
        except ValueError:
            try:
                as_float = float(str(value))
            except ValueError:
                raise ConfigError(f"{param.name} must be an integer, got {value!r}") from None
            if not as_float.is_integer():
                raise ConfigError(f"{param.name} must be an integer, got {value!r}") from None
            return int(as_float)
    if param.kind is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{param.name} must be a number, got {value!r}") from None
    return str(value)


def lookup(name: str) -> Parameter:
    if name not in PARAMETERS:
        close = difflib.get_close_matches(name, list(PARAMETERS), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ConfigError(f"unknown parameter {name!r}{hint}")
    return PARAMETERS[name]


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"ppo.learning_rate=3e-4"`` -> ``("ppo.learning_rate", 0.0003)``."""
    if "=" not in text:
        raise ConfigError(f"expected name=value, got {text!r}")
    name, raw = text.split("=", 1)
    name = name.strip()
    return name, convert(lookup(name), raw.strip())


def apply_params(config: PipelineConfig, params: Mapping[str, Any]) -> PipelineConfig:
    """A copy of ``config`` (a ``PipelineConfig``) with the named parameters set.

    Raises :class:`ConfigError` for an unknown name or a value out of its range.
    """
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {}
    for name, value in params.items():
        param = lookup(name)
        value = convert(param, value)
        if "." in name:
            section, field = name.split(".", 1)
            sections.setdefault(section, {})[field] = value
        else:
            top[name] = value
    for section, changes in sections.items():
        current = _section(config, section)
        try:
            top[section] = dataclasses.replace(current, **changes)
        except TypeError as exc:  # pragma: no cover - names come from the dataclass fields
            raise ConfigError(str(exc)) from None
    return dataclasses.replace(config, **top)


def _section(config: PipelineConfig, section: str) -> Any:
    """The config object of a section in effect (``ppo`` and ``guard`` resolve their defaults)."""
    if section == "ppo":
        return config.ppo_config
    if section == "guard":
        return config.guard_config
    return getattr(config, section)


def read_param(config: PipelineConfig, name: str) -> Any:
    """The value of the named parameter in ``config`` (a ``PipelineConfig``); ``tau``, ``n_exp``,
    ``obs_min_std``, ``freeze_obs_stats`` and the ``ppo`` and ``guard`` sections are the values in
    effect (the task's or method's defaults where none is set)."""
    lookup(name)
    if name == "tau":
        return config.tolerance
    if name == "n_exp":
        return config.expert_steps
    if name == "obs_min_std":
        return config.min_std
    if name == "freeze_obs_stats":
        return config.frozen_obs_stats
    if "." in name:
        section, field = name.split(".", 1)
        return getattr(_section(config, section), field)
    return getattr(config, name)


def make_config(
    task: TaskSpec, method: Method, *, seed: int = 0, params: Mapping[str, Any] | None = None
) -> PipelineConfig:
    """A ``PipelineConfig`` of ``task`` and ``method`` with the named parameters applied at once.

    Validation runs on the final values only (τ is checked against the gamma being set, not the
    task's default gamma).
    """
    from .pipelines import PipelineConfig

    params = dict(params or {})
    base = PipelineConfig(task=task, method=method, seed=seed, extended_step_limit=False)
    params.setdefault("extended_step_limit", True)
    return apply_params(base, params)
