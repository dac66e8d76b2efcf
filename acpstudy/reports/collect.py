"""Read the studies of a storage into what the reports need (re-evaluation: :mod:`.reeval`).

A method of a task is represented by the best COMPLETE trial of its tuning studies, re-run on
fresh seeds (1000, 1001, 1002 by default: the searches use 0, 1, 2) so that a table is not the
lucky maximum of a search. The re-evaluation is a study of its own, ``<study>.reeval-t<trial>``
(purpose ``reeval``), whose single trial has every parameter fixed to the best trial's values; it
is stored next to its source and reused by later exports.

Nothing here raises on a study it cannot use: each problem becomes a line of
:attr:`Collection.problems`, and the tables mark what is missing.

Reading imports no pipeline (torch, Stable-Baselines3: 220 MB before the first study): a study
is read as :class:`StudyInfo`, from its stored definition and task, and its best trial alone
(:func:`~acpstudy.storage.queries.best_trial`); only re-evaluation builds full specs.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from ..errors import ConfigError
from ..methods import ABLATIONS, ACP
from ..records import SeedCurve, SeedResult, SeedSummary, dict_changes, penalised_steps
from ..storage import open_storage, redact
from ..storage.queries import best_trial, trial_counts
from ..study.names import SPEC_ATTR
from .targets import expert_identity, one_expert_per_task, one_target_per_task, superseded

if TYPE_CHECKING:
    from ..study.spec import StudySpec

__all__ = ["Collection", "MethodResult", "StudyInfo", "SweepResult", "collect", "reeval_name", "reeval_spec"]

REEVAL_SEEDS = (1000, 1001, 1002)


@dataclass(frozen=True)
class StudyInfo:
    """What the reports need of a study's stored definition (``acpstudy.spec``)."""

    task: str
    method: str
    purpose: str
    grid: dict[str, list[Any]]  #: the gridded (categorical) dimensions: name -> values
    target: float | None  #: G_tar the study ran to (the stored task's, or the user's)
    budget: int | None = None  #: fine-tuning steps per seed (None: a definition without one)
    expert: str | None = None  #: what its pretraining learned from (:func:`.targets.expert_identity`)
    seeds: frozenset[int] = frozenset()  #: the seeds every trial runs (a re-evaluation's 1000, 1001, ...)

    @classmethod
    def read(cls, spec: Any, task: Any) -> StudyInfo:
        """From the raw attributes; KeyError, TypeError or ValueError for a corrupted one."""
        if not isinstance(spec, dict):
            raise TypeError(f"expected a mapping, got {type(spec).__name__}")
        for key in ("task", "method", "purpose"):
            if not isinstance(spec[key], str):
                raise TypeError(f"{key} is not a string")
        grid = {d["name"]: list(d["choices"]) for d in spec["space"]["dimensions"] if d["kind"] == "categorical"}
        target = spec.get("target")
        if target is None and isinstance(task, dict):
            target = task.get("target_return")
        budget = spec.get("budget")
        return cls(spec["task"], spec["method"], spec["purpose"], grid, None if target is None else float(target),
                   None if budget is None else int(budget), seeds=frozenset(int(s) for s in spec.get("seeds") or ()))


@dataclass(frozen=True)
class MethodResult(SeedSummary):
    """One method on one task: the per-seed records of its (re-evaluated) best trial."""

    task: str
    method: str
    study: str  #: the tuning study
    trial: int  #: the best trial's number in it
    per_seed: tuple[SeedResult, ...]
    curves: tuple[SeedCurve, ...]
    reevaluated: bool  #: False: the search trial itself (no re-evaluation stored or run)
    source: str  #: the study the per-seed records come from (tuning or re-evaluation)
    params: dict[str, Any] = field(default_factory=dict)
    target: float | None = None  #: G_tar of the study
    trials: int = 1  #: finished (COMPLETE, PRUNED) trials of the tuning study the best one came from
    budget: int | None = None  #: the study's fine-tuning budget per seed

    def penalised(self) -> list[float] | None:
        """Every seed's n_tot, a missed one at n_exp + n_rol + the budget: the tables' penalised
        rule whatever the study's miss rule (under ``shortfall`` a miss's objective value is larger,
        to rank misses in a search; a table compares steps). Without a stored budget, the stored
        values (the budget rule, the only one before the shortfall rule); None without those."""
        if not self.per_seed:
            return None
        if self.budget is not None:
            return [float(penalised_steps(s.n_tot, s.n_exp, s.n_rol, s.reached, self.budget)) for s in self.per_seed]
        if any(s.value is None for s in self.per_seed):
            return None
        return self.values("value")

    def penalised_mean(self) -> float | None:
        v = self.penalised()
        return None if v is None else statistics.fmean(v)


@dataclass(frozen=True)
class SweepResult:
    """A grid study over ``parameter``: per grid value, the per-seed records."""

    task: str
    method: str
    study: str
    parameter: str
    points: tuple[tuple[float, tuple[dict[str, Any], ...]], ...]  #: (value, per-seed records), sorted
    target: float


@dataclass
class Collection:
    storage: str
    results: dict[tuple[str, str], MethodResult] = field(default_factory=dict)  #: (task, method)
    sweeps: list[SweepResult] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    studies: dict[str, StudyInfo] = field(default_factory=dict)  #: every readable acpstudy study
    #: per task with an ablation study, every COMPLETE trial of its ACP studies (tuning and
    #: re-evaluation): what an ablation is paired with, the same configuration on the same seeds
    acp_runs: dict[str, list[MethodResult]] = field(default_factory=dict)

    @property
    def tasks(self) -> list[str]:
        return sorted({task for task, _ in self.results})


def _per_seed(trial: FrozenTrial, where: str, problems: list[str]) -> tuple[SeedResult, ...] | None:
    raw = trial.user_attrs.get("per_seed")
    try:
        if not isinstance(raw, list) or not raw:
            raise TypeError("not a non-empty list")
        return tuple(SeedResult.from_dict(s) for s in raw)
    except (KeyError, TypeError, ValueError):
        problems.append(f"{where}: trial {trial.number} has no readable per_seed attribute; skipped")
        return None


def _curves(trial: FrozenTrial, where: str, problems: list[str]) -> tuple[SeedCurve, ...]:
    raw = trial.user_attrs.get("curves", [])
    ok = []
    for c in raw if isinstance(raw, list) else []:
        try:
            ok.append(SeedCurve.from_dict(c))
        except (TypeError, KeyError, ValueError):
            continue
    if len(ok) != (len(raw) if isinstance(raw, list) else 1):
        problems.append(f"{where}: trial {trial.number} has a corrupted curves attribute; its learning curves "
                        "are left out of the figures")
    return tuple(ok)


def _best(study: optuna.Study) -> FrozenTrial | None:
    """The best COMPLETE trial (ties: the lowest number), read alone: a study's other trials,
    thousands with their curves, are not loaded."""
    return best_trial(study)


def reeval_name(study: str, trial: int) -> str:
    return f"{study}.reeval-t{trial}"


def reported_studies(summaries: Iterable[Any], problems: list[str], *, tasks: Iterable[str] | None = None,
                     storage: str = "the storage") -> dict[str, StudyInfo]:
    """The studies the tables report (of ``tasks`` only, if given), by name: acpstudy's, not
    superseded, readable, at their task's one G_tar and on its one expert; the others are named in
    ``problems``."""
    specs: dict[str, StudyInfo] = {}
    wanted, present = (None if tasks is None else set(tasks)), set()
    for s in summaries:
        raw = s.user_attrs.get(SPEC_ATTR)
        if raw is None:
            continue  # a study of someone else's (not ours to report)
        task = raw.get("task") if isinstance(raw, dict) else None
        if wanted is not None and task not in wanted:
            present.add(str(task))  # another task's study: not read, nor named in the problems
            continue
        if superseded(s, problems):
            continue
        try:
            specs[s.study_name] = dataclasses.replace(StudyInfo.read(raw, s.user_attrs.get("acpstudy.task")),
                                                      expert=expert_identity(s.user_attrs))
        except (ConfigError, KeyError, TypeError, ValueError) as exc:
            problems.append(f"study {s.study_name}: unreadable {SPEC_ATTR} attribute ({exc}); skipped")
    if wanted is not None and not specs:
        problems.append(f"no studies of {', '.join(sorted(wanted))} in {storage} "
                        f"(its tasks: {', '.join(sorted(present)) or 'none'})")
    return one_expert_per_task(one_target_per_task(specs, problems), problems)


def collect(storage_url: str | None, tasks: Iterable[str] | None = None) -> Collection:
    """Every usable result in the storage (of ``tasks`` only, if given); problems are recorded,
    never raised."""
    storage = open_storage(storage_url, heartbeat=False, create=False, write=False)
    out = Collection(storage=redact(storage_url or "sqlite:///acpstudy.db"))
    summaries = storage.get_all_studies()
    if not summaries:
        out.problems.append(f"no studies in {out.storage}")
        return out
    specs = reported_studies(summaries, out.problems, tasks=tasks, storage=out.storage)
    out.studies = specs
    if not specs:
        out.problems.append(f"no acpstudy studies in {out.storage}")
    reevals = {name: spec for name, spec in specs.items() if spec.purpose == "reeval"}
    searched: dict[tuple[str, str], int] = {}  # finished trials of every tuning study of a cell
    for name, spec in sorted(specs.items()):
        study = optuna.load_study(study_name=name, storage=storage)
        if spec.purpose == "sweep":
            sweep = _sweep(study, spec, out.problems)
            if sweep is not None:
                out.sweeps.append(sweep)
            continue
        if spec.purpose != "tune":
            continue
        best = _best(study)
        if best is None:
            out.problems.append(f"study {name} ({spec.task}, {spec.method}): no COMPLETE trial yet")
            continue
        result = _method_result(storage, study, spec, best, reevals, out.problems)
        if result is None:
            continue
        key = (spec.task, spec.method)
        searched[key] = searched.get(key, 0) + result.trials
        old = out.results.get(key)
        if old is None or _rank(result) < _rank(old):
            out.results[key] = result
    # A cell is the best of its tuning studies (the default pass and a search beside it, say), and
    # its trial count is theirs together: methods are compared at the trials they were given.
    out.results = {key: dataclasses.replace(r, trials=searched[key]) for key, r in out.results.items()}
    out.acp_runs = _acp_runs(storage, specs, out.problems)
    return out


def _acp_runs(storage: Any, specs: dict[str, StudyInfo], problems: list[str]) -> dict[str, list[MethodResult]]:
    """Every COMPLETE trial of the ACP studies (tuning, re-evaluation) of the tasks that have an
    ablation study, as results without curves; the other tasks' studies are not read."""
    ablated = {spec.task for spec in specs.values() if spec.method in ABLATIONS and spec.purpose == "tune"}
    runs: dict[str, list[MethodResult]] = {}
    for name, spec in sorted(specs.items()):
        if spec.task not in ablated or spec.method != ACP or spec.purpose not in ("tune", "reeval"):
            continue
        study = optuna.load_study(study_name=name, storage=storage)
        for trial in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            per_seed = _per_seed(trial, f"study {name}", problems)
            if per_seed is not None:
                runs.setdefault(spec.task, []).append(MethodResult(
                    task=spec.task, method=ACP, study=name, trial=trial.number, per_seed=per_seed, curves=(),
                    reevaluated=spec.purpose == "reeval", source=name,
                    params=dict(trial.user_attrs.get("params", trial.params)), target=spec.target,
                    budget=spec.budget))
    return runs


def _rank(r: MethodResult) -> tuple[int, int, int, float]:
    """Re-evaluated first; then more seeds first (a screening search's one-seed trial is a cell only
    once re-evaluated); then every seed reached, by n_tot; then by the penalised mean (a search
    trial that reached on 2 of 3 seeds beats a default pass that reached on none)."""
    pen = r.mean("n_tot") if r.reached else r.penalised_mean()
    return (0 if r.reevaluated else 1, -len(r.per_seed), 0 if r.reached else 1, math.inf if pen is None else pen)


def _method_result(storage: Any, study: optuna.Study, spec: StudyInfo, best: FrozenTrial,
                   reevals: dict[str, StudyInfo], problems: list[str]) -> MethodResult | None:
    name = study.study_name
    source, trial, reevaluated = name, best, False
    rname = reeval_name(name, best.number)
    if rname in reevals:
        rstudy = optuna.load_study(study_name=rname, storage=storage)
        rbest = _best(rstudy)
        other = config_change(best, rbest) if rbest is not None else ""
        if rbest is None:
            problems.append(f"study {rname}: the re-evaluation has no COMPLETE trial; using the search trial")
        elif other:  # e.g. a task default changed between the search and its re-evaluation
            problems.append(f"study {rname}: ran another configuration than trial {best.number} of {name} "
                            f"({other}); not a re-evaluation of it, using the search trial")
        else:
            source, trial, reevaluated = rname, rbest, True
    per_seed = _per_seed(trial, f"study {source}", problems)
    if per_seed is None:
        return None
    return MethodResult(
        task=spec.task, method=spec.method, study=name, trial=best.number, per_seed=per_seed,
        curves=_curves(trial, f"study {source}", problems), reevaluated=reevaluated, source=source,
        params=dict(best.user_attrs.get("params", best.params)), target=spec.target,
        trials=sum(trial_counts(study).get(s, 0) for s in (TrialState.COMPLETE, TrialState.PRUNED)), budget=spec.budget,
    )


def config_change(first: FrozenTrial, trial: FrozenTrial, param: str = "") -> str:
    """How ``trial``'s recorded configuration differs from ``first``'s outside the swept ``param``
    (e.g. a task default changed between them: ``"obs_min_std 0.1 against 0.0"``); "" where they
    agree or either predates the record."""
    a, b = first.user_attrs.get("config"), trial.user_attrs.get("config")
    if not a or not b:
        return ""
    swept = param.rsplit(".", 1)[-1] if param else None
    changes = [c for c in dict_changes(a, b) if c.key.rsplit(".", 1)[-1] != swept]
    return ", ".join(f"{c.key} {c.now} against {c.recorded}" for c in changes)


def _sweep(study: optuna.Study, spec: StudyInfo, problems: list[str]) -> SweepResult | None:
    grid = spec.grid
    if len(grid) != 1:
        problems.append(f"study {study.study_name}: a sweep must grid exactly one parameter; skipped")
        return None
    (param,) = grid
    points: dict[float, list[dict[str, Any]]] = {}
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    ran: dict[float, int] = {}  # a point's first trial: a second one of the same point is not more seeds
    for t in complete:
        params = t.user_attrs.get("params", {})
        if param not in params:
            continue
        other = config_change(complete[0], t, param)
        if other:
            problems.append(f"study {study.study_name}: trial {t.number} ran another configuration than trial "
                            f"{complete[0].number} ({other}); left out of the sweep")
            continue
        if float(params[param]) in ran:
            problems.append(f"study {study.study_name}: trial {t.number} ran {param} = {params[param]} again "
                            f"(trial {ran[float(params[param])]}); left out of the sweep")
            continue
        ran[float(params[param])] = t.number
        per_seed = _per_seed(t, f"study {study.study_name}", problems)
        if per_seed is None:
            continue
        curves = _curves(t, f"study {study.study_name}", problems)
        # sweeps.json echoes the records as stored (older ones lack later keys), checked above
        stored = t.user_attrs["per_seed"]
        for record, raw, curve in zip(per_seed, stored, curves or [None] * len(per_seed)):
            start = curve.mean[0] if curve is not None and curve.steps[0] == 0 else None
            points.setdefault(float(params[param]), []).append(
                {**raw, "initial_return": start if start is not None else record.pretrained_return})
    if not points:
        problems.append(f"study {study.study_name}: no COMPLETE sweep trial yet")
        return None
    target = spec.target
    return SweepResult(task=spec.task, method=spec.method, study=study.study_name, parameter=param,
                       points=tuple((v, tuple(points[v])) for v in sorted(points)), target=float(target or math.nan))


# -- re-evaluation ---------------------------------------------------------------------------


def reeval_spec(spec: StudySpec, best: FrozenTrial, seeds: Iterable[int]) -> StudySpec:
    """Every parameter fixed to the best trial's true values, fresh seeds, purpose ``reeval``, no search."""
    from ..objectives import SearchSpace

    params = dict(best.user_attrs.get("params", {}))
    if not params and best.params:
        raise ConfigError(f"trial {best.number} has no params attribute to re-evaluate")
    fixed = {**spec.space.fixed, **{k: v for k, v in params.items() if k != "tau_fraction"}}
    return dataclasses.replace(spec, space=SearchSpace((), fixed), seeds=tuple(seeds), sampler="random",
                               sampler_options={}, pruner="none", pruner_options={}, purpose="reeval")
