"""How long an off-policy expert (the zoo's TQC) takes to train here, per environment step.

Issue 6 leaves Hopper (and the other TQC/TD3 tasks) out of the reproduction; this measures why:
TQC with the zoo's Hopper-v4 settings (SB3-contrib defaults: 256x256 nets, 2 critics x 25
quantiles, batch 256, one gradient step per environment step), one torch thread, timed over
``--steps`` steps after ``learning_starts`` (warm-up steps are cheap and not timed).

    .venv/bin/python benchmarks/offpolicy_expert_speed.py --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import torch
from sb3_contrib import TQC

from acpstudy.provenance import collect_provenance


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--warmup", type=int, default=1000, help="random steps before training (the zoo: 10000)")
    p.add_argument("--steps", type=int, default=3000, help="timed training steps")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = gym.make(args.env)
    model = TQC("MlpPolicy", env, learning_starts=args.warmup, top_quantiles_to_drop_per_net=5, seed=0, device="cpu")
    model.learn(total_timesteps=args.warmup + 1)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    rate = args.steps / seconds
    result = {
        "env": args.env,
        "algo": "tqc (rl_zoo3 hyperparams/tqc.yml:Hopper-v4)",
        "timed_steps": args.steps,
        "seconds": seconds,
        "steps_per_second": rate,
        "hours_per_100k_steps": 100_000 / rate / 3600,
        "cores": os.cpu_count(),
        "load_average_1min_after": os.getloadavg()[0],  # other work on the machine slows this down
        "provenance": collect_provenance().to_dict(),
    }
    print(f"{args.env} TQC: {rate:.0f} steps/s, {result['hours_per_100k_steps']:.2f} h per 100k steps")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "offpolicy_expert_speed.json").write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
