"""How far SBX's TQC is from this core's limit: the update's arithmetic against the matmul peak.

``expert_speed.py`` measures SBX's TQC at 2.3x sb3-contrib's on Hopper (the issue asks for 3x),
and ``sbx_profile.py`` that two thirds of an SBX step is spent waiting for XLA's update. This
asks what is left to win: it counts the floating-point work of one TQC gradient step (XLA's
cost analysis of SBX's compiled ``_train``, and torch's FLOP counter on sb3-contrib's
``train``), times that update alone on both backends, times a whole training step (environment,
action selection, buffer, update) on both, and measures the single-thread matmul rate of this
core with XLA and with torch, at the networks' own shape (batch x 256 x 256) and at 1024^3.

The ceiling: if SBX's update ran at the matmul peak and the rest of its step cost what it costs
now, its step would take ``flops / peak + (step - update)``; sb3-contrib's step over that is the
largest SBX/SB3 ratio this core allows. One torch thread, one XLA thread, Hopper-v5, the zoo's
TQC hyperparameters (acpstudy's expert recipe).

    .venv/bin/python benchmarks/tqc_roofline.py --out benchmarks/results/tqc_roofline.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from expert_speed import _build  # the same models, built the same way (benchmarks/ is on sys.path)

from acpstudy.provenance import collect_provenance
from acpstudy.seeding import torch_threads


def _seconds_per_call(fn: Callable[[], Any], calls: int) -> float:
    fn()  # warm (compile, allocate)
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def _matmul_rates(m: int, k: int, calls: int) -> dict[str, float]:
    """GFLOP/s of a (m x k) @ (k x k) product, float32, XLA and torch, one thread each."""
    import jax
    import jax.numpy as jnp
    import torch

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((m, k), dtype=np.float32), rng.standard_normal((k, k), dtype=np.float32) / k**0.5

    def chain(x: Any, y: Any) -> Any:  # ten products, each on the last one's result: nothing to fold
        for _ in range(10):
            x = x @ y
        return x

    ja, jb = jnp.asarray(a), jnp.asarray(b)
    jit = jax.jit(chain)
    xla = _seconds_per_call(lambda: jax.block_until_ready(jit(ja, jb)), calls) / 10
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    with torch.no_grad():
        tor = _seconds_per_call(lambda: chain(ta, tb), calls) / 10
    flops = 2.0 * m * k * k
    return {"xla_gflops": flops / xla / 1e9, "torch_gflops": flops / tor / 1e9}


def _sbx_update(model: Any) -> tuple[Callable[[], Any], float]:
    """One SBX gradient step as a closure over recorded arguments, and XLA's count of its FLOPs."""
    import jax

    cls = type(model)
    jitted = cls.__dict__["_train"].__func__  # the jitted function under the classmethod
    recorded: list[tuple[Any, ...]] = []
    original = model._train

    def record(*args: Any) -> Any:
        recorded.append(args)
        return original(*args)

    model._train = record  # instance attribute: shadows the classmethod for one train() call
    try:
        model.train(gradient_steps=1, batch_size=model.batch_size)
    finally:
        del model._train
    args = recorded[0]
    cost = jitted.lower(cls, *args).compile().cost_analysis()
    if isinstance(cost, list):  # older jax: one dict per computation
        cost = cost[0]
    return (lambda: jax.block_until_ready(original(*args))), float(cost["flops"])


def _sb3_update(model: Any) -> tuple[Callable[[], Any], float]:
    """One sb3-contrib gradient step, and torch's count of its FLOPs (matmuls, forward and backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    def step() -> None:
        model.train(gradient_steps=1, batch_size=model.batch_size)

    counter = FlopCounterMode(display=False)
    with counter:
        step()
    return step, float(counter.get_total_flops())


def _step_rate(model: Any, steps: int) -> float:
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


@torch_threads()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--warmup", type=int, default=1000, help="random steps before training starts")
    p.add_argument("--updates", type=int, default=300, help="timed gradient steps per backend")
    p.add_argument("--steps", type=int, default=1000, help="timed training steps per backend")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    models = {}
    for backend in ("sbx", "sb3"):  # expert_speed.py's models: the recipe, learning_starts = the warm-up
        models[backend], source = _build("Hopper-v5", "tqc", backend, args.warmup)
        models[backend].learn(args.warmup + 200)  # random steps, then a few updates (JAX compiles)
    sbx, sb3 = models["sbx"], models["sb3"]
    sbx_update, sbx_flops = _sbx_update(sbx)
    sb3_update, sb3_flops = _sb3_update(sb3)
    rows: dict[str, dict[str, float]] = {}
    for name, update, flops, model in (("sbx", sbx_update, sbx_flops, sbx), ("sb3", sb3_update, sb3_flops, sb3)):
        update_s = _seconds_per_call(update, args.updates)
        step_s = 1.0 / _step_rate(model, args.steps)
        rows[name] = {"update_flops": flops, "update_ms": update_s * 1e3, "update_gflops": flops / update_s / 1e9,
                      "step_ms": step_s * 1e3, "steps_per_second": 1.0 / step_s,
                      "rest_of_step_ms": max(step_s - update_s, 0.0) * 1e3}
        print(f"{name}: {flops / 1e6:.0f} MFLOP per update, update {update_s * 1e3:.2f} ms "
              f"({flops / update_s / 1e9:.1f} GFLOP/s), step {step_s * 1e3:.2f} ms", flush=True)
    batch = sbx.batch_size
    net = sbx.policy_kwargs.get("net_arch") or [256, 256]  # the zoo sets none for Hopper: SBX's default
    width = int(net[0])
    peaks = {"net_shape": {"shape": [batch, width, width], **_matmul_rates(batch, width, 200)},
             "large": {"shape": [1024, 1024, 1024], **_matmul_rates(1024, 1024, 10)}}
    for k, v in peaks.items():
        print(f"matmul {k} {v['shape']}: XLA {v['xla_gflops']:.1f}, torch {v['torch_gflops']:.1f} GFLOP/s")
    peak = max(peaks["large"]["xla_gflops"], peaks["large"]["torch_gflops"],
               peaks["net_shape"]["xla_gflops"], peaks["net_shape"]["torch_gflops"])
    # sb3-contrib's matmul work is the algorithm's; XLA's count adds elementwise work
    best_update_ms = sb3_flops / (peak * 1e9) * 1e3
    best_step_ms = best_update_ms + rows["sbx"]["rest_of_step_ms"]
    result = {
        "what": "SBX vs sb3-contrib TQC on Hopper-v5: FLOPs per gradient step, achieved GFLOP/s, "
                "the single-thread matmul peak, and the largest SBX/SB3 step ratio it allows",
        "command": f"benchmarks/tqc_roofline.py --warmup {args.warmup} --updates {args.updates} --steps {args.steps}",
        "hyperparams": source, "batch_size": batch, "net_width": width,
        "backends": rows, "matmul_peaks": peaks, "peak_gflops": peak,
        "measured_step_ratio": rows["sb3"]["step_ms"] / rows["sbx"]["step_ms"],
        "update_ratio": rows["sb3"]["update_ms"] / rows["sbx"]["update_ms"],
        "sbx_update_share_of_peak": rows["sbx"]["update_gflops"] / peak,
        "ceiling_step_ratio": rows["sb3"]["step_ms"] / best_step_ms,
        "ceiling_update_ms": best_update_ms,
        "load_average_1min_at_end": os.getloadavg()[0], "cores": os.cpu_count(),
        "provenance": collect_provenance().to_dict(),
    }
    print(f"step ratio {result['measured_step_ratio']:.2f}x measured; ceiling {result['ceiling_step_ratio']:.2f}x "
          f"(SBX's update at {result['sbx_update_share_of_peak']:.0%} of the {peak:.1f} GFLOP/s peak)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
