"""``study enqueue``: another study's trial as the next trial of a search.

A search of one method starts from what a search of another found (ACP's search from AP's best
actor settings, AP's from ACP's): the source trial's true values of the parameters this study
searches, this study's defaults for the rest, clipped into its bounds. The enqueued trial is one
of the study's trials (``--n-trials`` counts it), so two searches compared cell by cell keep the
same trial count.
"""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import dataclass
from typing import Any

import optuna
from optuna.trial import TrialState

from ..errors import ConfigError
from ..storage.queries import best_trial, trial_attr
from .drop import drop_waiting
from .service import load_study

__all__ = ["Enqueued", "enqueue_from"]


@dataclass(frozen=True)
class Enqueued:
    study: str
    source: str  #: "<study> trial <n>"
    carried: dict[str, Any]  #: true values taken from the source trial
    defaults: tuple[str, ...]  #: parameters the source trial has no value of: this study's defaults
    clipped: tuple[str, ...]  #: carried values moved into this study's bounds
    duplicate: bool  #: the same point already waits or ran in the study: nothing enqueued
    earlier: str = ""  #: with ``once``: the origin of the trial the study took from the source before


def enqueue_from(name: str, source: str, storage_url: str | None, *, trial: int | None = None,
                 once: bool = False) -> Enqueued:
    """Enqueue in study ``name`` the ``trial`` of study ``source`` (default: its best COMPLETE
    trial); both studies of one storage and one task. ``once``: nothing where ``name`` already took
    a trial of ``source`` (whose best may have changed since)."""
    study, spec = load_study(name, storage_url, write=True)
    src, src_spec = load_study(source, storage_url, write=True)
    if src_spec.task != spec.task:
        raise ConfigError(f"study {source!r} is of task {src_spec.task}, study {name!r} of {spec.task}: "
                          "a trial is carried within one task")
    if not spec.space.dimensions:
        raise ConfigError(f"study {name!r} searches no parameter: there is nothing to enqueue")
    chosen = _source_trial(src, trial)
    values = chosen.user_attrs.get("params")
    if not isinstance(values, dict):
        raise ConfigError(f"trial {chosen.number} of study {source!r} has no recorded parameters")
    carried = {d.name: values[d.name] for d in spec.space.dimensions  # None: "off", where it is a choice
               if d.name in values and (values[d.name] is not None or d.kind == "categorical")}
    point = spec.point(carried)
    tau_bound = spec.tau_bound(carried)
    clipped = tuple(d.name for d in spec.space.dimensions
                    if d.name in carried and _outside(d, carried[d.name], tau_bound))
    origin = f"{source} trial {chosen.number}"
    earlier = _taken_from(study, source) if once else ""
    if earlier:
        return Enqueued(study=name, source=origin, carried=carried, defaults=(), clipped=(), duplicate=True,
                        earlier=earlier)
    duplicate = _already_there(study, point)
    if not duplicate:
        token = uuid.uuid4().hex  # which of the point's trials is this enqueue's
        study.enqueue_trial(point, user_attrs={"origin": f"enqueued from {origin}", "enqueue_id": token})
        duplicate = _keep_first(study, name, storage_url, point, origin, token)
    return Enqueued(study=name, source=origin, carried=carried,
                    defaults=tuple(d.name for d in spec.space.dimensions if d.name not in carried),
                    clipped=clipped, duplicate=duplicate)


def _source_trial(study: optuna.Study, number: int | None) -> optuna.trial.FrozenTrial:
    if number is None:
        best = best_trial(study)
        if best is None:
            raise ConfigError(f"study {study.study_name!r} has no COMPLETE trial to carry")
        return best
    found = [t for t in study.get_trials(deepcopy=False) if t.number == number]
    if not found:
        raise ConfigError(f"study {study.study_name!r} has no trial {number}")
    if found[0].state != TrialState.COMPLETE:
        raise ConfigError(f"trial {number} of study {study.study_name!r} is {found[0].state.name}, not COMPLETE")
    return found[0]


def _outside(d: Any, value: Any, tau_bound: float | None) -> bool:
    """Whether the true ``value`` lies outside the dimension's bounds (and so is clipped)."""
    if d.kind == "categorical":
        return value not in d.choices
    x = float(value) / tau_bound if d.kind == "tau_fraction" and tau_bound else float(value)
    return not d.low <= x <= d.high


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(b)))
    return bool(a == b)


def _taken_from(study: optuna.Study, source: str) -> str:
    """The origin of the study's first trial enqueued from study ``source``, else ""."""
    prefix = f"enqueued from {source} trial "
    return next((f"trial {n}, {v}" for n, _, v in trial_attr(study, "origin", tuple(TrialState))
                 if isinstance(v, str) and v.startswith(prefix)), "")


def _holding(study: optuna.Study, point: dict[str, Any]) -> list[optuna.trial.FrozenTrial]:
    """The study's trials of the point, waiting (by their fixed parameters) or run, by number."""
    found = []
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.WAITING:
            fixed = t.system_attrs.get("fixed_params", {})
            if all(_same(fixed.get(k), v) for k, v in point.items()):
                found.append(t)
        elif t.params and all(_same(t.params.get(k), v) for k, v in point.items()):
            found.append(t)
    return sorted(found, key=lambda t: t.number)


def _already_there(study: optuna.Study, point: dict[str, Any]) -> bool:
    """The point waits in the study's queue or a trial ran it (Optuna's ``skip_if_exists``, said)."""
    return bool(_holding(study, point))


def _keep_first(study: optuna.Study, name: str, storage_url: str | None, point: dict[str, Any],
                origin: str, token: str) -> bool:
    """After the enqueue: two enqueues of one point that both found the study without it (two queues
    at the same moment) leave the point's first trial and drop the later waiting ones; True where
    this enqueue's trial (``token``) is not the first."""
    first, *later = _holding(study, point)
    for t in later:
        if t.state == TrialState.WAITING:
            with contextlib.suppress(ConfigError):  # the other enqueue dropped it, or a worker took it
                drop_waiting(name, storage_url, t.number, f"a second enqueue of {origin} (trial {first.number} "
                             "holds the point)")
    return first.user_attrs.get("enqueue_id") != token
