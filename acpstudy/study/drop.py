"""``study drop``: a waiting trial that nobody should run, ended as FAIL with the reason.

A stop re-enqueues the trial in flight (WAITING), so that the same command resumes the study. When
the study is left for another (a superseded configuration, a re-evaluation no longer wanted) the
retry waits for ever and ``study list`` keeps naming it. Optuna deletes no trial; ``drop`` ends
it: FAIL, with ``failure`` = "dropped: <reason>", in one transaction that changes the trial only
while it still waits, so that a worker taking it at the same moment keeps it. No worker takes a
dropped trial, and the tables and the cost count it as a failed trial that never ran.
"""

from __future__ import annotations

import datetime
import json
from typing import Any

from optuna.trial import TrialState

from ..errors import ConfigError
from ..storage.queries import rdb_backend, trial_times
from .service import load_study

__all__ = ["drop_waiting", "idle_retries", "register_drop"]


def drop_waiting(name: str, storage_url: str | None, number: int, reason: str) -> None:
    """End study ``name``'s WAITING trial ``number`` as FAIL; ConfigError (nothing changed) if it
    has no such trial or the trial does not wait (anymore)."""
    study, _ = load_study(name, storage_url, write=True)
    states = {t.number: t.state for t in trial_times(study, tuple(TrialState))}  # not the trials' records
    if number not in states:
        have = f"its trials are 0-{len(states) - 1}" if states else "it has none"
        raise ConfigError(f"study {name!r} has no trial {number} ({have})")
    if states[number] != TrialState.WAITING:
        raise ConfigError(f"trial {number} of study {name!r} is {states[number].name}, not WAITING: only a waiting "
                          "trial is dropped")
    trial_id = study._storage.get_trial_id_from_study_id_trial_number(study._study_id, number)
    failure = f"dropped: {reason}"
    rdb = rdb_backend(study._storage)
    if rdb is None:  # another storage (journal): Optuna's own calls, not one transaction
        study._storage.set_trial_user_attr(trial_id, "failure", failure)
        study._storage.set_trial_state_values(trial_id, TrialState.FAIL)
        return
    import sqlalchemy
    from optuna.storages._rdb import models

    trials_table = models.TrialModel.__table__
    attrs = models.TrialUserAttributeModel.__table__
    now = datetime.datetime.now(datetime.timezone.utc).replace(tzinfo=None)  # Optuna stores naive UTC
    with rdb.engine.begin() as conn:  # the state first (SQLite's write lock from the start), then the reason
        ended = conn.execute(
            sqlalchemy.update(trials_table)
            .where(trials_table.c.trial_id == trial_id, trials_table.c.state == TrialState.WAITING)
            .values(state=TrialState.FAIL, datetime_complete=now)
        )
        if ended.rowcount != 1:  # the block's exception rolls the transaction back
            raise ConfigError(f"trial {number} of study {name!r} was taken by a worker meanwhile: it runs, "
                              "nothing was dropped")
        conn.execute(sqlalchemy.delete(attrs).where(attrs.c.trial_id == trial_id, attrs.c.key == "failure"))
        conn.execute(sqlalchemy.insert(attrs).values(trial_id=trial_id, key="failure",
                                                     value_json=json.dumps(failure)))


def idle_retries(rows: list[dict[str, Any]], storage: str | None) -> list[str]:
    """A line per study whose waiting trials no worker runs now, with the command that runs them
    (a worker stops at the study's finished count it is given, so finished + waiting) and the one
    that drops them."""
    from ..storage import redact

    url = redact(storage or "sqlite:///acpstudy.db")
    # The password never goes to the terminal; the command then needs it put back in.
    secret = " (the URL's password shows as ***: put yours back)" if url != (storage or url) else ""
    return [f"{r['name']}: {r['waiting']} waiting trial(s), no worker running; to run them: acpstudy worker "
            f"--storage {url} --study {r['name']} --n-trials {r['finished'] + r['waiting']}; "
            f"to drop one: acpstudy study drop --storage {url} --study {r['name']} --trial {_numbers(r)}{secret}\n"
            for r in rows if r["waiting"] and not r["running"]]


def _numbers(row: dict[str, Any]) -> str:
    """The waiting trial's number, or N and the numbers (a row without them: N)."""
    numbers = row.get("waiting_trials") or []
    if len(numbers) == 1:
        return str(numbers[0])
    return f"N (N: {', '.join(map(str, numbers))})" if numbers else "N"


def _cmd_drop(args: Any) -> int:
    drop_waiting(args.study, args.storage, args.trial, args.reason)
    print(f"dropped trial {args.trial} of study {args.study}: WAITING -> FAIL (dropped: {args.reason})")
    return 0


def register_drop(ssub: Any) -> None:
    drop = ssub.add_parser("drop", help="end a waiting trial nobody should run (FAIL, with the reason)")
    drop.add_argument("--study", required=True)
    drop.add_argument("--trial", type=int, required=True, help="the waiting trial's number")
    drop.add_argument("--reason", default="by the user", help="recorded as the trial's failure (default: %(default)s)")
    drop.add_argument("--storage", help="storage URL (default: sqlite:///acpstudy.db)")
    drop.set_defaults(handler=_cmd_drop)
