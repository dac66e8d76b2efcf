"""The RL Baselines3 Zoo's tuned hyperparameters, read from the YAML files inside ``rl_zoo3``.

The zoo keys older task versions (``Hopper-v4``, ``InvertedPendulum-v2``) than the Gymnasium
``-v5`` tasks used here, so entries are matched by task name. Its schedules come as strings
(``lin_0.4``) and its ``policy_kwargs`` as Python-expression strings; both are parsed by a small
whitelisting evaluator, never with ``eval``.
"""

from __future__ import annotations

import ast
import functools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from torch import nn

from .config import ACTIVATIONS, PPOConfig
from .errors import ConfigError, ExpertError

__all__ = [
    "OFF_POLICY",
    "ZooEntry",
    "parse_expression",
    "ppo_config",
    "task_name",
    "zoo_entry",
]

#: Algorithms whose zoo files the experts may use.
OFF_POLICY = ("sac", "td3", "tqc")
_ALGOS = ("ppo", *OFF_POLICY)

#: The only names a zoo expression may use: the torch activations, as ``nn.<Name>``.
_TORCH_NAMES: dict[str, type[nn.Module]] = {f"nn.{cls.__name__}": cls for cls in ACTIVATIONS.values()}


def task_name(env_id: str) -> str:
    """``"Hopper-v5"`` -> ``"Hopper"``; ids without a version are returned unchanged."""
    return re.sub(r"-v\d+$", "", env_id)


def _version(env_id: str) -> int:
    m = re.search(r"-v(\d+)$", env_id)
    return int(m.group(1)) if m else -1


@functools.cache
def _zoo_file(algo: str) -> dict[str, Any]:
    import rl_zoo3

    path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    with path.open() as fh:
        return dict(yaml.safe_load(fh))


@dataclass(frozen=True)
class ZooEntry:
    """One entry of a zoo hyperparameter file."""

    algo: str
    key: str  #: the zoo's own key, e.g. ``"Hopper-v4"`` (``"default"`` if none matched)
    values: dict[str, Any]

    @property
    def source(self) -> str:
        return f"rl_zoo3 hyperparams/{self.algo}.yml:{self.key}"


def zoo_entry(algo: str, env_id: str, *, fallback_default: bool = False) -> ZooEntry | None:
    """The zoo's entry of ``algo`` for the task of ``env_id``, matched by name, newest version.

    With ``fallback_default``, the file's ``default`` entry stands in for a task it does not list.
    """
    if algo not in _ALGOS:
        raise ConfigError(f"unknown expert algorithm {algo!r}; choose one of {', '.join(_ALGOS)}")
    data = _zoo_file(algo)
    name = task_name(env_id)
    keys = [k for k in data if task_name(k) == name]
    if keys:
        key = max(keys, key=_version)
        return ZooEntry(algo, key, dict(data[key]))
    if fallback_default and "default" in data:
        return ZooEntry(algo, "default", dict(data["default"]))
    return None


def parse_expression(text: str) -> Any:
    """Evaluate a zoo ``policy_kwargs``-style string safely.

    Allowed: literals, lists, tuples, dicts, ``dict(...)`` with keyword arguments, unary minus and
    the torch activations ``nn.Tanh``, ``nn.ReLU``, ``nn.ELU``, ``nn.LeakyReLU``. Anything else
    (attribute access, other calls, names) raises :class:`ConfigError`.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ConfigError(f"cannot parse zoo expression {text!r}: {exc.msg}") from None
    return _eval_node(tree.body, text)


def _eval_node(node: ast.AST, text: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _eval_node(node.operand, text)
        if not isinstance(value, (int, float)):
            raise ConfigError(f"unary sign on a non-number in {text!r}")
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.List):
        return [_eval_node(e, text) for e in node.elts]
    if isinstance(node, ast.Tuple):
        return tuple(_eval_node(e, text) for e in node.elts)
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise ConfigError(f"'**' unpacking is not allowed in {text!r}")
        return {_eval_node(k, text): _eval_node(v, text) for k, v in zip(node.keys, node.values)}  # type: ignore[arg-type]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        if any(kw.arg is None for kw in node.keywords):
            raise ConfigError(f"'**' unpacking is not allowed in {text!r}")
        return {kw.arg: _eval_node(kw.value, text) for kw in node.keywords}
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
        dotted = f"{node.value.id}.{node.attr}"
        if dotted in _TORCH_NAMES:
            return _TORCH_NAMES[dotted]
    raise ConfigError(f"zoo expression {text!r} uses something other than literals, dict() and nn activations")


def schedule_value(name: str, value: Any) -> tuple[float, str]:
    """A zoo number or ``lin_<x>`` string -> (initial value, schedule kind)."""
    if isinstance(value, str):
        if value.startswith("lin_"):
            try:
                return float(value[4:]), "linear"
            except ValueError:
                raise ConfigError(f"zoo value {name}={value!r} is not a linear schedule") from None
        try:
            return float(value), "constant"
        except ValueError:
            raise ConfigError(f"zoo value {name}={value!r} is not a number or lin_<x> schedule") from None
    return float(value), "constant"


def normalize_flags(value: Any) -> tuple[bool, bool]:
    """The zoo's ``normalize`` field (bool or a dict string) -> (norm_obs, norm_reward)."""
    if value is None or value is False:
        return False, False
    if value is True:
        return True, True
    if isinstance(value, str):
        parsed = parse_expression(value)
        if not isinstance(parsed, dict):
            raise ConfigError(f"zoo normalize={value!r} is neither a bool nor a dict")
        return bool(parsed.get("norm_obs", True)), bool(parsed.get("norm_reward", True))
    raise ConfigError(f"zoo normalize={value!r} is neither a bool nor a dict")


def check_reproducible(entry: ZooEntry) -> None:
    """acpstudy reproduces no environment wrappers or frame stacking: such an entry is refused."""
    if entry.values.get("env_wrapper") or entry.values.get("frame_stack"):
        raise ExpertError(f"{entry.source} uses env wrappers, which acpstudy does not reproduce")


def kwargs_value(value: Any) -> dict[str, Any]:
    """A zoo ``*_kwargs`` entry (a Python-expression string, a mapping or nothing) as a dict."""
    if isinstance(value, str):
        parsed = parse_expression(value)
        if not isinstance(parsed, dict):
            raise ConfigError(f"zoo kwargs {value!r} is not a dict")
        return parsed
    return dict(value or {})


def ppo_config(env_id: str, *, fallback: PPOConfig | None = None) -> PPOConfig:
    """The zoo's tuned PPO hyperparameters for ``env_id`` as a :class:`PPOConfig`.

    Tasks the zoo's PPO file does not list get ``fallback`` (SB3's defaults if None).
    """
    entry = zoo_entry("ppo", env_id)
    if entry is None:
        return fallback if fallback is not None else PPOConfig()
    check_reproducible(entry)
    v = dict(entry.values)
    lr, lr_kind = schedule_value("learning_rate", v.get("learning_rate", 3e-4))
    clip, clip_kind = schedule_value("clip_range", v.get("clip_range", 0.2))
    norm_obs, norm_reward = normalize_flags(v.get("normalize"))
    pk = kwargs_value(v.get("policy_kwargs"))
    net = pk.get("net_arch", {"pi": [64, 64], "vf": [64, 64]})
    if isinstance(net, list):
        net = {"pi": net, "vf": net}
    activation_cls = pk.get("activation_fn", nn.Tanh)
    activation = next(name for name, cls in ACTIVATIONS.items() if cls is activation_cls)
    return PPOConfig(
        learning_rate=lr,
        learning_rate_schedule=lr_kind,  # type: ignore[arg-type]
        n_steps=int(v.get("n_steps", 2048)),
        batch_size=int(v.get("batch_size", 64)),
        n_epochs=int(v.get("n_epochs", 10)),
        gamma=float(v.get("gamma", 0.99)),
        gae_lambda=float(v.get("gae_lambda", 0.95)),
        clip_range=clip,
        clip_range_schedule=clip_kind,  # type: ignore[arg-type]
        ent_coef=float(v.get("ent_coef", 0.0)),
        vf_coef=float(v.get("vf_coef", 0.5)),
        max_grad_norm=float(v.get("max_grad_norm", 0.5)),
        n_envs=int(v.get("n_envs", 1)),
        normalize_obs=norm_obs,
        normalize_reward=norm_reward,
        net_pi=tuple(int(w) for w in net["pi"]),
        net_vf=tuple(int(w) for w in net["vf"]),
        activation=activation,
        log_std_init=float(pk.get("log_std_init", 0.0)),
        ortho_init=bool(pk.get("ortho_init", True)),
        source=entry.source,
    )
