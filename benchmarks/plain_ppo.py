"""PPO from scratch with nothing of acpstudy in the loop: Stable-Baselines3 and the zoo's YAML only.

A check of NP (issue 15, item 4): where our NP stays far below the zoo's benchmark score that
defines G_tar (Hopper-v5: every seed ends near 1,000, the return of standing still, against the
zoo's 2,410 on v3), is it our pipeline or the task? This runs the zoo's hyperparameters for a
task exactly as rl_zoo3 would (``hyperparams/ppo.yml`` of the installed rl_zoo3, its
``normalize: true`` as ``VecNormalize`` of observations and rewards, ``n_envs`` environments,
``policy_kwargs`` evaluated with ``torch.nn``), and evaluates the deterministic policy on
``--episodes`` episodes every ``--every`` steps with the training normalisation frozen, as
rl_zoo3's evaluation does. It writes the curve and where it came from (versions, git revision,
seed, the hyperparameters) as JSON; nothing here imports acpstudy but its provenance record.

    .venv/bin/python benchmarks/plain_ppo.py --env Hopper-v5 --zoo-key Hopper-v4 --steps 400000 \\
        --every 20000 --episodes 10 --seed 0 --out benchmarks/results/hopper_diagnosis/plain-ppo-seed0.json

``--env-kwargs JSON`` passes keyword arguments to ``gymnasium.make`` for training and evaluation
alike, e.g. Ant-v5 as v4 made it (no contact forces in the observation, no contact cost):
``--env-kwargs '{"include_cfrc_ext_in_observation": false, "contact_cost_weight": 0}'``.

``--figure PNG --ours STORAGE:STUDY`` (no training) draws that curve, and those of ``--also JSON``
(other runs of this script), over every seed of an acpstudy NP study's stored curves, e.g.
``--ours sqlite:///benchmarks/results/reproduction/studies.db:Hopper-v5-np``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from acpstudy.provenance import collect_provenance

#: keys of the zoo's YAML this script does not implement (it would train something else)
UNSUPPORTED = ("env_wrapper", "vec_env_wrapper", "frame_stack", "callback")


def zoo_hyperparams(key: str) -> dict[str, Any]:
    import rl_zoo3

    path = Path(rl_zoo3.__file__).parent / "hyperparams" / "ppo.yml"
    entries = yaml.safe_load(path.read_text())
    if key not in entries:
        raise SystemExit(f"plain_ppo.py: error: rl_zoo3's ppo.yml has no entry {key!r}")
    entry = dict(entries[key])
    if unsupported := sorted(set(entry) & set(UNSUPPORTED)):
        raise SystemExit(f"plain_ppo.py: error: zoo entry {key} uses {', '.join(unsupported)}, "
                         "which this script does not apply")
    if "policy_kwargs" in entry:
        entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"nn": torch.nn, "dict": dict})  # the zoo's own format
    return entry


def split_recipe(hp: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any] | None, int]:
    """PPO's keyword arguments, VecNormalize's (None: no normalisation) and n_envs, as rl_zoo3's
    ExperimentManager reads them: ``lin_X`` schedules become linear from X to 0, ``normalize`` may be
    a dict (or its Python text) of VecNormalize arguments, whose gamma is the algorithm's."""
    from rl_zoo3.utils import linear_schedule

    hp = dict(hp)
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if isinstance(hp.get(key), str):
            hp[key] = linear_schedule(float(hp[key].split("_")[1]))
    normalize = hp.pop("normalize", False)
    if isinstance(normalize, str):
        normalize = eval(normalize, {"dict": dict})
    norm_kwargs = None
    if normalize:
        norm_kwargs = dict(normalize) if isinstance(normalize, dict) else {}
        norm_kwargs["gamma"] = float(hp.get("gamma", 0.99))
    n_envs = int(hp.pop("n_envs", 1))
    for key in ("n_timesteps", "policy"):
        hp.pop(key, None)
    return hp, norm_kwargs, n_envs


def evaluate(model: PPO, train_env: VecEnv, env_id: str, episodes: int, seed: int,
             env_kwargs: dict[str, Any]) -> float:
    env = gym.make(env_id, **env_kwargs)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            norm = obs[None].astype(np.float32)
            if isinstance(train_env, VecNormalize):
                norm = train_env.normalize_obs(norm)
            action, _ = model.predict(norm, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action[0])
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


class Curve(BaseCallback):
    def __init__(self, every: int, run: Any) -> None:
        super().__init__()
        self.every, self.run, self.next = every, run, every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.next += self.every
            self.run(self.num_timesteps)
        return True


def _label(record: dict[str, Any]) -> str:
    kwargs = record.get("env_kwargs") or {}
    extra = f", {', '.join(f'{k}={v}' for k, v in kwargs.items())}" if kwargs else ""
    return f"Stable-Baselines3 alone, zoo {record['zoo_key']}, seed {record['seed']}{extra}"


def split_ours(ours: str) -> tuple[str, str]:
    """``STORAGE_URL:STUDY`` as (URL, study): the split whose right part is a study of the left's
    storage, so that a study of a user's task (``module:EnvId-np``) keeps its colon."""
    import optuna

    for i in (i for i in range(len(ours) - 1, 0, -1) if ours[i] == ":"):
        url, name = ours[:i], ours[i + 1:]
        if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).is_file():
            continue  # opening it would create the file
        try:
            names = optuna.get_all_study_names(storage=url)
        except Exception:  # not a storage URL yet: move the split left
            continue
        if name in names:
            return url, name
    raise SystemExit(f"plain_ppo.py: --ours {ours!r} names no study of its storage (STORAGE_URL:STUDY)")


def figure(out: Path, records: list[dict[str, Any]], ours: str, png: Path, target: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    url, study_name = split_ours(ours)
    trial = optuna.load_study(study_name=study_name, storage=url).best_trial
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for curve in trial.user_attrs["curves"]:
        ax.plot([s / 1000 for s in curve["steps"]], curve["mean"], lw=0.8, alpha=0.7,
                label=f"acpstudy NP ({study_name}), seed {curve['seed']}")
    for record, style in zip(records, ("k.-", "m.--", "c.-.", "y.:")):
        points = record["curve"]
        ax.plot([p["steps"] / 1000 for p in points], [p["return"] for p in points], style, lw=1.5,
                label=_label(record))
    ax.set_xlim(0, max(p["steps"] for r in records for p in r["curve"]) / 1000 * 1.05)
    record = records[0]
    if target is not None:
        ax.axhline(target, color="r", lw=0.8, ls=":", label=f"G_tar {target:g}")
    ax.set_xlabel("environment steps (thousands)")
    ax.set_ylabel("mean return (deterministic)")
    ax.set_title(f"{record['env']}: PPO from scratch, ours and SB3's ({out.name})", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)  # below: the curves stay visible
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env")
    p.add_argument("--zoo-key", help="the entry of rl_zoo3's ppo.yml, e.g. Hopper-v4")
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--every", type=int, default=10000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--env-kwargs", default="{}", help="JSON object of gymnasium.make keyword arguments")
    p.add_argument("--figure", type=Path, help="draw --out's curve over --ours (no training)")
    p.add_argument("--target", type=float, help="G_tar, drawn as a line by --figure")
    p.add_argument("--also", type=Path, action="append", default=[], help="another run's JSON for --figure")
    p.add_argument("--ours", help="STORAGE_URL:STUDY of the acpstudy NP study to compare with")
    args = p.parse_args()
    if args.figure:
        missing = [str(f) for f in [args.out, *args.also] if not f.exists()]
        if not args.ours or missing:
            p.error(f"--figure needs --ours and existing runs (missing: {', '.join(missing) or 'none'})")
        records = [json.loads(f.read_text()) for f in [args.out, *args.also]]
        figure(args.out, records, args.ours, args.figure, args.target)
        return
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as e:
        p.error(f"--env-kwargs is not JSON: {e}")
    if not isinstance(env_kwargs, dict):
        p.error("--env-kwargs must be a JSON object")
    if not (args.env and args.zoo_key and args.steps):
        p.error("training needs --env, --zoo-key and --steps")
    torch.set_num_threads(1)
    hp = zoo_hyperparams(args.zoo_key)
    record: dict[str, Any] = {"env": args.env, "zoo_key": args.zoo_key, "seed": args.seed, "steps": args.steps,
                              "every": args.every, "episodes": args.episodes, "env_kwargs": env_kwargs,
                              "hyperparams": {k: str(v) for k, v in hp.items()},
                              "provenance": collect_provenance().to_dict(), "curve": []}
    hp, norm_kwargs, n_envs = split_recipe(hp)
    venv: VecEnv = make_vec_env(args.env, n_envs=n_envs, seed=args.seed, env_kwargs=env_kwargs)
    if norm_kwargs is not None:
        venv = VecNormalize(venv, **norm_kwargs)
    model = PPO("MlpPolicy", venv, seed=args.seed, verbose=0, device="cpu", **hp)
    start = time.time()

    def run(steps: int) -> None:
        mean = evaluate(model, venv, args.env, args.episodes, seed=10_000 + args.seed * 1000, env_kwargs=env_kwargs)
        record["curve"].append({"steps": steps, "return": mean, "wall_seconds": round(time.time() - start, 1)})
        print(f"{args.env} seed {args.seed}: {steps:,} steps, return {mean:.1f}", flush=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(record, indent=1) + "\n")
        os.replace(tmp, args.out)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.learn(args.steps, callback=Curve(args.every, run))


if __name__ == "__main__":
    main()
