"""Benchmark of the study service: trials per hour with 1 and with 2 workers on one SQLite file.

A fixed cheap configuration: ACP on InvertedPendulum-v5, 3 seeds per trial (the default), every pipeline
parameter at its default except ``ppo.learning_rate``, which a grid sampler walks through the
same ``--trials`` values in both runs, so that 1 and 2 workers run exactly the same trials. Each
run starts from a new SQLite file; the expert is built (or found in the cache) before the clock
starts. Two throughputs are reported:

* wall: finished trials per hour of the whole ``study run`` (worker start-up included);
* span: finished trials per hour from the first trial's start to the last trial's end.

The target on this 2-core machine: 2 workers give at least 1.8x the trials per hour of one.

Usage (the committed results came from exactly this, alone on the machine):

    .venv/bin/python benchmarks/workers.py --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from acpstudy.objectives import search_space
from acpstudy.provenance import collect_provenance
from acpstudy.study import StudySpec, create_study, run_workers
from acpstudy.tasks import get_task

TASK = "InvertedPendulum-v5"


def _spec(n_trials: int) -> StudySpec:
    rates = [float(f"{v:.3g}") for v in np.geomspace(2e-4, 2e-3, n_trials)]
    space = search_space("acp", get_task(TASK), grid={"ppo.learning_rate": rates}, groups=())
    return StudySpec(task=TASK, method="acp", space=space, seeds=(0, 1, 2), budget=30_000, sampler="grid")


def measure(n_workers: int, n_trials: int, cache: str, root: Path) -> dict[str, Any]:
    url = f"sqlite:///{root / f'workers{n_workers}.db'}"
    name = f"bench-{n_workers}"
    create_study(name, _spec(n_trials), storage_url=url, cache_dir=cache)
    t0 = time.perf_counter()
    codes = run_workers(name, url, n_workers=n_workers, n_trials=n_trials, cache_dir=Path(cache), progress=False)
    wall = time.perf_counter() - t0
    trials = optuna.load_study(study_name=name, storage=url).trials
    done = [t for t in trials if t.state.is_finished() and t.state.name in ("COMPLETE", "PRUNED")]
    starts = [t.datetime_start for t in done if t.datetime_start]
    ends = [t.datetime_complete for t in done if t.datetime_complete]
    span = (max(ends) - min(starts)).total_seconds()
    per_trial = [(t.datetime_complete - t.datetime_start).total_seconds() for t in done]
    return {
        "workers": n_workers,
        "exit_codes": codes,
        "trials": len(done),
        "states": sorted({t.state.name for t in trials}),
        "wall_seconds": round(wall, 2),
        "span_seconds": round(span, 2),
        "trials_per_hour_wall": round(3600 * len(done) / wall, 1),
        "trials_per_hour_span": round(3600 * len(done) / span, 1),
        "seconds_per_trial_mean": round(float(np.mean(per_trial)), 2),
        "n_tot_mean": round(float(np.mean([t.value for t in done if t.value is not None])), 1),
        "workers_seen": len({t.user_attrs.get("worker") for t in done}),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--cache", default=str(Path.home() / ".cache" / "acpstudy"))
    parser.add_argument("--trials", type=int, default=20, help="grid points = trials per run")
    args = parser.parse_args()
    from acpstudy.experts import ExpertConfig, get_expert

    get_expert(get_task(TASK), ExpertConfig(), cache_dir=args.cache)
    with tempfile.TemporaryDirectory(prefix="acpstudy-bench-") as tmp:
        runs = [measure(n, args.trials, args.cache, Path(tmp)) for n in (1, 2)]
    one, two = runs
    result = {
        "benchmark": "trials per hour, 1 vs 2 workers, one SQLite file",
        "command": "python benchmarks/workers.py --out benchmarks/results" + (
            f" --trials {args.trials}" if args.trials != 20 else ""),
        "configuration": {"task": TASK, "method": "acp", "seeds_per_trial": 3, "budget": 30_000,
                          "searched": "ppo.learning_rate on a grid of geomspace(2e-4, 2e-3)", "others": "defaults"},
        "runs": runs,
        "speedup_wall": round(one["wall_seconds"] / two["wall_seconds"], 3),
        "speedup_span": round(one["span_seconds"] / two["span_seconds"], 3),
        "target_speedup": 1.8,
        "machine": {"cpus": __import__("os").cpu_count(), "platform": platform.platform()},
        "provenance": collect_provenance().to_dict(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "workers.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Trials per hour: 1 vs 2 workers on one SQLite file",
        "",
        f"Command: `{result['command']}` (alone on the machine: {result['machine']['cpus']} cores).",
        f"Configuration: ACP on {TASK}, 3 seeds per trial, budget 30k, {args.trials} grid trials over "
        "ppo.learning_rate, everything else at its default; the same trials in both runs.",
        "",
        "| workers | trials | wall s | trials/h (wall) | span s | trials/h (span) | s per trial | mean n_tot |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in runs:
        lines.append(f"| {r['workers']} | {r['trials']} | {r['wall_seconds']:.0f} | {r['trials_per_hour_wall']:.0f} "
                     f"| {r['span_seconds']:.0f} | {r['trials_per_hour_span']:.0f} | "
                     f"{r['seconds_per_trial_mean']:.1f} | {r['n_tot_mean']:.0f} |")
    verdict = "meets" if result["speedup_wall"] >= 1.8 else "misses"
    lines += ["", f"Speed-up of 2 workers: {result['speedup_wall']:.2f}x (wall), {result['speedup_span']:.2f}x (span);"
              f" the wall figure {verdict} the 1.8x target.", ""]
    (args.out / "workers.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
