"""How far outside the statistics of Table I's demonstrations an expert's other episodes lie (issue 15).

The pretrained methods normalise observations with the demonstrations' mean and std (floored at the
task's ``obs_min_std``) and, by default, keep them frozen in fine-tuning
(``benchmarks/results/obs_stats/``). This collects ``n_exp`` demonstration steps of the task's
shipped expert (seed 0), then ``--fresh`` more steps of the same expert from other initial states,
normalises those with the demonstrations' statistics, and prints how often they reach the clip
(±10, as ``VecNormalize`` clips).

    ACPSTUDY_EXPERT_BANK=benchmarks/experts .venv/bin/python benchmarks/obs_clip.py HumanoidStandup-v5 1000
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from acpstudy.demonstrations import collect_demonstrations
from acpstudy.experts.record import ExpertConfig
from acpstudy.experts.store import get_expert
from acpstudy.normalization import observation_statistics
from acpstudy.tasks import get_task

CLIP = 10.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task")
    ap.add_argument("n_exp", type=int, help="demonstration steps (Table I's n_exp)")
    ap.add_argument("--fresh", type=int, default=5000, help="expert steps to normalise (default 5000)")
    args = ap.parse_args()
    task = get_task(args.task)
    with tempfile.TemporaryDirectory() as cache:  # the shipped expert comes from the bank
        expert = get_expert(task, ExpertConfig(), cache_dir=cache)
        demos = collect_demonstrations(expert, task, args.n_exp, seed=0)
        fresh = collect_demonstrations(expert, task, args.fresh, seed=123)
    rms = observation_statistics(demos.observations, min_std=task.obs_min_std)
    clipped = np.abs((fresh.observations - rms.mean) / np.sqrt(rms.var + 1e-8)) >= CLIP
    print(f"{args.task}: {clipped.shape[1]} observation dimensions, {args.n_exp} demonstration steps "
          f"(obs_min_std {task.obs_min_std:g}), {int((np.sqrt(rms.var) < 1e-3).sum())} with std below 1e-3; "
          f"of {args.fresh} fresh expert steps {clipped.any(axis=1).mean():.1%} have some dimension at the clip "
          f"({clipped.mean():.2%} of all entries; {int(clipped.any(axis=0).sum())} dimensions at some step)")


if __name__ == "__main__":
    main()
