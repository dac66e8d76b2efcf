"""Training speed of the Fetch experts' TQC+HER (SBX): the zoo's recipe against acpstudy's lighter one.

The zoo's FetchPush / FetchPickAndPlace / FetchSlide recipe trains 3x512 networks on batches of
2048; acpstudy's (``acpstudy.experts.recipe.LIGHTER``) keeps everything else and uses [256, 256]
and batch 256. Both are built from the recipe of FetchPush-v4, one XLA thread, warmed up (random
steps, then a few updates, so JAX has compiled), and timed side by side: round after round, each
learns ``--chunk`` steps in turn, so both see the same machine load.

    .venv/bin/python benchmarks/fetch_recipe_speed.py --out benchmarks/results/fetch_recipe_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from acpstudy.envs import make_vec_env
from acpstudy.experts.recipe import algorithm_class, recipe
from acpstudy.provenance import collect_provenance
from acpstudy.seeding import torch_threads
from acpstudy.tasks import get_task

ENV = "FetchPush-v4"
ZOO = {"batch_size": 2048, "net_arch": [512, 512, 512]}


def _build(variant: str, warmup: int):
    task = get_task(ENV)
    r = recipe(task, "tqc", backend="sbx")
    kwargs = r.build_kwargs(task)
    if variant == "zoo":
        kwargs["batch_size"] = ZOO["batch_size"]
        kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "net_arch": ZOO["net_arch"]}
    kwargs["learning_starts"] = warmup
    venv = make_vec_env(ENV, n_envs=r.n_envs, seed=0, flatten=False)
    model = algorithm_class("tqc", "sbx")(r.policy, venv, seed=0, device="cpu", **kwargs)
    return model, {"batch_size": kwargs["batch_size"], "net_arch": kwargs["policy_kwargs"]["net_arch"]}, r.source


@torch_threads()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--warmup", type=int, default=500, help="random steps before training starts")
    p.add_argument("--compile-steps", type=int, default=50, help="untimed training steps after the warm-up")
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--chunk", type=int, default=25, help="steps per model per round (the light one: x20)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    models = {}
    for variant in ("zoo", "light"):
        model, setting, source = _build(variant, args.warmup)
        model.learn(args.warmup + args.compile_steps)
        models[variant] = {"model": model, "setting": setting, "seconds": 0.0, "steps": 0}
        print(f"built {variant}: {setting}", flush=True)
    for k in range(args.rounds):
        for variant, m in models.items():
            n = args.chunk * (20 if variant == "light" else 1)  # about the same wall time each
            t0 = time.perf_counter()
            m["model"].learn(n, reset_num_timesteps=False)
            m["seconds"] += time.perf_counter() - t0
            m["steps"] += n
        print(f"round {k + 1}/{args.rounds}, load {os.getloadavg()[0]:.2f}", flush=True)
    rows = [{"variant": v, **m["setting"], "timed_steps": m["steps"], "seconds": m["seconds"],
             "steps_per_second": m["steps"] / m["seconds"],
             "days_per_1e6_steps": m["seconds"] / m["steps"] * 1e6 / 86400} for v, m in models.items()]
    for r in rows:
        print(f"{r['variant']:5s} {r['net_arch']} batch {r['batch_size']}: {r['steps_per_second']:.1f} steps/s, "
              f"{r['days_per_1e6_steps']:.2f} days per 1e6 steps")
    result = {
        "what": f"TQC+HER (SBX) training steps per second on {ENV}: the zoo's recipe against the lighter one",
        "hyperparams": source,
        "command": "benchmarks/fetch_recipe_speed.py "
        + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if k != "out"),
        "threads": {"xla": os.environ.get("XLA_FLAGS", "")},
        "load_average_1min_at_end": os.getloadavg()[0],
        "cores": os.cpu_count(),
        "rows": rows,
        "light_over_zoo": rows[1]["steps_per_second"] / rows[0]["steps_per_second"],
        "provenance": collect_provenance().to_dict(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
