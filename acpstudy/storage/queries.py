"""What ``study status``, ``study list`` and ``export`` need from a study, read without its trials.

``Study.get_trials()`` loads every trial with all its attributes; at 10,000 trials of acpstudy's
records (per-seed results, learning curves, provenance) that is over a gigabyte and half a
minute. On an RDB storage these functions ask SQL for exactly what they need (counts, times,
the best trial's id) and load single trials only; on other storages (journal) they fall back
to Optuna's API.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from typing import Any

import optuna
from optuna.storages import RDBStorage
from optuna.trial import FrozenTrial, TrialState

__all__ = ["TrialTimes", "best_trial", "carried_seeds_in_flight", "complete_trial_seconds", "rdb_backend",
           "trial_attr", "trial_counts", "trial_times"]


@dataclass(frozen=True)
class TrialTimes:
    """One trial's number, state and times (naive local datetimes, as Optuna returns them)."""

    number: int
    state: TrialState
    start: datetime.datetime | None
    complete: datetime.datetime | None


def rdb_backend(storage: Any) -> RDBStorage | None:
    """The RDBStorage behind ``storage`` (Optuna wraps it in a cache), else None."""
    backend = getattr(storage, "_backend", storage)
    return backend if isinstance(backend, RDBStorage) else None


def _local(utc: datetime.datetime | None) -> datetime.datetime | None:
    """Optuna's RDB columns hold naive UTC; FrozenTrial holds naive local time."""
    if utc is None:
        return None
    return utc.replace(tzinfo=datetime.timezone.utc).astimezone().replace(tzinfo=None)


def trial_counts(study: optuna.Study) -> dict[TrialState, int]:
    """The number of trials in each state (every state present, zeros included)."""
    counts = dict.fromkeys(TrialState, 0)
    rdb = rdb_backend(study._storage)
    if rdb is None:
        for t in study.get_trials(deepcopy=False):
            counts[t.state] += 1
        return counts
    import sqlalchemy
    from optuna.storages._rdb import models

    table = models.TrialModel.__table__
    query = (
        sqlalchemy.select(table.c.state, sqlalchemy.func.count())
        .where(table.c.study_id == study._study_id)
        .group_by(table.c.state)
    )
    with rdb.engine.connect() as conn:
        for state, n in conn.execute(query):
            counts[state if isinstance(state, TrialState) else TrialState[state]] += int(n)
    return counts


def trial_times(study: optuna.Study, states: tuple[TrialState, ...]) -> list[TrialTimes]:
    """Number, state and start/complete times of the trials in ``states``, by number."""
    rdb = rdb_backend(study._storage)
    if rdb is None:
        return [
            TrialTimes(t.number, t.state, t.datetime_start, t.datetime_complete)
            for t in study.get_trials(deepcopy=False, states=states)
        ]
    import sqlalchemy
    from optuna.storages._rdb import models

    table = models.TrialModel.__table__
    query = (
        sqlalchemy.select(table.c.number, table.c.state, table.c.datetime_start, table.c.datetime_complete)
        .where(table.c.study_id == study._study_id, table.c.state.in_(states))
        .order_by(table.c.number)
    )
    with rdb.engine.connect() as conn:
        rows = conn.execute(query).all()
    return [
        TrialTimes(int(n), s if isinstance(s, TrialState) else TrialState[s], _local(start), _local(done))
        for n, s, start, done in rows
    ]


def complete_trial_seconds(study: optuna.Study) -> list[float]:
    """Each COMPLETE trial's time: its seeds' recorded wall time (those a retry carried from a
    stopped run, and the part of a seed before it resumed from a checkpoint, included), else its
    start to end. A retried trial's own start to end holds only what it ran itself: a trial of
    three 1e6-step seeds, two of them carried and one resumed at 848k, is 11 minutes by its times
    and 2.4 hours of its seeds."""
    rdb = rdb_backend(study._storage)
    if rdb is None:
        done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        return [_seconds(t.user_attrs.get("per_seed"), t.datetime_start, t.datetime_complete) for t in done]
    import json

    import sqlalchemy
    from optuna.storages._rdb import models

    trials, attrs = models.TrialModel.__table__, models.TrialUserAttributeModel.__table__
    query = (
        sqlalchemy.select(trials.c.datetime_start, trials.c.datetime_complete, attrs.c.value_json)
        .select_from(trials.outerjoin(attrs, (attrs.c.trial_id == trials.c.trial_id) & (attrs.c.key == "per_seed")))
        .where(trials.c.study_id == study._study_id, trials.c.state == TrialState.COMPLETE)
        .order_by(trials.c.number)
    )
    with rdb.engine.connect() as conn:
        rows = conn.execute(query).all()
    return [_seconds(None if v is None else json.loads(v), start, done) for start, done, v in rows]


def _seconds(per_seed: Any, start: datetime.datetime | None, done: datetime.datetime | None) -> float:
    walls = [s.get("wall_seconds") for s in per_seed or [] if isinstance(s, dict)]
    seconds = sum(v for w in walls if isinstance(w, dict) for v in w.values() if isinstance(v, (int, float)))
    if seconds > 0:
        return float(seconds)
    return (done - start).total_seconds() if start is not None and done is not None else 0.0


def trial_attr(study: optuna.Study, key: str, states: tuple[TrialState, ...]) -> list[tuple[int, TrialState, Any]]:
    """``(number, state, value)`` of the user attribute ``key`` of the trials in ``states`` that
    have it, by number (on an RDB storage one query, not the trials)."""
    rdb = rdb_backend(study._storage)
    if rdb is None:
        return [(t.number, t.state, t.user_attrs[key]) for t in study.get_trials(deepcopy=False, states=states)
                if key in t.user_attrs]
    import json

    import sqlalchemy
    from optuna.storages._rdb import models

    trials, attrs = models.TrialModel.__table__, models.TrialUserAttributeModel.__table__
    query = (
        sqlalchemy.select(trials.c.number, trials.c.state, attrs.c.value_json)
        .join(attrs, attrs.c.trial_id == trials.c.trial_id)
        .where(trials.c.study_id == study._study_id, attrs.c.key == key, trials.c.state.in_(states))
        .order_by(trials.c.number)
    )
    with rdb.engine.connect() as conn:
        return [(int(n), s if isinstance(s, TrialState) else TrialState[s], json.loads(v))
                for n, s, v in conn.execute(query).all()]


def carried_seeds_in_flight(study: optuna.Study) -> list[dict[str, Any]]:
    """The WAITING and RUNNING retries that carry seeds a stopped run finished (the ``resumed``
    user attribute): ``number``, ``state``, the carried ``seeds`` and how many ``reached``."""
    out = []
    for number, state, carried in trial_attr(study, "resumed", (TrialState.WAITING, TrialState.RUNNING)):
        seeds = [s for s in (carried or {}).get("per_seed", []) if isinstance(s, dict)]
        if seeds:
            out.append({"number": number, "state": state.name, "seeds": [s.get("seed") for s in seeds],
                        "reached": sum(bool(s.get("reached")) for s in seeds)})
    return out


def best_trial(study: optuna.Study) -> FrozenTrial | None:
    """The COMPLETE trial of the lowest value (ties: the lowest number), or None; minimising
    studies only, as acpstudy's are."""
    rdb = rdb_backend(study._storage)
    if rdb is None:
        done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.value is not None]
        return min(done, key=lambda t: (t.value, t.number)) if done else None
    import sqlalchemy
    from optuna.storages._rdb import models

    trials, values = models.TrialModel.__table__, models.TrialValueModel.__table__
    finite = models.TrialValueModel.TrialValueType.FINITE
    kind_order = sqlalchemy.case(  # -inf, finite values, +inf
        (values.c.value_type == models.TrialValueModel.TrialValueType.INF_NEG, -1),
        (values.c.value_type == finite, 0),
        else_=1,
    )
    query = (
        sqlalchemy.select(trials.c.trial_id)
        .join(values, values.c.trial_id == trials.c.trial_id)
        .where(trials.c.study_id == study._study_id, trials.c.state == TrialState.COMPLETE, values.c.objective == 0)
        .order_by(kind_order, values.c.value, trials.c.number)
        .limit(1)
    )
    with rdb.engine.connect() as conn:
        trial_id = conn.execute(query).scalar()
    return None if trial_id is None else study._storage.get_trial(int(trial_id))
