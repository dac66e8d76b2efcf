"""What one expert evaluation costs: deterministic episodes of a snapshot's actor, timed, with the
share of the time spent in MuJoCo's ``mj_step`` (cProfile).

    .venv/bin/python benchmarks/eval_speed.py --task Ant-v5 --algo sac \\
        --model benchmarks/experts/.snapshots/Ant-v5/model.zip --episodes 30
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time
from pathlib import Path

import torch

from acpstudy.evaluation import VectorEvaluator
from acpstudy.experts.actor import actor_from_model
from acpstudy.experts.recipe import algorithm_class, recipe
from acpstudy.tasks import get_task


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True)
    p.add_argument("--algo", required=True)
    p.add_argument("--model", type=Path, required=True, help="a snapshot's model.zip")
    p.add_argument("--episodes", type=int, default=30)
    args = p.parse_args()
    torch.set_num_threads(1)
    task = get_task(args.task)
    r = recipe(task, args.algo)
    model = algorithm_class(r.algo, r.backend).load(args.model, device="cpu")
    actor = actor_from_model(model, None)
    with VectorEvaluator(task.env_id, n_episodes=args.episodes, seed=1, flatten=not task.goal_conditioned) as ev:
        profile = cProfile.Profile()
        t0 = time.perf_counter()
        profile.enable()
        e = ev.evaluate(actor)
        profile.disable()
        seconds = time.perf_counter() - t0
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    mj = sum(v[2] for k, v in stats.items() if k[2] == "<built-in method mujoco._functions.mj_step>")
    print(json.dumps({"task": task.env_id, "algo": r.algo, "backend": r.backend, "episodes": args.episodes,
                      "mean_return": round(e.mean, 1), "std": round(e.std, 1), "steps": e.steps,
                      "seconds_profiled": round(seconds, 1), "steps_per_second_profiled": round(e.steps / seconds),
                      "mj_step_share": round(mj / seconds, 2)}))


if __name__ == "__main__":
    main()
