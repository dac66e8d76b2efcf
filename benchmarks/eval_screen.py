"""What screened evaluations (``eval.screen``) save and what they miss, measured on full runs.

Evaluation is counted apart from n_tot, but it is compute: 30 episodes every 2,000 training steps
of a 1,000-step task are 15 evaluation steps per training step. A screened evaluation runs its
first K episodes and the other 30 - K only when their mean reaches ``screen_at`` of the way from
the task's trivial return R_0 to G_tar (``acpstudy.evaluation``). It can only be wrong one way: at
a point whose full mean reaches G_tar while its screen does not pass, n_fine moves to the next
point that passes.

``run`` fine-tunes with *full* evaluations for the whole budget (G_tar set out of reach, so that
the run goes on past the point where it would have stopped) and records every episode's return at
every point (``<out>/runs.jsonl``, one line per seed, appended as each finishes and skipped when the script
starts again). ``report`` then replays each point's screen exactly as the evaluator would (its
first K episodes are the full evaluation's first K, from the same seeds) for a grid of K and
``screen_at``: the evaluation steps and seconds it saves, the points where it would have missed
G_tar, and n_fine under the screen against the true n_fine, per seed. It writes
``<out>/report.md`` and ``<out>/report.json``.

Usage (the committed results came from exactly the commands in ``COMMANDS.md`` there):

    .venv/bin/python benchmarks/eval_screen.py run --out benchmarks/results/eval_screen \\
        --task InvertedDoublePendulum-v5 --method acp --seeds 0 1 2 --budget 60000 --eval-every 1000
    .venv/bin/python benchmarks/eval_screen.py report --out benchmarks/results/eval_screen
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from acpstudy.evaluation import screen_passes  # the evaluator's own rule, so that the replay is exact

GRID_K = (3, 5, 10)
GRID_AT = (0.6, 0.7, 0.8, 0.9)
GRID_Z = (0.0, 2.0, 3.0)  #: ``eval.screen_z``: 0, the threshold alone


def _run(args: argparse.Namespace) -> None:
    import torch

    from acpstudy import pipelines
    from acpstudy.evaluation import VectorEvaluator
    from acpstudy.experts import get_expert
    from acpstudy.experts.targets import trivial_return
    from acpstudy.formatting import EvaluationLines
    from acpstudy.methods import Method
    from acpstudy.params import make_config
    from acpstudy.provenance import collect_provenance
    from acpstudy.tasks import get_task

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs.jsonl"
    done = {(r["task"], r["method"], r["seed"], r["budget"]) for r in _read(runs)}
    task = get_task(args.task)
    unreachable = get_task(args.task, target_return=1e12)  # full evaluations up to the budget
    recorded: list[list[dict[str, Any]]] = []

    class Recording(VectorEvaluator):
        """The pipeline's evaluator, keeping every episode of every evaluation."""

        def __init__(self, *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            self.points: list[dict[str, Any]] = []
            recorded.append(self.points)

        def evaluate(self, actor: Any, **kw: Any) -> Any:
            ev = super().evaluate(actor, **kw)
            self.points.append({"returns": list(ev.returns), "lengths": list(ev.lengths)})
            return ev

    pipelines.VectorEvaluator = Recording  # type: ignore[misc]  # the benchmark's one seam
    r0 = trivial_return(task)
    target = float(task.target_return)
    for seed in args.seeds:
        if (args.task, args.method, seed, args.budget) in done:
            print(f"{args.task} {args.method} seed {seed}: in {runs}, skipped", file=sys.stderr)
            continue
        recorded.clear()
        config = make_config(unreachable, Method(args.method), seed=seed,
                             params={"budget": args.budget, "eval.every": args.eval_every})
        # the expert of the real task (the bank's): the unreachable target would ask for another one
        expert = get_expert(task, config.expert, cache_dir=args.cache_dir) if config.method.pretrained else None
        # one line a minute (no target: the run goes past G_tar, where each line would print)
        result = pipelines.run_pipeline(config, cache_dir=args.cache_dir, expert=expert,
                                        reporter=EvaluationLines(None, every=60.0))
        points = next(p for p in recorded if len(p) == len(result.curve))
        for point, c in zip(points, result.curve):
            point["steps"] = c.steps
        row = {"task": args.task, "method": args.method, "seed": seed, "budget": args.budget,
               "eval_every": args.eval_every, "target": target, "r0": r0,
               "n_fine": next((c.steps for c in result.curve if c.mean >= target), None),
               "wall_seconds": result.wall_seconds, "points": points,
               "config": config.to_dict(), "provenance": collect_provenance().to_dict()}
        with runs.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"{args.task} {args.method} seed {seed}: n_fine {row['n_fine']} (G_tar {target:g}), "
              f"{len(points)} evaluations", file=sys.stderr)


def _read(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def replay(row: dict[str, Any], k: int, at: float, z: float = 0.0) -> dict[str, Any]:
    """One seed's run as a screen of ``k`` episodes at ``screen_at = at`` (and ``screen_z = z``:
    G_tar within z standard errors above the screen's mean) would have evaluated it, up to where
    that run would have stopped (its first full evaluation at G_tar), the first and the budget's
    evaluations in full, as fine-tuning does; beside it the unscreened run, which stops at the
    true n_fine."""
    target, r0 = row["target"], row["r0"]
    threshold = r0 + at * (target - r0) if target > r0 else -math.inf
    points = row["points"]
    screened_steps = full_steps = 0
    missed = 0
    n_fine_screened = n_fine_true = None
    # Every inner point at G_tar in the whole run (which went past its first), and those of them the
    # screen would have stopped: the miss rate per crossing, beyond the one the stopping run meets.
    at_target = [p["returns"] for p in points[1:-1] if sum(p["returns"]) / len(p["returns"]) >= target]
    stopped = sum(not screen_passes(returns[:k], threshold, target, z) for returns in at_target)
    for i, p in enumerate(points):
        returns, lengths = p["returns"], p["lengths"]
        mean = sum(returns) / len(returns)
        if n_fine_true is None:
            full_steps += sum(lengths)
            if mean >= target:
                n_fine_true = p["steps"]
        inner = 0 < i < len(points) - 1
        passes = not inner or screen_passes(returns[:k], threshold, target, z)
        screened_steps += sum(lengths) if passes else sum(lengths[:k])
        if mean >= target and passes:
            n_fine_screened = p["steps"]
            break
        if mean >= target:
            missed += 1
    return {"eval_steps": full_steps, "eval_steps_screened": screened_steps, "missed": missed,
            "n_fine": n_fine_true, "n_fine_screened": n_fine_screened,
            "crossings": len(at_target), "crossings_stopped": stopped}


def _report(args: argparse.Namespace) -> None:
    out = Path(args.out)
    rows = _read(out / "runs.jsonl")
    if not rows:
        raise SystemExit(f"eval_screen.py: error: no runs in {out / 'runs.jsonl'}; run `eval_screen.py run` first")
    lines = [
        "# Screened evaluations: what they save and what they miss",
        "",
        "Full evaluations recorded episode by episode (`runs.jsonl`), each point's screen replayed:",
        "its first K episodes against `screen_at` of the way from R_0 to G_tar. *saved*: evaluation",
        "steps a screened run takes up to where it stops (its first full evaluation at G_tar, or the",
        "budget) against an unscreened run up to the true n_fine (negative: a miss made the screened",
        "run go on); *missed*: points whose full mean reached G_tar while the screen did not pass;",
        "*n_fine*: true / under the screen (seeds comma-separated; `-` not reached within the budget).",
        "",
    ]
    runs_table = ["| task | method | seed | budget | every | n_fine | evaluations | eval share of fine-tuning |",
                  "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        w = r["wall_seconds"]
        share = w.get("evaluation", 0.0) / max(w.get("evaluation", 0.0) + w.get("finetune", 0.0), 1e-9)
        n_fine = "-" if r["n_fine"] is None else f"{r['n_fine']:,}"
        runs_table.append(f"| {r['task']} | {r['method']} | {r['seed']} | {r['budget']:,} | {r['eval_every']:,} | "
                          f"{n_fine} | {len(r['points'])} | {share:.0%} |")
    lines += ["Runs (eval share: evaluation seconds over fine-tuning's, training + evaluation):", "",
              *runs_table, ""]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["method"]), []).append(r)
    result: list[dict[str, Any]] = []
    lines += ["*stopped at G_tar*: of all the run's inner points whose full mean reached G_tar (the runs go on",
              "past the first), those whose screen would not pass: the miss rate at any crossing.", "",
              "| task | method | K | screen_at | screen_z | saved | missed | stopped at G_tar | n_fine true "
              "| n_fine screened |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for (task, method), group in groups.items():
        for k, at, z in ((k, at, z) for k in GRID_K for at in GRID_AT for z in GRID_Z):
            reps = [replay(r, k, at, z) for r in group]
            full = sum(x["eval_steps"] for x in reps)
            saved = 1 - sum(x["eval_steps_screened"] for x in reps) / max(full, 1)
            missed = sum(x["missed"] for x in reps)
            fmt = lambda v: "-" if v is None else f"{v / 1000:.1f}k"  # noqa: E731
            true = ", ".join(fmt(x["n_fine"]) for x in reps)
            screened = ", ".join(fmt(x["n_fine_screened"]) for x in reps)
            crossings = sum(x["crossings"] for x in reps)
            stopped = sum(x["crossings_stopped"] for x in reps)
            lines.append(f"| {task} | {method} | {k} | {at} | {z:g} | {saved:.0%} | {missed} "
                         f"| {stopped} of {crossings} | {true} | {screened} |")
            result.append({"task": task, "method": method, "k": k, "screen_at": at, "screen_z": z, "saved": saved,
                           "missed": missed, "crossings": crossings, "crossings_stopped": stopped, "per_seed": reps})
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out / 'report.md'}", file=sys.stderr)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fine-tune with full evaluations, every episode recorded")
    run.add_argument("--out", required=True)
    run.add_argument("--task", required=True)
    run.add_argument("--method", default="acp", choices=["np", "ap", "pirl", "acp"])
    run.add_argument("--seeds", type=int, nargs="+", default=[0])
    run.add_argument("--budget", type=int, default=100_000)
    run.add_argument("--eval-every", type=int, default=2000)
    run.add_argument("--cache-dir", default=None)
    rep = sub.add_parser("report", help="replay the screens of the recorded runs")
    rep.add_argument("--out", required=True)
    args = p.parse_args(argv)
    (_run if args.command == "run" else _report)(args)


if __name__ == "__main__":
    main()
