"""Where an SBX (JAX) expert's training step goes: the jitted update, or Python around it.

Why the SBX/SB3 speed-up of ``expert_speed.py`` stays below 3x: if SBX's step were mostly Python
and dispatch, there would be something to win around the update; if it is mostly waiting for
XLA's computation of the update (the losses' ``.item()`` blocks until the jitted ``train`` step is
done), the update itself is the floor on one core. One model with acpstudy's expert recipe, one
XLA thread, profiled with cProfile over ``--steps`` training steps after a warm-up and compile.

    .venv/bin/python benchmarks/sbx_profile.py --env Hopper-v5 --algo tqc --out benchmarks/results/sbx_profile.json
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import time
from pathlib import Path

from acpstudy.envs import make_vec_env
from acpstudy.experts.recipe import algorithm_class, recipe
from acpstudy.provenance import collect_provenance
from acpstudy.seeding import torch_threads
from acpstudy.tasks import get_task

#: (label, file suffix, function name): the cumulative time of each part of a step
PARTS = [
    ("update: waiting for XLA's result", "jax/_src/numpy/array_methods.py", "_item"),
    ("update: all of train()", "tqc.py", "train"),
    ("action selection (predict)", "off_policy_algorithm.py", "_sample_action"),
    ("environment step", "dummy_vec_env.py", "step_wait"),
    ("replay buffer sample", "buffers.py", "sample"),
]


@torch_threads()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--algo", default="tqc", choices=["tqc", "sac", "td3"])
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    task = get_task(args.env)
    r = recipe(task, args.algo, backend="sbx")
    kwargs = {**r.build_kwargs(task), "learning_starts": args.warmup}
    venv = make_vec_env(args.env, n_envs=r.n_envs, seed=0, flatten=not task.goal_conditioned)
    model = algorithm_class(args.algo, "sbx")(r.policy, venv, seed=0, device="cpu", **kwargs)
    model.learn(args.warmup + 200)  # random steps, then compile
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    model.learn(args.steps, reset_num_timesteps=False)
    prof.disable()
    seconds = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    parts = {}
    for label, suffix, name in PARTS:
        cum = sum(v[3] for (file, _, fn), v in stats.items() if fn == name and file.endswith(suffix))
        parts[label] = {"seconds": round(cum, 3), "share": round(cum / seconds, 3)}
        print(f"{label:36s} {cum:7.2f} s  {cum / seconds:5.1%}")
    result = {
        "what": "cProfile of one SBX expert's training steps (cumulative seconds per part)",
        "command": f"benchmarks/sbx_profile.py --env {args.env} --algo {args.algo} --warmup {args.warmup} "
        f"--steps {args.steps}",
        "env": args.env, "algo": args.algo, "hyperparams": r.source, "steps": args.steps,
        "seconds": round(seconds, 2), "steps_per_second_profiled": round(args.steps / seconds, 1),
        "parts": parts, "load_average_1min_at_end": os.getloadavg()[0], "cores": os.cpu_count(),
        "provenance": collect_provenance().to_dict(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
