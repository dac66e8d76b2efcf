"""What a storage's studies cost: per task and method, trials, seed runs, environment steps and
wall time (issue 15: "record wall time and steps spent per task").

Steps are every seed run's counted environment steps (n_exp + n_rol + n_fro + n_fine, for a seed
that missed G_tar its whole budget), and apart from them the evaluation steps, which the paper
does not count. Wall time is the sum of the trials' own ``wall_seconds`` (seed runs of one trial
run one after another; trials of several workers overlap, so this is compute time, not elapsed).
A FAIL trial (its worker stopped or died) lost the time of the seed in flight: its elapsed time
beyond the seeds it finished, which its retry keeps (``failed``, ``lost``).

    .venv/bin/python benchmarks/study_cost.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/reproduction/cost.md
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import optuna

from acpstudy.errors import AcpStudyError
from acpstudy.records import TrialRecord
from acpstudy.reports.collect import StudyInfo
from acpstudy.storage import open_storage
from acpstudy.study.names import SPEC_ATTR


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    try:
        storage = open_storage(args.storage, heartbeat=False, create=False, write=False)
    except AcpStudyError as exc:
        raise SystemExit(f"study_cost: {exc}") from None
    rows: dict[tuple[str, str], dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for summary in storage.get_all_studies():
        raw = summary.user_attrs.get(SPEC_ATTR)
        if raw is None:
            continue
        info = StudyInfo.read(raw, summary.user_attrs.get("acpstudy.task"))
        kind = info.method if info.purpose == "tune" else f"{info.method} ({info.purpose})"
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,)):
            # a stopped or dead trial: the seed in flight is lost (its finished seeds are kept by the retry)
            row = rows[(info.task, kind)]
            row["failed"] += 1
            if trial.datetime_start is not None and trial.datetime_complete is not None:
                elapsed = (trial.datetime_complete - trial.datetime_start).total_seconds()
                row["lost"] += max(0.0, elapsed - float(trial.user_attrs.get("wall_seconds", 0.0)))
        for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
            record = TrialRecord.from_user_attrs(trial.user_attrs)
            row = rows[(info.task, kind)]
            row["trials"] += 1
            row["seed runs"] += record.seeds
            row["steps"] += sum(s.n_exp + s.n_rol + s.n_fro + s.n_fine for s in record.per_seed)
            row["eval steps"] += sum(s.eval_steps for s in record.per_seed)
            row["wall"] += record.wall_seconds
    lines = ["Cost of every COMPLETE trial in the storage: environment steps counted by the pipelines (n_tot, a "
             "missed seed at its budget), evaluation steps (not counted by the paper), compute time.", "",
             "| task | study | trials | seed runs | steps (M) | eval steps (M) | compute (h) | failed | lost (h) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    totals: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for (task, kind), row in sorted(rows.items()):
        lines.append(f"| {task} | {kind} | {row['trials']:.0f} | {row['seed runs']:.0f} | {row['steps'] / 1e6:.3f} | "
                     f"{row['eval steps'] / 1e6:.2f} | {row['wall'] / 3600:.2f} | {row['failed']:.0f} | "
                     f"{row['lost'] / 3600:.2f} |")
        for key, value in row.items():
            totals[task][key] += value
    lines += ["", "| task | trials | steps (M) | eval steps (M) | compute (h) |", "|---|---:|---:|---:|---:|"]
    for task, row in sorted(totals.items()):
        lines.append(f"| {task} | {row['trials']:.0f} | {row['steps'] / 1e6:.3f} | {row['eval steps'] / 1e6:.2f} | "
                     f"{row['wall'] / 3600:.2f} |")
    all_wall = sum(r["wall"] for r in totals.values()) / 3600
    lost = sum(r["lost"] for r in totals.values()) / 3600
    lines += ["", f"All: {sum(r['trials'] for r in totals.values()):.0f} trials, {all_wall:.2f} h of compute; "
              f"{sum(r['failed'] for r in totals.values()):.0f} failed (stopped or dead) trials lost {lost:.2f} h "
              "(the seed in flight: elapsed time beyond the seeds they finished)."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
