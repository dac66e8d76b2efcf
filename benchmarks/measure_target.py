"""Measure an achievable target return G_tar for a task the zoo and Gymnasium give none for.

The rule (``acpstudy/tasks.py``, "measured" targets): train the task's expert algorithm with the
zoo's recipe (the expert's backend) for ``--steps`` steps, evaluate the deterministic actor every
``--every`` steps on 30 episodes, and take the best mean, rounded down to three significant
digits. This is what the zoo's benchmark scores are for the other tasks: the return of an agent
trained with the recommended algorithm, so it is reachable by construction. It writes the whole
learning curve, so the choice can be checked (one run, one seed, recorded).

Long runs resume: after every evaluation the model, its normalisation statistics and the curve so
far are saved to ``<out>.snapshot/`` (atomically, replacing the last one); started again with the
same arguments, the script continues from there. A resumed run is not bit-identical to an
uninterrupted one (SB3 does not save its random generators' states), and off-policy recipes also
save their replay buffer there (large; gitignored). The resumed steps are listed in ``resumed``.

    .venv/bin/python benchmarks/measure_target.py --task Pusher-v5 --steps 124100 --every 2000 \\
        --algo ppo --out benchmarks/results/targets/Pusher-v5-ppo.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from acpstudy.envs import make_vec_env
from acpstudy.evaluation import VectorEvaluator
from acpstudy.experts import actor_from_model
from acpstudy.experts.recipe import algorithm_class, recipe
from acpstudy.provenance import collect_provenance
from acpstudy.seeding import stage_seed, torch_threads
from acpstudy.tasks import get_task


class _Curve(BaseCallback):
    def __init__(self, every: int, evaluate, out: Path, record: dict) -> None:
        super().__init__()
        self.every, self.evaluate, self.out, self.record = every, evaluate, out, record
        self.next = every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.next += self.every
            ev = self.evaluate()
            self.record["curve"].append({"step": int(self.num_timesteps), "mean": ev.mean, "std": ev.std,
                                         "wall": self.record["_wall0"] + time.perf_counter() - self.record["_t0"]})
            print(f"{self.record['task']} step {self.num_timesteps:,}: {ev.mean:.5g} ± {ev.std:.3g}", flush=True)
            self._write()
            _snapshot(self.model, self.out, self.record)
        return True

    def _write(self) -> None:
        rec = {k: v for k, v in self.record.items() if not k.startswith("_")}
        best = max(self.record["curve"], key=lambda c: c["mean"])
        rec["best"] = best
        rec["target"] = _round_down(best["mean"])
        self.out.write_text(json.dumps(rec, indent=1))


def _round_down(x: float, digits: int = 3) -> float:
    if x == 0:
        return 0.0
    scale = 10 ** (digits - 1 - math.floor(math.log10(abs(x))))
    return math.floor(x * scale) / scale


def _snapshot_dir(out: Path) -> Path:
    return out.with_name(out.name + ".snapshot")


def _snapshot(model, out: Path, record: dict) -> None:
    """Model, normalisation and curve, through a temporary folder: a kill leaves one whole snapshot."""
    final = _snapshot_dir(out)
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    model.save(tmp / "model.zip")
    vn = model.get_vec_normalize_env()
    if vn is not None:
        vn.save(str(tmp / "vecnormalize.pkl"))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        model.save_replay_buffer(tmp / "buffer.pkl")
    state = {k: v for k, v in record.items() if not k.startswith("_")}
    state["wall"] = record["_wall0"] + time.perf_counter() - record["_t0"]
    (tmp / "state.json").write_text(json.dumps(state))
    old = final.with_name(final.name + ".old")
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)


@torch_threads()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True)
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--every", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--algo", help="the recipe's algorithm (default: the task's expert algorithm); "
                                  "ppo: the fine-tuning PPO's settings, as NP runs it")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    task = get_task(args.task, target_return=1.0)  # the target is what this measures
    r = recipe(task, args.algo or task.expert_algo, budget=args.steps)
    seed = stage_seed(args.seed, "target")
    venv = make_vec_env(task.env_id, n_envs=r.n_envs, seed=seed, flatten=not task.goal_conditioned)
    vn = None
    if r.norm_obs or r.norm_reward:
        venv = vn = VecNormalize(venv, norm_obs=r.norm_obs, norm_reward=r.norm_reward,
                                 gamma=float(r.kwargs.get("gamma", 0.99)))
    cls = algorithm_class(r.algo, r.backend)
    snap = _snapshot_dir(args.out)
    state = None
    if (snap / "state.json").exists():
        state = json.loads((snap / "state.json").read_text())
        stored = (state["task"], state["steps"], state["every"], state["seed"])
        if stored != (task.env_id, args.steps, args.every, args.seed):
            raise SystemExit(f"{snap} holds another measurement ({state['task']}, {state['steps']} steps, every "
                             f"{state['every']}, seed {state['seed']}); move it away or give its arguments")
        if vn is not None:
            venv = vn = VecNormalize.load(str(snap / "vecnormalize.pkl"), vn.venv)
        model = cls.load(snap / "model.zip", env=venv, device="cpu")
        if (snap / "buffer.pkl").exists():
            model.load_replay_buffer(snap / "buffer.pkl")
        print(f"resuming {task.env_id} from {snap} at step {model.num_timesteps:,}", flush=True)
    else:
        model = cls(r.policy, venv, seed=seed, device="cpu", **r.build_kwargs(task))
    evaluator = VectorEvaluator(task.env_id, n_episodes=30, seed=stage_seed(args.seed, "target-eval"),
                                flatten=not task.goal_conditioned)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record = {"task": task.env_id, "rule": f"best 30-episode mean of the {r.algo} recipe, rounded down to 3 digits",
              "algo": r.algo, "backend": r.backend, "hyperparams": r.source, "steps": args.steps,
              "every": args.every, "seed": args.seed, "curve": [],
              "command": f"benchmarks/measure_target.py --task {args.task} --steps {args.steps} --every {args.every}"
                         + (f" --algo {args.algo}" if args.algo else ""),
              "provenance": collect_provenance().to_dict(), "resumed": [], "_t0": time.perf_counter(), "_wall0": 0.0}
    if state is not None:
        record.update(curve=state["curve"], resumed=state.get("resumed", []) + [int(model.num_timesteps)],
                      _wall0=state["wall"])
    callback = _Curve(args.every, lambda: evaluator.evaluate(actor_from_model(model, vn)), args.out, record)
    callback.next = (int(model.num_timesteps) // args.every + 1) * args.every
    remaining = args.steps - int(model.num_timesteps)
    if remaining > 0:
        model.learn(remaining, callback=callback, reset_num_timesteps=state is None)


if __name__ == "__main__":
    main()
