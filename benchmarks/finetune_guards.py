"""Fine-tuning that keeps what pretraining gave (issue 12): the guards, measured.

Two kinds of runs, each a full pipeline (``acpstudy.pipelines.run_pipeline``), appended to
``<out>/runs.jsonl`` as it finishes (started again, the script runs only what the file lacks):

* ``reach``: pipelines until G_tar (``--budget`` at most), the paper's metric ``n_tot``; used to
  choose the defaults of the guards, the rollout mode and the evaluation schedule.
* ``curves``: the first ``--steps`` fine-tuning steps with an unreachable target, so that every
  run trains the whole span: the return curve (evaluated after each early update, then every
  1,000 steps), the critic's explained variance on held-out rollout episodes and on PPO's first
  rollout, for AP, ACP and ACP with an untrained critic (``n_rol = 0``), each with the default
  guards and with none.

``report`` writes ``<out>/summary.md`` (tables) and ``<out>/figures/*.png`` from ``runs.jsonl``.

A *preset* is a named set of pipeline parameters (``--set`` names) applied on top of the
defaults; ``none`` turns every guard off, ``default`` is the defaults as they are. Examples
(the committed measurement used exactly the commands in ``<out>/COMMANDS.md``):

    PYTHONPATH=. .venv/bin/python benchmarks/finetune_guards.py reach \\
        --tasks InvertedPendulum-v5 --methods acp --seeds 0,1,2 --presets none,default --budget 50000
    PYTHONPATH=. .venv/bin/python benchmarks/finetune_guards.py curves \\
        --tasks InvertedDoublePendulum-v5 --methods ap,acp,acp-random-critic --seeds 0,1,2 --presets none,default
    PYTHONPATH=. .venv/bin/python benchmarks/finetune_guards.py report

One process, torch on one thread (the pipelines set it).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path(__file__).parent / "results" / "finetune_guards"

#: Every guard off: SB3 PPO with the zoo's settings (NP's fine-tuning).
NO_GUARDS: dict[str, Any] = {
    "guard.target_kl": None,
    "guard.lr_warmup": 0,
    "guard.actor_lr_scale": 1.0,
    "guard.actor_frozen_updates": 0,
    "guard.normalize_advantage": True,
    "guard.log_std_trainable": True,
}

#: Named parameter sets. Guard presets start from NO_GUARDS, so that each one shows its own effect.
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "none": NO_GUARDS,
    # before issue 12: whole-episode rollouts, sparse evaluation, no validation, the literal PIRL rule
    "legacy": {
        **NO_GUARDS,
        "rollout_mode": "episodes",
        "eval.dense_until": 0,
        "critic.validation_fraction": 0.0,
        "pirl_window": 1,
        "pirl_patience": 1,
    },
    "episodes": {"rollout_mode": "episodes"},
    "sparse": {"eval.dense_until": 0},
    "novalid": {"critic.validation_fraction": 0.0},
    "kl003": {**NO_GUARDS, "guard.target_kl": 0.003},
    "kl01": {**NO_GUARDS, "guard.target_kl": 0.01},
    "kl03": {**NO_GUARDS, "guard.target_kl": 0.03},
    "warm10": {**NO_GUARDS, "guard.lr_warmup": 10},
    "lr03": {**NO_GUARDS, "guard.actor_lr_scale": 0.3},
    "lr01": {**NO_GUARDS, "guard.actor_lr_scale": 0.1},
    "freeze5": {**NO_GUARDS, "guard.actor_frozen_updates": 5},
    "noadv": {**NO_GUARDS, "guard.normalize_advantage": False},
    "fixstd": {**NO_GUARDS, "guard.log_std_trainable": False},
}

#: Method variants: (pipeline method, extra parameters).
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "np": ("np", {}),
    "ap": ("ap", {}),
    "pirl": ("pirl", {}),
    "acp": ("acp", {}),
    "acp-random-critic": ("acp", {"n_rol": 0}),  # the same residual actor, the critic untrained
}


def parse_preset(text: str) -> tuple[str, dict[str, Any]]:
    """A preset name, ``a+b`` (the union of two presets' changes), or ``name=k:v;k:v`` for an
    ad-hoc one (guards not named are off)."""
    from acpstudy.params import convert, lookup

    if "=" in text:
        name, body = text.split("=", 1)
        params: dict[str, Any] = {}
        for item in filter(None, body.split(";")):
            key, value = item.split(":", 1)
            params[key] = convert(lookup(key), value)
        guards = any(k.startswith("guard.") for k in params)
        return name, ({**NO_GUARDS, **params} if guards else params)
    merged: dict[str, Any] = {}
    from_none = False
    for part in text.split("+"):
        if part not in PRESETS:
            raise SystemExit(f"unknown preset {part!r}; known: {', '.join(PRESETS)}")
        preset = PRESETS[part]
        from_none = from_none or set(NO_GUARDS) <= set(preset)
        merged.update({k: v for k, v in preset.items() if not (k in NO_GUARDS and NO_GUARDS[k] == v)})
    return text, ({**NO_GUARDS, **merged} if from_none else merged)


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["kind"], r["task"], r["variant"], r["preset"], r["seed"], r.get("steps"), r.get("budget"))


def _load(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def run(kind: str, args: argparse.Namespace) -> None:
    from acpstudy.experts import get_expert
    from acpstudy.params import make_config
    from acpstudy.pipelines import default_cache_dir, run_pipeline
    from acpstudy.provenance import git_revision
    from acpstudy.tasks import get_task

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"
    done = {_key(r) for r in _load(log)}
    extra = dict(args.params)
    cache = args.cache_dir or default_cache_dir()
    for env_id in args.tasks:
        for variant in args.methods:
            method, switches = VARIANTS[variant]
            for preset_text in args.presets:
                preset, params = parse_preset(preset_text)
                for seed in args.seeds:
                    row = {"kind": kind, "task": env_id, "variant": variant, "preset": preset, "seed": seed,
                           "steps": args.steps if kind == "curves" else None,
                           "budget": args.budget if kind == "reach" else None}
                    if _key(row) in done:
                        continue
                    real = get_task(env_id)
                    # curves: an unreachable target keeps PPO training the whole span; the expert is
                    # the real task's (its training target is c * G_tar: not the unreachable one)
                    task = real.with_overrides(target_return=1e12) if kind == "curves" else real
                    budget = args.steps if kind == "curves" else args.budget
                    # --set first: a preset may override it (e.g. obs_min_std for one preset)
                    named = {**extra, **params, **switches, "budget": budget}
                    config = make_config(task, method, seed=seed, params=named)
                    expert = get_expert(real, config.expert, cache_dir=cache) if method != "np" else None
                    t0 = time.perf_counter()
                    result = run_pipeline(config, cache_dir=cache, expert=expert)
                    row.update(_summarise(result, real.target_return, named))
                    row["wall_seconds"] = round(time.perf_counter() - t0, 1)
                    row["git_revision"] = git_revision()
                    with log.open("a") as fh:
                        fh.write(json.dumps(row, default=_json_default) + "\n")
                    print(
                        f"{kind} {env_id} {variant} {preset} seed {seed}: step-0 {row['pretrained_return']}, "
                        f"n_tot {row['n_tot']} reached {row['reached']}, first at G_tar {row['first_at_target']}, "
                        f"critic EV held-out {row['critic_heldout_ev']} ({row['wall_seconds']} s)",
                        flush=True,
                    )


def _json_default(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(type(value).__name__)


def _summarise(result: Any, g_tar: float, params: dict[str, Any]) -> dict[str, Any]:
    """What the tables need of one run (the whole result is not kept: it holds the config)."""
    steps = [p.steps for p in result.curve]
    means = [round(p.mean, 2) for p in result.curve]
    first = next((s for s, m in zip(steps, means) if m >= g_tar), None)
    early = result.early_updates
    return {
        "params": params,
        "n_exp": result.n_exp,
        "n_rol": result.n_rol,
        "n_fro": result.n_fro,
        "n_fine": result.n_fine,
        "n_tot": result.n_tot,
        "reached": result.reached,
        "g_tar": g_tar,
        "first_at_target": first,  # training steps of the first evaluation at or above the real G_tar
        "pretrained_return": round(result.pretrained_return, 2) if result.pretrained_return is not None else None,
        "curve": {"steps": steps, "mean": means},
        "critic_heldout_ev": result.critic_heldout_ev,
        "critic": None if result.critic is None else {
            "explained_variance": result.critic.explained_variance,
            "validation_loss": result.critic.validation_loss,
            "epochs": result.critic.epochs,
            "best_epoch": result.critic.best_epoch,
            "split": result.critic.validation_split,
            "samples": result.critic.samples,
            "validation_samples": result.critic.validation_samples,
        },
        "critic_targets": result.critic_targets,
        "first_update": None if not early else {
            "explained_variance": early[0].explained_variance,
            "value_loss": early[0].value_loss,
            "approx_kl": early[0].approx_kl,
            "epochs": early[0].epochs,
        },
        "eval_steps": result.eval_steps,
        "t_ext": result.t_ext,
    }


# -- report ------------------------------------------------------------------------------------


def _fmt(x: float | None, digits: int = 0) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:,.{digits}f}"


def _mean(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.fmean(xs) if xs else None


@functools.cache
def _trivial(task: str) -> float | None:
    """R_0 of the task (the better of random and zero actions, benchmarks/results/trivial_returns.json)."""
    path = Path(__file__).parent / "results" / "trivial_returns.json"
    for row in json.loads(path.read_text())["rows"] if path.exists() else []:
        if row["task"] == task:
            return max(row["random_actions"], row["zero_actions"])
    return None


def _held_fraction(r: dict[str, Any]) -> float | None:
    """The lowest evaluation of the span as a fraction of the step-0 return, both measured from R_0
    ((min - R_0) / (step-0 - R_0)): a plain ratio means nothing for negative returns (Reacher)."""
    base = _trivial(r["task"])
    start, low = r["curve"]["mean"][0], min(r["curve"]["mean"])
    if base is None or start <= base:
        return None
    return (low - base) / (start - base)


def _mean_curve_fraction(rs: list[dict[str, Any]]) -> float | None:
    """:func:`_held_fraction` of the seeds' mean curve (each carried to a common grid)."""
    import numpy as np

    grid = sorted({s for r in rs for s in r["curve"]["steps"]})
    mean = np.mean([np.interp(grid, r["curve"]["steps"], r["curve"]["mean"]) for r in rs], axis=0)
    return _held_fraction({"task": rs[0]["task"], "curve": {"mean": list(mean)}})


def report(args: argparse.Namespace) -> None:
    rows = _load(args.out / "runs.jsonl")
    lines = ["# Fine-tuning guards: measurement summary", "",
             "Generated by `benchmarks/finetune_guards.py report` from `runs.jsonl`.", ""]
    reach = [r for r in rows if r["kind"] == "reach"]
    if reach:
        lines += ["## Runs to G_tar", "",
                  "n_tot per seed in thousands (`*`: missed G_tar within the budget, counted as "
                  "n_exp + n_rol + budget in the mean); step-0 return per seed.", "",
                  "| task | method | preset | budget | n_tot per seed | mean n_tot | reached | step-0 return |",
                  "|---|---|---|---:|---|---:|---:|---|"]
        groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for r in reach:
            groups.setdefault((r["task"], r["variant"], r["preset"], r["budget"]), []).append(r)
        for (task, variant, preset, budget), rs in sorted(groups.items()):
            rs.sort(key=lambda r: r["seed"])
            per = ", ".join(f"{r['n_tot'] / 1000:.1f}{'' if r['reached'] else '*'}" for r in rs)
            pen = [r["n_tot"] if r["reached"] else r["n_exp"] + r["n_rol"] + budget for r in rs]
            starts = ", ".join(_fmt(r["pretrained_return"]) for r in rs)
            lines.append(
                f"| {task.split('-v')[0]} | {variant} | {preset} | {budget:,} | {per} | "
                f"{statistics.fmean(pen) / 1000:.2f}k | {sum(r['reached'] for r in rs)}/{len(rs)} | {starts} |"
            )
        lines.append("")
    curves = [r for r in rows if r["kind"] == "curves"]
    if curves:
        lines += ["## The first fine-tuning steps", "",
                  "Per seed: the lowest evaluation over the span as a fraction of the step-0 return, "
                  "both measured from R_0 (the better of random and zero actions: "
                  "(min - R_0) / (step-0 - R_0); `held` = never below 90%), the same for the mean curve over "
                  "the seeds, the first step at or above the real G_tar, the critic's "
                  "explained variance on held-out rollout episodes (pretraining) and on PPO's first "
                  "rollout (SB3's `train/explained_variance` of update 1).", "",
                  "| task | method | preset | steps | step-0 return | min / step-0 per seed | held ≥ 90% | "
                  "mean curve: min / step-0 | first at G_tar | final return | EV held-out | EV first rollout |",
                  "|---|---|---|---:|---|---|---:|---:|---|---|---:|---:|"]
        groups = {}
        for r in curves:
            groups.setdefault((r["task"], r["variant"], r["preset"], r["steps"]), []).append(r)
        for (task, variant, preset, steps), rs in sorted(groups.items()):
            rs.sort(key=lambda r: r["seed"])
            ratios = [_held_fraction(r) for r in rs]
            held = sum(1 for x in ratios if x is not None and x >= 0.9)
            mean_ratio = _mean_curve_fraction(rs)
            lines.append(
                f"| {task.split('-v')[0]} | {variant} | {preset} | {steps:,} | "
                f"{', '.join(_fmt(r['curve']['mean'][0]) for r in rs)} | "
                f"{', '.join(_fmt(x, 2) for x in ratios)} | {held}/{len(rs)} | {_fmt(mean_ratio, 2)} | "
                f"{', '.join(_fmt(r['first_at_target']) for r in rs)} | "
                f"{', '.join(_fmt(r['curve']['mean'][-1]) for r in rs)} | "
                f"{_fmt(_mean([r['critic_heldout_ev'] for r in rs]), 2)} | "
                f"{_fmt(_mean([(r['first_update'] or {}).get('explained_variance') for r in rs]), 2)} |"
            )
        lines.append("")
        _figures(curves, args.out / "figures")
        lines += ["Figures: `figures/curves-<task>.png` (mean over seeds, band: min-max).", ""]
    (args.out / "summary.md").write_text("\n".join(lines))
    print(f"wrote {args.out / 'summary.md'}")


def _figures(curves: list[dict[str, Any]], directory: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    directory.mkdir(parents=True, exist_ok=True)
    for task in sorted({r["task"] for r in curves}):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for r in curves:
            if r["task"] == task:
                groups.setdefault((r["variant"], r["preset"]), []).append(r)
        g_tar = None
        for (variant, preset), rs in sorted(groups.items()):
            g_tar = rs[0]["g_tar"]
            grid = sorted({s for r in rs for s in r["curve"]["steps"]})
            # each seed's return carried forward to the common grid (evaluation points differ a little)
            ys = np.array([np.interp(grid, r["curve"]["steps"], r["curve"]["mean"]) for r in rs])
            style = "-" if preset != "none" else "--"
            (line,) = ax.plot(grid, ys.mean(axis=0), style, label=f"{variant} / {preset} ({len(rs)} seeds)")
            ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=line.get_color(), alpha=0.12)
        if g_tar is not None:
            ax.axhline(g_tar, color="k", lw=0.8, ls=":", label=f"G_tar = {g_tar:,.0f}")
        ax.set_xlabel("fine-tuning steps")
        ax.set_ylabel("mean return (30 episodes)")
        ax.set_title(f"{task}: the first fine-tuning steps")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(directory / f"curves-{task.split('-v')[0].lower()}.png", dpi=120)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("kind", choices=["reach", "curves", "report"])
    p.add_argument("--tasks", default="InvertedPendulum-v5,InvertedDoublePendulum-v5")
    p.add_argument("--methods", default="acp", help=f"variants: {', '.join(VARIANTS)}")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--presets", default="none,default", help=f"presets: {', '.join(PRESETS)} (+ joins)")
    p.add_argument("--budget", type=int, default=50_000, help="reach: fine-tuning budget")
    p.add_argument("--steps", type=int, default=20_000, help="curves: fine-tuning steps")
    p.add_argument("--set", dest="params", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--cache-dir", default=None)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args(argv)
    args.tasks = [t for t in args.tasks.split(",") if t]
    args.methods = [m for m in args.methods.split(",") if m]
    args.seeds = [int(s) for s in args.seeds.split(",") if s]
    args.presets = [s for s in args.presets.split(",") if s]
    from acpstudy.params import parse_assignment

    args.params = dict(parse_assignment(t) for t in args.params)
    if args.kind == "report":
        report(args)
    else:
        unknown = [m for m in args.methods if m not in VARIANTS]
        if unknown:
            raise SystemExit(f"unknown method variant(s) {unknown}; known: {', '.join(VARIANTS)}")
        run(args.kind, args)
        report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
