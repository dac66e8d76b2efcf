"""Does fine-tuning move the policy, or only the evaluation's noise? (issue 15, item 4)

A cell's "best evaluation" is the largest of up to ~300 evaluations, each the mean of 30 episodes
(5 where a screened point stopped early) with its own standard error. Where the policy's return
does not change, that maximum still sits well above the policy's level: this script sets the
observed best beside the best that noise alone gives a policy flat at the curve's own mean.

Per task and method (the cell of ``acpstudy.reports.collect``), means over seeds, normalised
(R - R_trivial) / (G_tar - R_trivial) with the expert window's R_trivial (1 = G_tar):

* ``step 0``: BC's (ACP: BC and the pretrained critic's) return before fine-tuning;
* the curve's mean over three windows of fine-tuning steps, [1, 50k), [50k, 150k), [150k, end];
* ``SE``: the median standard error of one evaluation, std / sqrt(episodes);
* ``best``: the largest evaluation after step 0; ``noise best``: the expected largest if every
  evaluation were the seed's mean after step 0 plus its own standard error's noise (Monte Carlo,
  2,000 draws per seed, fixed seed) — ``best`` at or below it: the peak says nothing about PPO;
* ``drift``, per seed: the last window's mean minus the first's, over the standard error of
  that difference were the evaluations independent noise around one level (each window's
  sqrt(mean SE^2 / points)); blank where a window has fewer than 5 evaluations (a seed that
  reached early) — |drift| < 2: no change that the evaluations can tell from noise.

    .venv/bin/python benchmarks/curve_noise.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/reproduction/curve_noise.md
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acpstudy.config import EvalConfig
from acpstudy.experts import ExpertConfig
from acpstudy.experts.bank import bank_entries
from acpstudy.provenance import collect_provenance
from acpstudy.records import SeedCurve
from acpstudy.reports.collect import collect
from acpstudy.tasks import PAPER_TASKS, get_task

WINDOWS = ((1, 50_000), (50_000, 150_000), (150_000, math.inf))
MIN_POINTS = 5  #: fewer evaluations in a window: no drift
DRAWS = 2000


@dataclass(frozen=True)
class SeedNoise:
    start: float
    windows: tuple[float | None, ...]
    se: float
    best: float
    noise_best: float
    drift: float | None


def seed_noise(curve: SeedCurve, episodes: int, screen: int, rng: np.random.Generator) -> SeedNoise | None:
    """Raw returns (normalise afterwards); None for a curve with nothing after step 0."""
    steps, mean, std = (np.asarray(x, dtype=float) for x in (curve.steps, curve.mean, curve.std))
    n = np.full(len(steps), float(episodes))
    n[list(curve.screened)] = float(screen or episodes)
    se = std / np.sqrt(n)
    after = steps > 0
    if after.sum() < 2:
        return None
    level = float(mean[after].mean())
    draws = level + rng.standard_normal((DRAWS, int(after.sum()))) * se[after]
    windows, counts, spread = [], [], []
    for lo, hi in WINDOWS:
        k = (steps >= lo) & (steps < hi)
        windows.append(float(mean[k].mean()) if k.any() else None)
        counts.append(int(k.sum()))
        spread.append(float(np.sqrt(np.mean(se[k] ** 2) / k.sum())) if k.any() else math.nan)
    drift = None
    if counts[0] >= MIN_POINTS and counts[-1] >= MIN_POINTS and windows[0] is not None and windows[-1] is not None:
        drift = (windows[-1] - windows[0]) / math.hypot(spread[0], spread[-1])
    return SeedNoise(start=float(mean[0]), windows=tuple(windows), se=float(np.median(se[after])),
                     best=float(mean[after].max()), noise_best=float(draws.max(axis=1).mean()), drift=drift)


def _mean(xs: list[float | None]) -> float | None:
    kept = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(kept)) if kept else None


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "" if v is None else format(v, fmt)


def cell_row(name: str, method: str, curves: list[SeedNoise], trivial: float, target: float) -> str:
    """One table row: the seeds' numbers normalised, means over seeds."""
    scale = target - trivial

    def norm(v: float | None) -> float | None:
        return None if v is None else (v - trivial) / scale

    win = [_mean([norm(s.windows[i]) for s in curves]) for i in range(len(WINDOWS))]
    drift = ", ".join(f"{s.drift:+.1f}" for s in curves if s.drift is not None)
    return (f"| {name} | {method} | {len(curves)} | {_f(_mean([norm(s.start) for s in curves]))} "
            f"| {' | '.join(_f(w) for w in win)} | {_f(_mean([s.se / abs(scale) for s in curves]))} "
            f"| {_f(_mean([norm(s.best) for s in curves]))} | {_f(_mean([norm(s.noise_best) for s in curves]))} "
            f"| {drift} |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True, help="the Table I storage (sqlite:///... or postgresql://...)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--methods", nargs="+", default=["acp", "ap"])
    p.add_argument("--screen", type=int, default=5, help="episodes of a screened point (table1.sh's EVAL_SCREEN)")
    args = p.parse_args()
    results = collect(args.storage, PAPER_TASKS).results
    trivials = {e.task: (e.info.window or {}).get("baseline") for e in bank_entries(config=ExpertConfig())
                if e.info is not None}
    episodes = EvalConfig().episodes
    rng = np.random.default_rng(0)
    lines = ["| task | method | seeds | step 0 | 0-50k | 50-150k | 150k-end | SE | best | noise best | drift |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for env_id in PAPER_TASKS:
        task, trivial = get_task(env_id), trivials.get(env_id)
        for method in args.methods:
            result = results.get((env_id, method))
            if result is None or trivial is None:
                continue
            curves = [s for s in (seed_noise(c, episodes, args.screen, rng) for c in result.curves) if s is not None]
            if curves:
                target = result.target if result.target is not None else task.target_return
                lines.append(cell_row(task.name, method, curves, trivial, target))
    source = (f"Read from `{args.storage}` by `benchmarks/curve_noise.py` at git "
              f"{collect_provenance().git_revision}; each trial's configuration, seeds, versions and "
              "revision are in the storage (the export's `report.json`).")
    text = "\n".join([__doc__.split("\n\n    .venv")[0], "", *lines, "", source]) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
