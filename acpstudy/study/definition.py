"""A study's definition from settings: the keys of a study config file, as a library call.

The settings are the config file's keys (``task``, ``method``, ``fix``, ``range``, ``grid``,
``search``, ``seeds``, ``budget``, ``sampler``, ...; :data:`CONFIG_KEYS`). :func:`read_config`
reads such a file, :func:`merge_settings` lays other settings over it (the CLI's flags win), and
:func:`study_spec` turns the result into a validated :class:`~acpstudy.study.spec.StudySpec`.
The paper's Fig. 3 sweeps are presets here (:data:`SWEEPS`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError
from ..methods import ACP, AP
from .spec import StudySpec

__all__ = ["CONFIG_KEYS", "SWEEPS", "Sweep", "merge_settings", "read_config", "study_name", "study_spec"]

#: The keys a study config file may hold.
CONFIG_KEYS = frozenset({
    "task", "method", "study", "storage", "artifacts", "sampler", "pruner", "sampler_options", "pruner_options",
    "seeds", "seed_base", "budget", "target", "r_max", "fix", "range", "grid", "search", "expert", "default_trial",
    "miss_value",
})
#: Settings that are mappings: merged key by key, the later settings winning.
_MAPPINGS = ("fix", "range", "grid", "sampler_options", "pruner_options")


@dataclass(frozen=True)
class Sweep:
    """A grid study over one parameter, everything else at its default (the paper's Fig. 3)."""

    method: str  #: the method swept when the settings name none
    values: tuple[float, ...]  #: the default grid
    budget: int  #: the default fine-tuning budget


SWEEPS: Mapping[str, Sweep] = {
    "n_rol": Sweep(ACP, (0, 250, 500, 1000, 2000, 5000), 1_000_000),
    # n_exp sweeps measure the return after BC (the evaluation at step 0): one PPO update suffices
    "n_exp": Sweep(AP, (100, 200, 500, 1000, 2000, 5000, 10000), 1),
}


def read_config(path: str | Path | None) -> dict[str, Any]:
    """The settings of a YAML/JSON study config file (none: ``{}``); :class:`ConfigError` for a
    missing or malformed file or an unknown key."""
    if path is None:
        return {}
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {str(path)!r} is not valid YAML/JSON: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(path)!r} must hold a mapping")
    unknown = sorted(set(data) - CONFIG_KEYS)
    if unknown:
        raise ConfigError(f"config file {str(path)!r}: unknown keys {', '.join(unknown)}")
    return data


def merge_settings(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` laid on ``base``: a value of None leaves the base's; ``fix``, ``range``, ``grid``
    and the sampler's and pruner's options merge name by name."""
    out = dict(base)
    for key, value in over.items():
        if key in _MAPPINGS:
            out[key] = {**(base.get(key) or {}), **(value or {})}
        elif value is not None:
            out[key] = value
    return out


def study_name(settings: Mapping[str, Any], *, over: str | None = None) -> str:
    """The settings' ``study``, else ``<task>-<method>`` (a sweep: ``<task>-sweep-<parameter>``)."""
    if settings.get("study"):
        return str(settings["study"])
    if over is not None:
        return f"{settings.get('task')}-sweep-{over}"
    return f"{settings.get('task')}-{settings.get('method') or ACP}"


def study_spec(
    settings: Mapping[str, Any], *, over: str | None = None, values: Sequence[Any] | None = None
) -> StudySpec:
    """A validated spec from settings. ``over`` makes it a sweep of that parameter (a grid of
    ``values``, default :data:`SWEEPS`' grid) with every other parameter at its default."""
    from ..experts import ExpertConfig
    from ..objectives import search_space
    from ..params import convert, lookup
    from ..tasks import get_task

    if over is not None and over not in SWEEPS:
        raise ConfigError(f"no sweep over {over!r}; choose one of {', '.join(SWEEPS)}")
    task_id = settings.get("task")
    if not task_id:
        raise ConfigError("the settings name no task")
    method = settings.get("method") or (SWEEPS[over].method if over is not None else ACP)
    target, r_max = settings.get("target"), settings.get("r_max")
    task = get_task(task_id, target_return=target, r_max=r_max)
    fixed = {name: convert(lookup(name), value) for name, value in (settings.get("fix") or {}).items()}
    budget = int(fixed.pop("budget", settings.get("budget", SWEEPS[over].budget if over else 1_000_000)))
    ranges = {name: (float(v[0]), float(v[1])) for name, v in (settings.get("range") or {}).items()}
    grid = {name: list(v) for name, v in (settings.get("grid") or {}).items()}
    groups = None
    search = settings.get("search")
    only = tuple(n.strip() for n in (search.split(",") if isinstance(search, str) else search)) if search else None
    if over is not None:  # a sweep: one gridded parameter, every other one at its default
        grid, groups = {over: list(values if values is not None else SWEEPS[over].values)}, ()
    space = search_space(method, task, fixed=fixed, ranges=ranges, grid=grid, groups=groups, only=only)
    seeds_value = settings.get("seeds", 3)
    base = int(settings.get("seed_base", 0))
    seeds = tuple(seeds_value) if isinstance(seeds_value, list) else tuple(range(base, base + int(seeds_value)))
    expert = dict(settings.get("expert") or {})
    for key in (f.name for f in fields(ExpertConfig)):  # the study's expert is made by them
        if f"expert.{key}" in fixed:
            expert[key] = fixed.pop(f"expert.{key}")
    return StudySpec(
        task=task.env_id,
        method=method,
        space=space,
        seeds=seeds,
        budget=budget,
        sampler="grid" if over is not None else settings.get("sampler") or "tpe",
        sampler_options=dict(settings.get("sampler_options") or {}),
        pruner=settings.get("pruner") or "none",
        pruner_options=dict(settings.get("pruner_options") or {}),
        target=target,
        r_max=r_max,
        expert=ExpertConfig(**expert),
        purpose="sweep" if over is not None else "tune",
        default_trial=bool(settings.get("default_trial", True)),
        miss_value=str(settings.get("miss_value") or "budget"),
    )
