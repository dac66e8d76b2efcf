"""What a storage's studies cost: per task and method, trials, seed runs, environment steps and
wall time (issue 15: "record wall time and steps spent per task").

Steps are every finished seed run's counted environment steps (n_exp + n_rol + n_fro + n_fine,
for a seed that missed G_tar its whole budget), and apart from them the evaluation steps, which
the paper does not count. A finished seed is one of a COMPLETE (or PRUNED) trial, or one a waiting retry
carries (a study in progress). Times are compute, not elapsed: the seed runs of one trial run one
after another, trials of several workers overlap.

* ``compute``: the finished seeds' own wall time (a seed resumed from a checkpoint includes the
  time before the stop that the checkpoint kept);
* ``in flight``: what the checkpoints under ``--checkpoints`` hold of seeds not finished yet, each
  in the row of the studies in progress of its task and pipeline that run its seed (a
  re-evaluation's fresh seeds are its own);
* ``worked``: the trials' run time, start to end. A trial left RUNNING by a dead worker ends at
  its last heartbeat, not when a later worker marked it FAIL (a session or days later);
* ``lost``: worked beyond compute and in flight: the seeds in flight when workers stopped or died,
  less what their checkpoints kept, the seed a pruned trial stopped, and each trial's few seconds
  outside its seeds.

    .venv/bin/python benchmarks/study_cost.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --checkpoints benchmarks/results/reproduction/checkpoints --out benchmarks/results/reproduction/cost.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from acpstudy.checkpoints import parse_checkpoint_dir
from acpstudy.errors import AcpStudyError
from acpstudy.methods import METHODS
from acpstudy.objectives import RESUMED_ATTR
from acpstudy.records import SeedResult, TrialRecord
from acpstudy.reports.collect import StudyInfo
from acpstudy.storage import open_storage
from acpstudy.study.names import SPEC_ATTR


def last_heartbeats(storage: BaseStorage, trials: Iterable[FrozenTrial]) -> dict[int, dt.datetime]:
    """Trial id -> its last heartbeat (Optuna's ``trial_heartbeats`` table; none in a journal), on
    the clock of ``trials``' times. The database stamps heartbeats with its own ``now()`` (UTC in
    SQLite, the server's zone in PostgreSQL) while a FrozenTrial's times are local: the offset is
    what separates a COMPLETE trial's end from its last beat (seconds), rounded to a quarter hour."""
    engine = getattr(storage, "engine", None)
    if engine is None:
        return {}
    import sqlalchemy

    with engine.connect() as connection:
        beats = {int(i): _naive(h) for i, h in connection.execute(
            sqlalchemy.text("SELECT trial_id, heartbeat FROM trial_heartbeats")).all() if h is not None}
    gaps = sorted((t.datetime_complete - beats[t._trial_id]).total_seconds() for t in trials
                  if t.state == TrialState.COMPLETE and t.datetime_complete and t._trial_id in beats)
    quarter = 900.0
    offset = dt.timedelta(seconds=round(gaps[len(gaps) // 2] / quarter) * quarter if gaps else 0.0)
    return {i: h + offset for i, h in beats.items()}


def _naive(value: Any) -> dt.datetime:
    if isinstance(value, dt.datetime):
        return value.replace(tzinfo=None)
    return dt.datetime.fromisoformat(str(value))


def worked_seconds(trial: FrozenTrial, heartbeat: dt.datetime | None) -> float:
    """A finished trial's run time; a FAIL trial ends at its last heartbeat if that came earlier."""
    start, end = trial.datetime_start, trial.datetime_complete
    if start is None or end is None:
        return 0.0
    if trial.state == TrialState.FAIL and heartbeat is not None and start <= heartbeat < end:
        end = heartbeat
    return (end - start).total_seconds()


def seed_seconds(seed: SeedResult) -> float:
    return float(sum(seed.wall_seconds.values()))


def replaced_run_seconds(carried: Mapping[str, Any], before: Iterable[FrozenTrial]) -> float:
    """The run time of a trial that ``benchmarks/more_seeds.py`` replaced by a waiting one (its
    times are gone with it): as it recorded (``elapsed_seconds``), else its seeds that no earlier
    FAIL attempt had finished."""
    if "elapsed_seconds" in carried:
        return float(carried["elapsed_seconds"])
    earlier = [s for t in before for s in t.user_attrs.get("per_seed", [])]
    return sum(seed_seconds(SeedResult.from_dict(s)) for s in carried["per_seed"] if s not in earlier)


def checkpoint_seconds(root: Path | None) -> dict[str, float]:
    """Checkpoint folder name (``<task>-<method>-seed<k>-<hash>``) -> the wall time it holds."""
    if root is None or not root.is_dir():
        return {}
    out = {}
    for state in sorted(root.glob("*/state.json")):
        try:
            out[state.parent.name] = float(json.loads(state.read_text())["wall_seconds"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"study_cost: checkpoint {state} is unreadable ({exc})") from None
    return out


def study_rows(study: optuna.Study, heartbeats: Mapping[int, dt.datetime]) -> dict[str, float]:
    """One study's trials, seed runs, steps and times (see the module docstring)."""
    row: dict[str, float] = defaultdict(float)
    trials = study.get_trials(deepcopy=False)
    ids = {t.number: t._trial_id for t in trials}  # FrozenTrial has no public id; heartbeats are by id
    recreated = [t for t in trials if "from_study" in t.user_attrs.get(RESUMED_ATTR, {})]
    since = min((t.datetime_start for t in recreated if t.datetime_start), default=None)
    finished: list[SeedResult] = []
    for trial in trials:
        carried = trial.user_attrs.get(RESUMED_ATTR)
        if trial.state.is_finished():
            row["worked"] += worked_seconds(trial, heartbeats.get(ids[trial.number]))
        if trial.state == TrialState.FAIL:
            row["failed"] += 1
        elif trial.state.is_finished():  # COMPLETE, or PRUNED: its seeds before the pruned one finished
            row["trials"] += 1
            finished += TrialRecord.from_user_attrs(trial.user_attrs).per_seed
        else:  # WAITING or RUNNING: a study in progress; the seeds its retry carries are finished
            row["in progress"] = 1
            if carried:
                finished += [SeedResult.from_dict(s) for s in carried["per_seed"]]
        if carried and "from_study" in carried:  # only the recreated trial: a retry carries no from_study
            before = [t for t in trials if t.state == TrialState.FAIL and t.datetime_complete
                      and (since is None or t.datetime_complete <= since)]
            row["worked"] += replaced_run_seconds(carried, before)
    row["seed runs"] = len(finished)
    row["steps"] = sum(s.n_exp + s.n_rol + s.n_fro + s.n_fine for s in finished)
    row["eval steps"] = sum(s.eval_steps for s in finished)
    row["compute"] = sum(seed_seconds(s) for s in finished)
    return row


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True)
    p.add_argument("--checkpoints", type=Path, help="the checkpoint folder of the studies in progress")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    try:
        storage = open_storage(args.storage, heartbeat=False, create=False, write=False)
    except AcpStudyError as exc:
        raise SystemExit(f"study_cost: {exc}") from None
    studies = []
    for summary in storage.get_all_studies():
        raw = summary.user_attrs.get(SPEC_ATTR)
        if raw is not None:
            info = StudyInfo.read(raw, summary.user_attrs.get("acpstudy.task"))
            studies.append((info, optuna.load_study(study_name=summary.study_name, storage=storage)))
    heartbeats = last_heartbeats(storage, [t for _, study in studies for t in study.get_trials(deepcopy=False)])
    held = checkpoint_seconds(args.checkpoints)
    rows: dict[tuple[str, str], dict[str, float]] = {}
    running: list[tuple[tuple[str, str], str, frozenset[int]]] = []  # the studies in progress: row, pipeline, seeds
    for info, study in studies:
        kind = info.method if info.purpose == "tune" else f"{info.method} ({info.purpose})"
        row = rows.setdefault((info.task, kind), defaultdict(float))  # e.g. a search beside the default pass
        own = study_rows(study, heartbeats)
        for key, value in own.items():
            row[key] = max(row[key], value) if key == "in progress" else row[key] + value
        if own["in progress"] and info.method in METHODS:
            running.append(((info.task, kind), METHODS[info.method].method.value, info.seeds))
    unmatched = []
    for folder, seconds in held.items():
        # a checkpoint belongs to the studies in progress of its task and pipeline whose seeds hold its seed
        # (a re-evaluation's 1000, 1001, ... or a search's 0, 1, 2): counted if they share one row
        named = parse_checkpoint_dir(folder)
        match = {key for key, method, seeds in running if named and key[0] == named.task
                 and method == named.method and named.seed in seeds}
        if len(match) == 1:
            rows[match.pop()]["in flight"] += seconds
        else:
            unmatched.append(folder)
    lines = ["Cost of the studies in the storage: environment steps of the finished seeds (n_tot, a missed seed at its "
             "budget; * a row holding a study in progress), evaluation steps (not counted by the paper), and compute "
             "time (`benchmarks/study_cost.py`: compute = the finished seeds, in flight = held by checkpoints, lost = "
             "the trials' run time beyond both).", "",
             "| task | study | trials (COMPLETE, PRUNED) | seed runs | steps (M) | eval steps (M) | compute (h) | "
             "in flight (h) | failed | lost (h) |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    totals: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for (task, kind), row in sorted(rows.items()):
        row["lost"] = max(0.0, row["worked"] - row["compute"] - row["in flight"])
        if not (row["trials"] or row["failed"] or row["in progress"]):
            continue
        mark = " *" if row["in progress"] else ""
        lines.append(f"| {task} | {kind}{mark} | {row['trials']:.0f} | {row['seed runs']:.0f} | "
                     f"{row['steps'] / 1e6:.3f} | {row['eval steps'] / 1e6:.2f} | {row['compute'] / 3600:.2f} | "
                     f"{row['in flight'] / 3600:.2f} | {row['failed']:.0f} | {row['lost'] / 3600:.2f} |")
        for key, value in row.items():
            totals[task][key] += value
    lines += ["", "| task | trials | steps (M) | eval steps (M) | compute (h) |", "|---|---:|---:|---:|---:|"]
    for task, row in sorted(totals.items()):
        lines.append(f"| {task} | {row['trials']:.0f} | {row['steps'] / 1e6:.3f} | {row['eval steps'] / 1e6:.2f} | "
                     f"{(row['compute'] + row['in flight']) / 3600:.2f} |")
    hours = {k: sum(r[k] for r in totals.values()) / 3600 for k in ("compute", "in flight", "lost")}
    lines += ["", f"All: {sum(r['trials'] for r in totals.values()):.0f} COMPLETE or PRUNED trials; "
              f"{hours['compute']:.2f} h of compute in finished seeds, {hours['in flight']:.2f} h held by checkpoints; "
              f"{sum(r['failed'] for r in totals.values()):.0f} failed (stopped or dead) trials; "
              f"{hours['lost']:.2f} h lost (seeds in flight when a worker stopped, less what checkpoints kept, "
              "and the trials' time outside their seeds)."]
    if unmatched:
        lines.append(f"Checkpoints of no single study in progress (not counted): {', '.join(unmatched)}.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
