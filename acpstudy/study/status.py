"""``study status`` and ``study list``: read from the storage only what they show.

Nothing here imports the pipelines (torch, Stable-Baselines3: 2 s and 220 MB before the first
line): the study's definition is read as the stored dictionary, and the trials through
:mod:`acpstudy.storage.queries` (counts, times, the best trial alone), so that a study of
10,000 trials answers in about a second.
"""

from __future__ import annotations

import difflib
import statistics
import time
from dataclasses import dataclass, field
from typing import Any

import optuna
from optuna.trial import TrialState

from ..errors import ConfigError
from ..storage import open_storage, redact
from ..storage.queries import (
    best_trial,
    carried_seeds_in_flight,
    complete_trial_seconds,
    trial_attr,
    trial_counts,
    trial_times,
)
from .names import SPEC_ATTR

__all__ = ["StudyStatus", "find_study", "list_studies", "study_status"]


def find_study(storage: Any, name: str, storage_url: str | None) -> optuna.Study:
    """The study ``name`` of ``storage``, or a one-line error naming the close matches."""
    names = [s.study_name for s in storage.get_all_studies()]
    if name not in names:
        close = difflib.get_close_matches(name, names, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else (f"; it holds {', '.join(names)}" if names else "")
        raise ConfigError(f"no study {name!r} in {redact(storage_url or 'sqlite:///acpstudy.db')}{hint}")
    return optuna.load_study(study_name=name, storage=storage)


def raw_spec(study: optuna.Study) -> dict[str, Any]:
    raw = study.user_attrs.get(SPEC_ATTR)
    if not isinstance(raw, dict):
        raise ConfigError(f"study {study.study_name!r} was not created by acpstudy (no {SPEC_ATTR} attribute)")
    return raw


@dataclass(frozen=True)
class StudyStatus:
    name: str
    task: str
    method: str
    storage: str
    counts: dict[str, int]
    best: dict[str, Any] | None
    mean_trial_seconds: float | None  #: its seeds' wall time, carried and resumed ones in full
    running: list[dict[str, Any]]  #: number, seconds, and in_flight: the worker's last word on its seed
    carried: list[dict[str, Any]]  #: retries waiting or running with the seeds a stopped run finished
    sampler: str
    pruner: str
    seeds: list[int]
    budget: int
    miss_value: str = "budget"  #: how a missed seed counts (StudySpec.miss_value)
    waiting: list[int] = field(default_factory=list)  #: the WAITING trials' numbers

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def study_status(study_name: str, storage_url: str | None = None) -> StudyStatus:
    """Trials by state, the best trial, mean time per COMPLETE trial and the running ones."""
    storage = open_storage(storage_url, heartbeat=False, create=False, write=False)
    study = find_study(storage, study_name, storage_url)
    spec = raw_spec(study)
    counts = {s.name: n for s, n in trial_counts(study).items()}
    times = trial_times(study, (TrialState.RUNNING,))
    durations = complete_trial_seconds(study)
    best = None
    b = best_trial(study)
    if b is not None:
        best = {
            "number": b.number,
            "value": b.value,
            "params": b.user_attrs.get("params", b.params),
            "per_seed": b.user_attrs.get("per_seed", []),
            "reached": b.user_attrs.get("reached"),
        }
    now = time.time()
    in_flight = {n: v for n, _, v in trial_attr(study, "in_flight", (TrialState.RUNNING,)) if isinstance(v, dict)}
    running = [
        {"number": t.number, "seconds": now - t.start.timestamp() if t.start else None,
         "in_flight": in_flight.get(t.number)}
        for t in times
    ]
    return StudyStatus(
        name=study_name,
        task=str(spec.get("task")),
        method=str(spec.get("method")),
        storage=redact(storage_url or "sqlite:///acpstudy.db"),
        counts=counts,
        best=best,
        mean_trial_seconds=statistics.fmean(durations) if durations else None,
        running=running,
        carried=carried_seeds_in_flight(study),
        sampler=str(spec.get("sampler", "tpe")),
        pruner=str(spec.get("pruner", "none")),
        seeds=list(spec.get("seeds", [])),
        budget=int(spec.get("budget", 0)),
        miss_value=str(spec.get("miss_value", "budget")),
        waiting=[t.number for t in trial_times(study, (TrialState.WAITING,))],
    )


def list_studies(storage_url: str | None = None) -> list[dict[str, Any]]:
    """Each study's name, task, method, purpose, trial count and count per state (counted, not
    loaded): ``finished`` (COMPLETE or PRUNED), ``running``, ``waiting`` (retries and enqueued
    trials a worker has yet to take; their numbers in ``waiting_trials``) and ``failed``."""
    storage = open_storage(storage_url, heartbeat=False, create=False, write=False)
    out = []
    for s in storage.get_all_studies():
        spec = s.user_attrs.get(SPEC_ATTR, {})
        study = optuna.load_study(study_name=s.study_name, storage=storage)
        counts = trial_counts(study)
        out.append(
            {
                "name": s.study_name,
                "task": spec.get("task"),
                "method": spec.get("method"),
                "purpose": spec.get("purpose"),
                "trials": sum(counts.values()),
                "finished": counts[TrialState.COMPLETE] + counts[TrialState.PRUNED],
                "running": counts[TrialState.RUNNING],
                "waiting": counts[TrialState.WAITING],
                "failed": counts[TrialState.FAIL],
                "waiting_trials": [t.number for t in study.get_trials(deepcopy=False, states=(TrialState.WAITING,))]
                if counts[TrialState.WAITING] else [],
            }
        )
    return out
