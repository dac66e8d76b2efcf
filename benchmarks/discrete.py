"""NP, AP, PIRL and ACP on discrete-action tasks (issue 16, item 1): the first ACP results there.

Runs every (task, method, seed) one after another in this one process (torch on one thread),
with the task's shipped expert (``benchmarks/experts/<task>/``) and everything else at its
default: the zoo's PPO hyperparameters, n_exp = 1,000, n_rol = 1,000, BC label smoothing 0.1,
G_tar the zoo's PPO benchmark score. Each finished run is appended at once to
``<out>/runs.jsonl``; started again with the same arguments, the script runs only what that file
lacks (an interrupted run resumes). ``<out>/table.md`` is rewritten from the file after every run,
with the command, the package versions and the git revision of the runs.

Usage (the committed results came from exactly the command in ``table.md``):

    nice -n 10 .venv/bin/python benchmarks/discrete.py --out benchmarks/results/discrete \\
        --budget CartPole-v1=200000 --budget Acrobot-v1=200000 --budget MountainCar-v0=200000
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Any

TASKS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
METHODS = ("np", "ap", "pirl", "acp")
_KEEP = ("env_id", "method", "seed", "n_exp", "n_rol", "n_fro", "n_fine", "n_tot", "reached", "target",
         "final_return", "pretrained_return", "eval_steps", "t_ext", "wall_seconds", "seeds", "provenance")


def _budgets(items: list[str]) -> dict[str, int]:
    out = {}
    for item in items:
        task, _, value = item.partition("=")
        out[task] = int(float(value))
    return out


def _config(env_id: str, method: str, seed: int, budget: int | None, params: dict[str, str]) -> Any:
    from acpstudy.params import apply_params
    from acpstudy.pipelines import Method, PipelineConfig
    from acpstudy.tasks import get_task

    config = PipelineConfig(task=get_task(env_id), method=Method(method), seed=seed)
    if budget:
        config = apply_params(config, {"budget": budget})
    return apply_params(config, params)


def _run(env_id: str, method: str, seed: int, budget: int | None, params: dict[str, str]) -> dict[str, Any]:
    from acpstudy.pipelines import run_pipeline

    config = _config(env_id, method, seed, budget, params)
    result = run_pipeline(config)
    d = result.to_dict()
    row = {k: d[k] for k in _KEEP}
    row["budget"] = config.budget
    row["params"] = params
    row["curve"] = d["curve"]
    return row


def _fmt(values: list[float]) -> str:
    if not values:
        return "-"
    return f"{statistics.fmean(values):,.0f}"


def steps_to(row: dict[str, Any], goal: float) -> int | None:
    """n_tot had G_tar been ``goal``: n_exp + n_rol + the training steps (n_fro + n_fine) of the
    first evaluation at or above it (None: never). Read off the recorded curve, evaluated every
    1,000 steps as for G_tar, so it is what a run with that target would have counted."""
    for steps, mean in zip(row["curve"]["steps"], row["curve"]["mean"]):
        if mean >= goal:
            return int(row["n_exp"] + row["n_rol"] + steps)
    return None


def _secondary(rows: list[dict[str, Any]], goals: dict[str, float]) -> list[str]:
    if not goals:
        return []
    lines = [
        "",
        "## Lower targets, read off the same runs",
        "",
        "Where no method reaches the zoo's score within the budget, n_tot had G_tar been lower",
        "(first evaluation at or above it; `steps_to` in the script). Same runs, nothing re-run.",
        "",
        "| task | target | method | reached | n_tot mean (reached runs) | n_tot per seed |",
        "|---|---:|---|---:|---:|---|",
    ]
    for task, goal in goals.items():
        for method in METHODS:
            rs = sorted((r for r in rows if r["env_id"] == task and r["method"] == method), key=lambda r: r["seed"])
            if not rs:
                continue
            got = [steps_to(r, goal) for r in rs]
            hits = [float(g) for g in got if g is not None]
            lines.append(f"| {task} | {goal:g} | {method.upper()} | {len(hits)}/{len(rs)} | {_fmt(hits)} | "
                         + ", ".join("-" if g is None else f"{g:,}" for g in got) + " |")
    return lines


def write_table(rows: list[dict[str, Any]], out: Path, command: str, goals: dict[str, float] | None = None) -> None:
    """``table.md``: per task and method, runs reaching G_tar and the step breakdown (means)."""
    prov = rows[0]["provenance"] if rows else {}
    revs = sorted({str(r["provenance"].get("git_revision", "?")) for r in rows})
    commands = sorted({r.get("command", command) for r in rows}) or [command]
    lines = [
        "# NP, AP, PIRL and ACP on discrete-action tasks",
        "",
        "Runs produced by " + " and ".join(f"`{c}`" for c in commands) + " (`benchmarks/discrete.py`), "
        f"in `runs.jsonl`; this table written by `{command}`.",
        f"Git revision(s) of the runs: {', '.join(revs)}.",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(prov.get("versions", {}).items())) + ".",
        "Parameters set: " + ("; ".join(sorted({json.dumps(r.get("params", {})) for r in rows})) or "none") + ".",
        "",
        "n_tot = n_exp + n_rol + n_fro + n_fine (means over the seeds; a run that did not reach G_tar",
        "counts its whole budget, so its mean is a lower bound). Evaluation steps are not counted.",
        "Returns are 30-episode means of the deterministic policy: at step 0 (pretrained), the best",
        "evaluation, and the last one (means over the seeds).",
        "",
        "| task | G_tar | method | reached | n_tot mean | n_tot median | n_tot min-max | n_exp | n_rol | n_fro | "
        "n_fine | pretrained return | best return | final return | n_tot per seed |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for task in [*TASKS, *sorted({r["env_id"] for r in rows} - set(TASKS))]:  # the three, then any other
        for method in METHODS:
            rs = sorted((r for r in rows if r["env_id"] == task and r["method"] == method), key=lambda r: r["seed"])
            if not rs:
                continue
            tot = [float(r["n_tot"]) for r in rs]
            pre = [r["pretrained_return"] for r in rs if r["pretrained_return"] is not None]
            per_seed = ", ".join(f"{r['n_tot']:,}" + ("" if r["reached"] else " (not reached)") for r in rs)
            parts = [
                task, f"{rs[0]['target']:g}", method.upper(), f"{sum(r['reached'] for r in rs)}/{len(rs)}",
                _fmt(tot), f"{statistics.median(tot):,.0f}", f"{min(tot):,.0f}-{max(tot):,.0f}",
                *(_fmt([r[k] for r in rs]) for k in ("n_exp", "n_rol", "n_fro", "n_fine")),
                f"{statistics.fmean(pre):.1f}" if pre else "-",
                f"{statistics.fmean(max(r['curve']['mean']) for r in rs):.1f}",
                f"{statistics.fmean(r['final_return'] for r in rs):.1f}", per_seed,
            ]
            lines.append("| " + " | ".join(parts) + " |")
    lines += _secondary(rows, goals or {})
    (out / "table.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/discrete"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--task", action="append", dest="tasks", help="default: all three")
    parser.add_argument("--method", action="append", dest="methods", help="default: np, ap, pirl, acp")
    parser.add_argument("--budget", action="append", default=[], metavar="TASK=N", help="fine-tuning budget")
    parser.add_argument("--also-target", action="append", default=[], metavar="TASK=G",
                        help="also tabulate n_tot to this lower target, read off the runs' curves")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a pipeline parameter (acpstudy params), for every run")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    budgets = _budgets(args.budget)
    params = dict(item.split("=", 1) for item in args.set)
    goals = {t: float(g) for t, g in (item.split("=", 1) for item in args.also_target)}
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "runs.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    done = {(r["env_id"], r["method"], r["seed"], r["budget"], json.dumps(r.get("params", {}), sort_keys=True))
            for r in rows}
    command = "nice -n 10 .venv/bin/python benchmarks/discrete.py " + shlex.join(argv if argv is not None
                                                                                 else sys.argv[1:])
    for task in args.tasks or TASKS:
        for method in args.methods or METHODS:
            for seed in range(args.seeds):
                budget = budgets.get(task)
                resolved = _config(task, method, seed, budget, params).budget
                if (task, method, seed, resolved, json.dumps(params, sort_keys=True)) in done:
                    continue
                t0 = time.perf_counter()
                row = _run(task, method, seed, budget, params)
                row["command"] = command
                with log.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                rows.append(row)
                print(f"{task} {method} seed {seed}: n_tot {row['n_tot']:,} reached {row['reached']} "
                      f"({time.perf_counter() - t0:.0f} s)", flush=True)
                write_table(rows, args.out, command, goals)
    write_table(rows, args.out, command, goals)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
