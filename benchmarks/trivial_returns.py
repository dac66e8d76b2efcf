"""Returns of the two trivial policies, random actions and zero actions, next to G_tar and G_exp.

For a target at or below zero the expert target is ``c`` of the way to G_tar from the better of
the two (``acpstudy.experts.expert_target``). This prints and writes what each gives, and the
target the old rule (random actions alone) gave, so that the choice can be checked per task:

    .venv/bin/python benchmarks/trivial_returns.py --tasks Reacher-v5 FetchReach-v4 \\
        --out benchmarks/results/reacher_diagnosis/trivial_returns.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from acpstudy.experts import centre_return, expert_target, random_return
from acpstudy.provenance import collect_provenance
from acpstudy.tasks import get_task


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", required=True)
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fraction", type=float, default=0.65, help="c (default 0.65)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    rows = []
    for env_id in args.tasks:
        task = get_task(env_id)
        g_rand = random_return(task, episodes=args.episodes, seed=args.seed)
        g_zero = centre_return(task, episodes=args.episodes, seed=args.seed)
        g_0 = max(g_rand, g_zero)
        row = {
            "task": env_id,
            "target_return": task.target_return,
            "random_actions": g_rand,
            "zero_actions": g_zero,
            "expert_target": expert_target(task, args.fraction, baseline=lambda g=g_0: g),
            "expert_target_from_random_alone": expert_target(task, args.fraction, baseline=lambda g=g_rand: g),
        }
        rows.append(row)
        print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record = {"episodes": args.episodes, "seed": args.seed, "fraction": args.fraction, "rows": rows,
              "provenance": collect_provenance().to_dict()}
    args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
