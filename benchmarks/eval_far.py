"""Far evaluations (``eval.far_every``, ``eval.far_at``) replayed on the recorded Table I curves:
what they save and whether a reached seed would have been seen later.

Every COMPLETE trial's seed curves are walked as fine-tuning walked them: the dense phase and
the budget's point always run; after that, an evaluation whose mean is below ``far_at`` of the
way from R_0 to G_tar puts the next one ``far_every`` = K x ``eval.every`` steps later. Table I
evaluates every 2,000 steps where episodes run to 1,000 steps (screened with ``eval.screen``)
and every 1,000 steps elsewhere (InvertedPendulum, InvertedDoublePendulum, Reacher, Pusher and
the Fetch tasks, unscreened).
A point the far schedule reaches keeps its recorded mean (a run evaluated less often would draw
other initial states for its later evaluations: statistically the same, not identical). A
reached seed's curve ends at its crossing; where the far schedule would skip that point, the
crossing is seen at the next scheduled point (*lag*; that the policy is still above G_tar there
is the assumption). Cost is counted in evaluation episodes: 30 for a full point, the screen's 5
for a screened one.

    .venv/bin/python benchmarks/eval_far.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/eval_far/report.md
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import optuna
from optuna.trial import TrialState

from acpstudy.errors import AcpStudyError
from acpstudy.experts.targets import task_trivial_return
from acpstudy.provenance import git_revision
from acpstudy.records import SeedCurve, SeedResult
from acpstudy.storage import open_storage
from acpstudy.study.names import SPEC_ATTR
from acpstudy.tasks import get_task

GRID = ((5, 0.5), (5, 0.7), (10, 0.5), (10, 0.7))  #: (far_every as a multiple of eval.every, far_at)
FULL, SCREEN, DENSE = 30, 5, 1_000


def replay(curve: SeedCurve, reached: bool, r0: float, target: float, every: int, far_every: int,
           far_at: float) -> tuple[int, int, int | None]:
    """(episodes as recorded, episodes under the far schedule, the crossing's lag or None)."""
    screened = set(curve.screened)
    start, last = curve.steps[0], len(curve.steps) - 1
    recorded = far = 0
    next_eval, lag = 0.0, None
    for i, (steps, mean) in enumerate(zip(curve.steps, curve.mean)):
        cost = SCREEN if i in screened else FULL
        recorded += cost
        budget = i == last and not reached  # the budget's evaluation always runs; a crossing only on schedule
        taken = steps - start <= DENSE or steps >= next_eval or budget
        if reached and i == last:
            lag = 0 if taken else int(next_eval - steps)
        if taken:
            far += cost
            step = far_every if target > r0 and (mean - r0) / (target - r0) < far_at else every
            next_eval = (steps // step + 1) * step
    return recorded, far, lag


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    try:
        storage = open_storage(args.storage, heartbeat=False, create=False, write=False)
    except AcpStudyError as exc:
        raise SystemExit(f"eval_far: {exc}") from None
    runs: dict[tuple[str, int], list[tuple[SeedCurve, bool]]] = defaultdict(list)
    bounds: dict[str, tuple[float, float]] = {}
    for summary in storage.get_all_studies():
        spec = summary.user_attrs.get(SPEC_ATTR) or {}
        every = (spec.get("space") or {}).get("fixed", {}).get("eval.every")
        if not isinstance(every, int):
            continue
        task = get_task(spec["task"])
        if task.target_return is None:
            continue
        bounds[task.env_id] = (task_trivial_return(task), float(task.target_return))
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        for trial in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            for c, s in zip(trial.user_attrs.get("curves", []), trial.user_attrs.get("per_seed", [])):
                runs[(task.env_id, every)].append((SeedCurve.from_dict(c), SeedResult.from_dict(s).reached))
    lines = ["# Far evaluations replayed on the Table I curves", "",
             "`benchmarks/eval_far.py` (how: its docstring). Evaluation episodes as recorded (every `eval.every` "
             "steps; screened where it is 2,000) and under each far schedule; *lagged*: reached seeds whose "
             "crossing the far schedule would see later (at most by `far_every`).", "",
             "| task | eval.every | seed runs | reached | episodes as recorded | " + " | ".join(
                 f"far_every {k}x, far_at {a}: episodes (fewer; lagged)" for k, a in GRID) + " |",
             "|---|---:|---:|---:|---:|" + "---:|" * len(GRID)]
    totals: dict[str, int] = defaultdict(int)
    schedule: dict[tuple[int, float, str], int] = defaultdict(int)
    for env_id, every in sorted(runs):
        r0, target = bounds[env_id]
        curves = runs[(env_id, every)]
        cells = []
        recorded = sum(replay(c, r, r0, target, every, GRID[0][0] * every, GRID[0][1])[0] for c, r in curves)
        for k, far_at in GRID:
            out = [replay(c, r, r0, target, every, k * every, far_at) for c, r in curves]
            episodes, lagged = sum(o[1] for o in out), sum(1 for o in out if o[2])
            schedule[(k, far_at, "episodes")] += episodes
            schedule[(k, far_at, "lagged")] += lagged
            cells.append(f"{episodes:,} ({1 - episodes / recorded:.0%} fewer; {lagged})")
        reached = sum(r for _, r in curves)
        totals["runs"] += len(curves)
        totals["reached"] += reached
        totals["recorded"] += recorded
        lines.append(f"| {env_id} | {every:,} | {len(curves)} | {reached} | {recorded:,} | " + " | ".join(cells) + " |")
    cells = [f"{schedule[(f, a, 'episodes')]:,} ({1 - schedule[(f, a, 'episodes')] / totals['recorded']:.0%} fewer; "
             f"{schedule[(f, a, 'lagged')]})" for f, a in GRID]
    lines.append(f"| all | | {totals['runs']} | {totals['reached']} | {totals['recorded']:,} | " + " | ".join(cells)
                 + " |")
    lines += ["", f"Storage `{args.storage}`; acpstudy at {git_revision()}."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
