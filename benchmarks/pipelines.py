"""Benchmark of the pipelines: sample efficiency against the paper, and speed against bare SB3.

Part 1 runs NP, AP and ACP (default configuration: the zoo's PPO hyperparameters, Table I's
n_exp, n_rol = 1000) on InvertedPendulum-v5 (5 seeds) and InvertedDoublePendulum-v5 (3 seeds)
and tabulates n_tot per method (mean, std, median, min-max) with the reductions
``1 - n_tot(ACP) / n_tot(X)`` next to the paper's Table I.

Part 2 measures speed, one process alone on the machine:
* fine-tuning throughput: acpstudy's fine-tuning (SB3 PPO plus its hooks, evaluation excluded)
  against a bare ``PPO.learn`` with the same hyperparameters and steps;
* evaluation: 30 episodes through the vectorised evaluator against SB3's ``evaluate_policy``,
  microseconds per environment step, with the same policy.

The "Reading" section of the committed ``pipelines.md`` is written by hand from the runs and is
not regenerated. Every finished run is appended to ``<out>/<tag>_runs.jsonl`` at once; started again with the same
arguments, the script runs only what that file lacks (so an interrupted run resumes).

Usage (the committed results came from exactly this; ``budget=500000`` caps every run at half
the default budget, five times the paper's NP on InvertedDoublePendulum, to bound the time):

    .venv/bin/python benchmarks/pipelines.py --out benchmarks/results --set budget=500000
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

TASKS = {"InvertedPendulum-v5": 5, "InvertedDoublePendulum-v5": 3}
METHODS = ("np", "ap", "acp")


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _run_one(job: tuple[str, str, int, str, dict[str, Any]]) -> dict[str, Any]:
    from acpstudy.params import apply_params
    from acpstudy.pipelines import PipelineConfig, run_pipeline
    from acpstudy.tasks import get_task

    env_id, method, seed, cache, params = job
    config = apply_params(PipelineConfig(task=get_task(env_id), method=method, seed=seed), params)
    result = run_pipeline(config, cache_dir=cache)
    d = result.to_dict()
    print(
        f"{env_id} {method} seed {seed}: n_tot {result.n_tot} reached {result.reached} "
        f"({sum(result.wall_seconds.values()):.0f} s)",
        flush=True,
    )
    return d


def sample_efficiency(cache: str, workers: int, params: dict[str, Any], log: Path) -> list[dict[str, Any]]:
    """All runs, each appended to ``log`` (JSON lines) as it finishes; runs already in ``log``
    with the same task, method, seed and parameters are kept and not run again."""
    from acpstudy.experts import ExpertConfig, get_expert
    from acpstudy.tasks import get_task

    _init_worker()
    done: dict[tuple[str, str, int], dict[str, Any]] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            if r.get("benchmark_params") == params:
                done[(r["env_id"], r["method"], r["seed"])] = r
    for env_id in TASKS:  # build the experts first, one at a time
        get_expert(get_task(env_id), ExpertConfig(), cache_dir=cache, progress=False)
    jobs = [(env_id, m, s, cache, params) for env_id, n in TASKS.items() for m in METHODS for s in range(n)]
    todo = [j for j in jobs if j[:3] not in done]
    print(f"{len(jobs) - len(todo)} runs found in {log}, {len(todo)} to run", flush=True)
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool, log.open("a") as f:
        for r in pool.imap_unordered(_run_one, todo):
            r["benchmark_params"] = params
            f.write(json.dumps(r) + "\n")
            f.flush()
            done[(r["env_id"], r["method"], r["seed"])] = r
    return [done[j[:3]] for j in jobs]


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    from acpstudy.tasks import paper_table

    out: dict[str, Any] = {}
    for env_id in TASKS:
        name = env_id.split("-v")[0]
        paper = paper_table()[name]
        rows: dict[str, Any] = {}
        for m in METHODS:
            rs = [r for r in runs if r["env_id"] == env_id and r["method"] == m]
            tots = [r["n_tot"] for r in rs]
            rows[m] = {
                "seeds": len(rs),
                "reached": sum(r["reached"] for r in rs),
                "mean": statistics.fmean(tots),
                "std": statistics.pstdev(tots),
                "median": statistics.median(tots),
                "min": min(tots),
                "max": max(tots),
                "n_exp": statistics.fmean(r["n_exp"] for r in rs),
                "n_rol": statistics.fmean(r["n_rol"] for r in rs),
                "n_fine": statistics.fmean(r["n_fine"] for r in rs),
                "pretrained_return": (statistics.fmean(r["pretrained_return"] for r in rs) if m != "np" else None),
                "expert_return": rs[0]["expert"]["achieved_return"] if rs[0]["expert"] else None,
            }
        acp = rows["acp"]["mean"]
        out[env_id] = {
            "methods": rows,
            "reduction_vs_np": 100 * (1 - acp / rows["np"]["mean"]),
            "reduction_vs_ap": 100 * (1 - acp / rows["ap"]["mean"]),
            "paper": {
                "np": paper["np_ppo"],
                "ap": paper["ap_tot"],
                "acp": paper["acp_tot"],
                "reduction_vs_np": paper["reduction_vs_np"],
                "reduction_vs_ap": paper["reduction_vs_ap"],
            },
        }
    return out


# -- speed -----------------------------------------------------------------------------------


def speed(steps: int) -> dict[str, Any]:
    import numpy as np
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from acpstudy.config import EvalConfig
    from acpstudy.envs import make_env, make_vec_env
    from acpstudy.evaluation import VectorEvaluator, policy_actor
    from acpstudy.finetune import FineTuneConfig, fine_tune
    from acpstudy.normalization import Normalizer, wrap_vec_normalize
    from acpstudy.policies import build_policy, policy_spec
    from acpstudy.tasks import get_task

    _init_worker()
    out: dict[str, Any] = {}
    for env_id in ("InvertedPendulum-v5", "InvertedDoublePendulum-v5", "Hopper-v5"):
        task = get_task(env_id)
        ppo = task.ppo
        # bare SB3
        venv = wrap_vec_normalize(make_vec_env(env_id, n_envs=ppo.n_envs, seed=0), ppo)
        bare = PPO("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs=ppo.policy_kwargs(), **ppo.ppo_kwargs())
        t0 = time.perf_counter()
        bare.learn(total_timesteps=steps)
        bare_sps = bare.num_timesteps / (time.perf_counter() - t0)
        # acpstudy's fine-tuning, same hyperparameters, evaluations pushed past the budget
        venv = wrap_vec_normalize(make_vec_env(env_id, n_envs=ppo.n_envs, seed=0), ppo)
        cls, kwargs = policy_spec(ppo, pretrained=False, residual=False, log_std=-2.0)
        policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
        cfg = FineTuneConfig(target=1e12, budget=steps, eval=EvalConfig(every=10 * steps, episodes=1))
        with VectorEvaluator(env_id, n_episodes=1, seed=0) as ev:
            result, model = fine_tune(policy, kwargs, venv, ppo, cfg, ev, seed=0)
        ours_sps = model.num_timesteps / (result.wall_seconds - result.eval_seconds)
        # evaluation: the trained bare model, 30 episodes, both ways
        norm = Normalizer(obs_rms=venv.obs_rms if ppo.normalize_obs else None)
        with VectorEvaluator(env_id, n_episodes=30, seed=1) as ev:
            t0 = time.perf_counter()
            vec = ev.evaluate(policy_actor(bare.policy, norm))
            vec_us = 1e6 * (time.perf_counter() - t0) / vec.steps
        from stable_baselines3.common.vec_env import VecNormalize

        eval_env: Any = DummyVecEnv([lambda env_id=env_id: Monitor(make_env(env_id))])
        if ppo.normalize_obs:
            eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
            eval_env.obs_rms = venv.obs_rms
        t0 = time.perf_counter()
        rets, lens = evaluate_policy(
            bare, eval_env, n_eval_episodes=30, deterministic=True, return_episode_rewards=True
        )
        seq_us = float(1e6 * (time.perf_counter() - t0) / sum(lens))
        out[env_id] = {
            "train_steps": steps,
            "bare_ppo_steps_per_s": bare_sps,
            "acpstudy_steps_per_s": ours_sps,
            "overhead_percent": 100 * (bare_sps / ours_sps - 1),
            "eval_vectorised_us_per_step": vec_us,
            "eval_sb3_us_per_step": seq_us,
            "eval_speedup": seq_us / vec_us,
            "eval_steps_vectorised": vec.steps,
            "eval_steps_sb3": int(sum(lens)),
            "eval_mean_vectorised": vec.mean,
            "eval_mean_sb3": float(np.mean(rets)),
        }
        print(env_id, json.dumps(out[env_id]), flush=True)
    return out


# -- report ----------------------------------------------------------------------------------


def _k(x: float | None) -> str:
    return "-" if x is None else f"{x / 1000:.1f}k"


def render(summary: dict[str, Any], speeds: dict[str, Any] | None, meta: dict[str, Any]) -> str:
    lines = [
        "# Pipelines benchmark",
        "",
        f"Command: `{meta['command']}`",
        "",
        f"Machine: {meta['machine']}; git {meta['git_revision']}; {meta['date']}.",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()),
        "",
        "## Sample efficiency (n_tot, environment steps to reach G_tar)",
        "",
        "Default configuration: the zoo's PPO hyperparameters, Table I's n_exp, n_rol = 1000, 30-episode "
        f"evaluation every 1000 steps, budget {int(meta['params'].get('budget', 1_000_000)):,} fine-tuning steps"
        + (f"; also set: {', '.join(f'{k}={v}' for k, v in meta['params'].items() if k != 'budget')}"
           if set(meta["params"]) - {"budget"} else "")
        + ". n_tot counts every step taken for data or training; a seed that does not reach G_tar counts "
        "n_exp + n_rol + the budget (the study objective's rule).",
        "",
        "| task | method | seeds (reached) | mean ± std | median | min - max | mean n_exp / n_rol / n_fine | paper |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for env_id, s in summary.items():
        for m, row in s["methods"].items():
            lines.append(
                f"| {env_id} | {m.upper()} | {row['seeds']} ({row['reached']}) | {_k(row['mean'])} ± {_k(row['std'])} "
                f"| {_k(row['median'])} | {_k(row['min'])} - {_k(row['max'])} "
                f"| {_k(row['n_exp'])} / {_k(row['n_rol'])} / {_k(row['n_fine'])} | {_k(s['paper'][m])} |"
            )
    lines += ["", "| task | ACP vs NP | paper | ACP vs AP | paper |", "|---|---|---|---|---|"]
    for env_id, s in summary.items():
        p = s["paper"]
        lines.append(
            f"| {env_id} | {s['reduction_vs_np']:.1f}% | {p['reduction_vs_np']:.1f}% "
            f"| {s['reduction_vs_ap']:.1f}% | {p['reduction_vs_ap']:.1f}% |"
        )
    if speeds:
        lines += [
            "",
            "## Speed (one process alone, torch on one thread)",
            "",
            "| task | bare SB3 PPO.learn steps/s | acpstudy fine-tuning steps/s | overhead | "
            "30-episode eval: vectorised µs/step | SB3 evaluate_policy µs/step | speed-up |",
            "|---|---|---|---|---|---|---|",
        ]
        for env_id, s in speeds.items():
            lines.append(
                f"| {env_id} | {s['bare_ppo_steps_per_s']:.0f} | {s['acpstudy_steps_per_s']:.0f} "
                f"| {s['overhead_percent']:+.1f}% | {s['eval_vectorised_us_per_step']:.0f} "
                f"| {s['eval_sb3_us_per_step']:.0f} | {s['eval_speedup']:.1f}x |"
            )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--cache", default=str(Path.home() / ".cache" / "acpstudy"))
    parser.add_argument("--workers", type=int, default=2, help="processes for part 1 (part 2 runs alone)")
    parser.add_argument("--speed-steps", type=int, default=20_000)
    parser.add_argument("--set", dest="params", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--tag", default="pipelines", help="file name stem of the results")
    parser.add_argument("--render-only", action="store_true", help="rewrite <tag>.md from <tag>.json")
    args = parser.parse_args()
    if args.render_only:
        stored = json.loads((args.out / f"{args.tag}.json").read_text())
        (args.out / f"{args.tag}.md").write_text(render(stored["summary"], stored["speed"], stored["meta"]))
        return 0

    from acpstudy.params import parse_assignment
    from acpstudy.provenance import git_revision, package_versions

    params = dict(parse_assignment(p) for p in args.params)
    args.out.mkdir(parents=True, exist_ok=True)
    runs = sample_efficiency(args.cache, args.workers, params, args.out / f"{args.tag}_runs.jsonl")
    summary = summarise(runs)
    speeds = None if args.skip_speed else speed(args.speed_steps)
    meta = {
        "command": " ".join([".venv/bin/python", *sys.argv]),
        "machine": f"{platform.node()}, {mp.cpu_count()} cores, {platform.platform()}",
        "git_revision": git_revision(),
        "versions": package_versions(),
        "date": time.strftime("%Y-%m-%d"),
        "params": params,
    }
    (args.out / f"{args.tag}.json").write_text(
        json.dumps({"meta": meta, "summary": summary, "speed": speeds}, indent=1)
    )
    (args.out / f"{args.tag}.md").write_text(render(summary, speeds, meta))
    print((args.out / f"{args.tag}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
