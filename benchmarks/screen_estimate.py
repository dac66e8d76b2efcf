"""What the screen's test (``eval.screen_z``) would have saved on recorded studies: an estimate.

A screened evaluation (``eval.screen = K``) runs its other episodes only when the first K reach
``screen_at`` of the way to G_tar; a policy hovering just below G_tar passes that at every point
and is evaluated in full, 30 episodes, every 2,000 steps. With ``eval.screen_z = z`` the full
evaluation also needs G_tar within z standard errors above the screen's mean. The studies record
each point's full mean and standard deviation, not its first K episodes, so this script draws
them: K returns from a normal distribution with the point's mean and standard deviation, 4,000
times a point, and counts how often the test would have stopped at the screen. That is an
estimate under two assumptions, said in the report: the episodes of a point are independent
draws of one distribution (the evaluator's initial states are), and normal. The exact replay,
episode by episode, is ``benchmarks/eval_screen.py`` (fewer runs: they cost full evaluations).

Per task, over the COMPLETE trials that ran with a screen: the inner full evaluations (neither
step 0 nor the last, which always run in full), how many of them the test would have skipped (the
expected count), the evaluation steps that saves against those the seeds recorded (an episode
counted at the task's time limit, so only tasks whose evaluation episodes never end early are
reported), and at the points where a seed reached G_tar, the expected number the test would
have stopped (each such stop moves that seed's n_fine to a later point).

    .venv/bin/python benchmarks/screen_estimate.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/eval_screen/estimate.md
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import TrialState

from acpstudy.storage import StorageError, open_storage

Z_GRID = (2.0, 3.0)
DRAWS = 4000


def skip_probability(mean: float, std: float, k: int, z: float, target: float, rng: np.random.Generator) -> float:
    """The chance that K normal draws of the point's mean and std put G_tar beyond z standard errors."""
    head = rng.normal(mean, std, size=(DRAWS, k))
    reach = head.mean(axis=1) + z * head.std(axis=1, ddof=1) / math.sqrt(k)
    return float(np.mean(reach < target))


def estimate(storage_url: str) -> dict[str, dict[str, Any]]:
    try:
        storage = open_storage(storage_url, heartbeat=False, create=False, write=False)
    except StorageError as e:
        raise SystemExit(f"screen_estimate: {e}") from None
    rng = np.random.default_rng(0)
    tasks: dict[str, dict[str, Any]] = defaultdict(lambda: {
        "seeds": 0, "full": 0, "eval_steps": 0, "reach_points": 0, "eval_seconds": 0.0, "train_seconds": 0.0,
        **{f"skip_{z:g}": 0.0 for z in Z_GRID}, **{f"stopped_{z:g}": 0.0 for z in Z_GRID}})
    for summary in optuna.get_all_study_summaries(storage):
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        for trial in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            config = trial.user_attrs.get("config") or {}
            ev, task = config.get("eval", {}), config.get("task", {})
            k, n = int(ev.get("screen", 0)), int(ev.get("episodes", 0))
            if k < 2 or "curves" not in trial.user_attrs:
                continue
            target, limit = float(task["target_return"]), int(task["time_limit"])
            row = tasks[str(task["env_id"])]
            row["time_limit"], row["k"], row["n"] = limit, k, n
            per_seed = {r["seed"]: r for r in trial.user_attrs.get("per_seed", [])}
            for curve in trial.user_attrs["curves"]:
                record = per_seed.get(curve["seed"], {})
                row["seeds"] += 1
                row["eval_steps"] += int(record.get("eval_steps", 0))
                wall = record.get("wall_seconds", {})
                row["eval_seconds"] += float(wall.get("evaluation", 0.0))
                row["train_seconds"] += float(wall.get("finetune", 0.0))
                screened = set(curve.get("screened", []))
                last = len(curve["steps"]) - 1
                for i in range(1, last + 1):
                    if i in screened or (i == last and curve["mean"][i] < target):
                        continue  # a screen, or the budget's evaluation (always in full)
                    mean, std = curve["mean"][i], curve["std"][i]
                    reached = mean >= target
                    row["full"] += not reached
                    row["reach_points"] += reached
                    for z in Z_GRID:
                        p = skip_probability(mean, std, k, z, target, rng) if std > 0 else float(mean < target)
                        row[f"{'stopped' if reached else 'skip'}_{z:g}"] += p
                        if not reached:
                            row[f"saved_{z:g}"] = row.get(f"saved_{z:g}", 0.0) + p * (n - k) * limit
    return dict(tasks)


def report(tasks: dict[str, dict[str, Any]], storage_url: str) -> str:
    lines = ["# The screen's test (`eval.screen_z`) on the recorded studies: an estimate", "",
             f"From `{storage_url}` by `benchmarks/screen_estimate.py`: each inner full evaluation's first K "
             f"episodes drawn {DRAWS:,} times from a normal distribution with the point's recorded mean and "
             "standard deviation (the episodes' own returns are not recorded). *skipped*: the expected count "
             "of inner full evaluations below G_tar the test would have stopped at the screen; *saved*: the "
             "evaluation steps that is, an episode at the time limit, against all the evaluation steps of "
             "those seeds; *stopped at G_tar*: the expected count of points where a seed reached G_tar and "
             "the test would have stopped it (that seed's n_fine then moves to its next point that passes); "
             "*eval share*: the seeds' evaluation seconds over fine-tuning's (training + evaluation), "
             "so that a saving in evaluation steps times it is about the saving in fine-tuning time.",
             "", "| task | seeds | K of N | eval share | inner full evaluations | "
             + " | ".join(f"skipped, z = {z:g} | saved, z = {z:g} | stopped at G_tar, z = {z:g}" for z in Z_GRID)
             + " | points at G_tar |",
             "|---|---:|---:|---:|---:|" + "---:|---:|---:|" * len(Z_GRID) + "---:|"]
    for env_id, row in sorted(tasks.items()):
        cells = [f"{row['skip_' + f'{z:g}']:.0f} | {row.get('saved_' + f'{z:g}', 0.0) / max(row['eval_steps'], 1):.0%} "
                 f"| {row['stopped_' + f'{z:g}']:.2f}" for z in Z_GRID]
        share = row["eval_seconds"] / max(row["eval_seconds"] + row["train_seconds"], 1e-9)
        lines.append(f"| {env_id} | {row['seeds']} | {row['k']} of {row['n']} | {share:.0%} | {row['full']} | "
                     + " | ".join(cells) + f" | {row['reach_points']} |")
    lines += ["", "Only the tasks whose evaluation episodes run to the time limit are exact in *saved* "
              "(Pusher, Reacher, HalfCheetah, Swimmer, HumanoidStandup, the Fetch tasks); where episodes end "
              "early it is an upper bound.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--storage", required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    tasks = estimate(args.storage)
    if not tasks:
        raise SystemExit(f"screen_estimate: no COMPLETE trial with a screen of 2 or more episodes in {args.storage}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report(tasks, args.storage))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
