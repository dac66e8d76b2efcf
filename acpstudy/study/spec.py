"""What a study is: its spec (stored in the study itself), samplers and pruners by name.

A study is a plain Optuna study. Its definition — task, method, seeds, budget, search space,
sampler and pruner — lives in the study user attribute ``acpstudy.spec``, so any worker on any
machine can join with only the study name and the storage URL, and the stock ``optuna`` CLI and
optuna-dashboard read it as they read any study.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import optuna

from ..config import EvalConfig, check_positive_int
from ..errors import ConfigError
from ..experts import ExpertConfig
from ..methods import get_method
from ..objectives import MISS_VALUES, SearchSpace, Shortfall
from ..tasks import TaskSpec, get_task
from .names import DEMOS_ATTR, EXPERT_ATTR, METRIC_NAMES, SPEC_ATTR

if TYPE_CHECKING:
    from ..pipelines import PipelineConfig

__all__ = [
    "DEMOS_ATTR",
    "EXPERT_ATTR",
    "METRIC_NAMES",
    "PRUNERS",
    "SAMPLERS",
    "SPEC_ATTR",
    "UPDATABLE",
    "StudySpec",
    "make_pruner",
    "make_sampler",
]

#: Spec fields ``study create --update`` may change on an existing study: they steer the search,
#: not what a trial's value means.
UPDATABLE = frozenset({"sampler", "sampler_options", "pruner", "pruner_options"})


@dataclass(frozen=True)
class StudySpec:
    """The definition of one study."""

    task: str  #: env id
    method: str  #: a name of acpstudy.methods.METHODS
    space: SearchSpace
    seeds: tuple[int, ...] = (0, 1, 2)
    budget: int = 1_000_000
    sampler: str = "tpe"
    sampler_options: dict[str, Any] = field(default_factory=dict)
    pruner: str = "none"
    pruner_options: dict[str, Any] = field(default_factory=dict)
    target: float | None = None  #: user-given G_tar (None: the task's)
    r_max: float | None = None
    expert: ExpertConfig = field(default_factory=ExpertConfig)  #: how the study's expert is made
    direction: str = "minimize"
    purpose: str = "tune"  #: "tune", "sweep" or "reeval" (re-evaluation of a best trial)
    default_trial: bool = True  #: the first trial is the default configuration (grid samplers: never)
    #: how a seed that misses G_tar counts: "budget" (n_exp + n_rol + budget) or "shortfall" (plus
    #: budget times its best return's shortfall, so that a search can rank misses; objectives.Shortfall)
    miss_value: str = "budget"

    def __post_init__(self) -> None:
        get_method(self.method)  # validates
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"unknown sampler {self.sampler!r}; choose one of {', '.join(SAMPLERS)}")
        if self.pruner not in PRUNERS:
            raise ConfigError(f"unknown pruner {self.pruner!r}; choose one of {', '.join(PRUNERS)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or any(s < 0 for s in self.seeds):
            raise ConfigError(f"seeds must be distinct non-negative integers, got {list(self.seeds)}")
        check_positive_int("budget", self.budget)
        if self.miss_value not in MISS_VALUES:
            raise ConfigError(f"unknown miss value {self.miss_value!r}; choose one of {', '.join(MISS_VALUES)}")
        if self.direction != "minimize":
            raise ConfigError(f"acpstudy studies minimise n_tot; direction {self.direction!r} is not supported")
        if self.sampler == "grid":
            searched = [d.name for d in self.space.dimensions if d.kind != "categorical"]
            if searched or not self.space.dimensions:
                raise ConfigError(
                    "the grid sampler needs --grid values for every searched parameter; "
                    f"fix or grid these: {', '.join(searched) or '(none gridded)'}"
                )
        if not isinstance(self.expert, ExpertConfig):
            raise ConfigError(f"StudySpec.expert must be an ExpertConfig, got {type(self.expert).__name__}")
        _check_sampler_packages(self.sampler)
        self._check_options()
        self._check_fixed_values()

    def _check_options(self) -> None:
        """Sampler and pruner options Optuna does not take are refused here, at ``study create``,
        not in every worker's first trial."""
        checks = (("sampler", self.sampler, self.sampler_options, lambda: make_sampler(self, 0)),
                  ("pruner", self.pruner, self.pruner_options, lambda: make_pruner(self)))
        for kind, name, options, build in checks:
            try:
                with warnings.catch_warnings():  # qmc, gp: "experimental", said once by the worker
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    build()
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{kind} {name} with options {options}: {exc}") from None

    def _check_fixed_values(self) -> None:
        """The fixed values must make a valid pipeline with the task's defaults for the rest."""
        self.default_config()

    def default_config(self) -> PipelineConfig:
        """The ``PipelineConfig`` of the defaults with the fixed values applied (seed 0)."""
        from ..params import make_config

        variant = get_method(self.method)
        fixed = {k: v for k, v in self.space.fixed.items() if k != "tau_fraction"}
        params = {"budget": self.budget, **fixed, **variant.switches}
        return make_config(self.task_spec(), variant.method, params=params)

    def default_point(self) -> dict[str, Any]:
        """The pipeline's default configuration (the zoo's hyperparameters, Table I's n_exp, the
        task's τ, with the fixed values applied) as Optuna parameters of the searched space."""
        return self.point({})

    def point(self, values: dict[str, Any]) -> dict[str, Any]:
        """``values`` (true values by parameter name) over the default configuration, as Optuna
        parameters of the searched space (clipped into its bounds; τ against its bound r_max / (1 - γ))."""
        return self.space.internal_point(*self._with_defaults(values))

    def tau_bound(self, values: dict[str, Any]) -> float | None:
        """τ's bound r_max / (1 - γ) at ``values``' γ (else the default's); None without r_max."""
        return self._with_defaults(values)[1]

    def _with_defaults(self, values: dict[str, Any]) -> tuple[dict[str, Any], float | None]:
        from ..params import read_param

        config = self.default_config()
        merged = {**{d.name: read_param(config, d.name) for d in self.space.dimensions}, **values}
        r_max, gamma = config.task.r_max, float(merged.get("ppo.gamma", config.ppo_config.gamma))
        return merged, (r_max / (1.0 - gamma) if r_max is not None else None)

    def task_spec(self) -> TaskSpec:
        return get_task(self.task, target_return=self.target, r_max=self.r_max)

    def shortfall(self) -> Shortfall | None:
        """The shortfall rule's scale (G_tar and the task's trivial return R_0, measured once per
        process), or None under the budget rule."""
        if self.miss_value != "shortfall":
            return None
        from ..experts.targets import task_trivial_return

        task = self.task_spec()
        if task.target_return is None:
            raise ConfigError(f"task {self.task}: the shortfall miss value needs G_tar; give --target")
        return Shortfall(target=float(task.target_return), r0=task_trivial_return(task))

    @property
    def expert_config(self) -> ExpertConfig:
        return self.expert

    @property
    def eval_every(self) -> int:
        return int(self.space.fixed.get("eval.every", EvalConfig().every))

    @property
    def grid_size(self) -> int | None:
        if self.sampler != "grid":
            return None
        size = 1
        for values in self.space.grid.values():
            size *= len(values)
        return size

    def to_dict(self) -> dict[str, Any]:
        """The spec as the ``acpstudy.spec`` study attribute stores it (JSON types)."""
        d = dataclasses.asdict(self)
        d["space"] = self.space.to_dict()
        d["seeds"] = list(self.seeds)
        # the expert's non-default fields only, as studies have always stored it
        default = dataclasses.asdict(ExpertConfig())
        d["expert"] = {k: v for k, v in d["expert"].items() if v != default[k]}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StudySpec:
        d = dict(d)
        d["space"] = SearchSpace.from_dict(d["space"])
        d["seeds"] = tuple(d["seeds"])
        try:
            d["expert"] = ExpertConfig(**(d.get("expert") or {}))
        except TypeError as exc:
            raise ConfigError(f"stored expert settings {d.get('expert')!r}: {exc}") from None
        return cls(**d)

    def identity(self) -> tuple[str, str, str]:
        """What must agree for a worker or a second ``create`` to join an existing study."""
        return (self.task, self.method, self.direction)

    def differences(self, other: StudySpec) -> list[tuple[str, str]]:
        """``(field, "field old -> new")`` for every setting ``other`` changes, the search space
        dimension by dimension (a fixed value, a bound, a dimension added or dropped)."""
        mine, theirs = self.to_dict(), other.to_dict()
        out = []
        for key in mine:
            if key == "space" or mine[key] == theirs[key]:
                continue
            out.append((key, f"{key} {_show(mine[key])} -> {_show(theirs[key])}"))
        dims = {d["name"]: d for d in mine["space"]["dimensions"]}
        new_dims = {d["name"]: d for d in theirs["space"]["dimensions"]}
        for name in sorted(dims.keys() | new_dims.keys()):
            a, b = dims.get(name), new_dims.get(name)
            if a != b:
                out.append(("space", f"searched {name} {_show_dim(a)} -> {_show_dim(b)}"))
        fixed, new_fixed = mine["space"]["fixed"], theirs["space"]["fixed"]
        for name in sorted(fixed.keys() | new_fixed.keys()):
            if fixed.get(name, _UNSET) != new_fixed.get(name, _UNSET):
                out.append(("space", f"fixed {name} {_show(fixed.get(name, _UNSET))} -> "
                                     f"{_show(new_fixed.get(name, _UNSET))}"))
        return out


_UNSET = object()


def _show(value: Any) -> str:
    if value is _UNSET:
        return "(not fixed)"
    if isinstance(value, tuple):
        value = list(value)
    return repr(value) if isinstance(value, str) else str(value)


def _show_dim(d: Mapping[str, Any] | None) -> str:
    if d is None:
        return "(not searched)"
    if d["kind"] == "categorical":
        return f"{d['choices']}"
    return f"[{d['low']:g}, {d['high']:g}] ({d['kind']})"


#: Packages a sampler needs beyond Optuna (all declared in pyproject.toml; checked so that a broken
#: install is one line at ``study create``, not a failure in every trial).
SAMPLER_PACKAGES = {"qmc": ("scipy",), "gp": ("scipy", "torch"), "cmaes": ("cmaes",)}


def _check_sampler_packages(sampler: str) -> None:
    import importlib.util

    missing = [m for m in SAMPLER_PACKAGES.get(sampler, ()) if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"the {sampler} sampler needs {', '.join(missing)}: pip install {' '.join(missing)}")


# -- samplers and pruners --------------------------------------------------------------------

SamplerFactory = Callable[[StudySpec, int], optuna.samplers.BaseSampler]
PrunerFactory = Callable[[StudySpec], optuna.pruners.BasePruner]


def _tpe(spec: StudySpec, seed: int) -> optuna.samplers.BaseSampler:
    opts = {"n_startup_trials": 10, "multivariate": True, "constant_liar": True, **spec.sampler_options}
    return optuna.samplers.TPESampler(seed=seed, **opts)


def _cmaes(spec: StudySpec, seed: int) -> optuna.samplers.BaseSampler:
    return optuna.samplers.CmaEsSampler(seed=seed, **spec.sampler_options)


def _grid(spec: StudySpec, seed: int) -> optuna.samplers.BaseSampler:
    # One grid order for every worker, whatever its sampler seed: GridSampler shuffles its grid by
    # its seed and gives trial k the k-th point of its own order, so that workers of different seeds
    # (and a worker restarted after a stop) ran some points twice and others never (2026-12-24:
    # HumanoidStandup's n_exp sweep on two workers, n_exp 2000 twice and 500 not at all).
    return optuna.samplers.GridSampler(spec.space.grid, seed=0, **spec.sampler_options)


SAMPLERS: dict[str, SamplerFactory] = {
    "tpe": _tpe,
    "random": lambda spec, seed: optuna.samplers.RandomSampler(seed=seed, **spec.sampler_options),
    "qmc": lambda spec, seed: optuna.samplers.QMCSampler(seed=seed, scramble=True, **spec.sampler_options),
    "gp": lambda spec, seed: optuna.samplers.GPSampler(seed=seed, **spec.sampler_options),
    "cmaes": _cmaes,
    "grid": _grid,
}


def _hyperband(spec: StudySpec) -> optuna.pruners.BasePruner:
    opts = {
        "min_resource": spec.eval_every,
        "max_resource": len(spec.seeds) * (spec.budget + 1),
        "reduction_factor": 3,
        **spec.pruner_options,
    }
    return optuna.pruners.HyperbandPruner(**opts)


PRUNERS: dict[str, PrunerFactory] = {
    "none": lambda spec: optuna.pruners.NopPruner(**spec.pruner_options),
    # no pruning on the first five evaluations: the first (step 0) is the untrained or just pretrained policy
    "median": lambda spec: optuna.pruners.MedianPruner(
        **{"n_startup_trials": 5, "n_warmup_steps": 5 * spec.eval_every, **spec.pruner_options}
    ),
    "halving": lambda spec: optuna.pruners.SuccessiveHalvingPruner(
        **{"min_resource": spec.eval_every, "reduction_factor": 3, **spec.pruner_options}
    ),
    "hyperband": _hyperband,
}


def make_sampler(spec: StudySpec, seed: int) -> optuna.samplers.BaseSampler:
    return SAMPLERS[spec.sampler](spec, seed)


def make_pruner(spec: StudySpec) -> optuna.pruners.BasePruner:
    return PRUNERS[spec.pruner](spec)
