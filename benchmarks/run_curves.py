"""Learning curves of single runs side by side: the diagnosis figures of benchmarks/results/*_diagnosis/.

Each ``LABEL=FILE`` is the JSON that ``acpstudy run --json`` prints (its ``curve``: evaluation
steps, mean and std over the evaluation's episodes), or a seed of a study trial: ``LABEL=STORAGE
#STUDY#TRIAL#SEED`` (its curve from the trial's ``curves`` attribute). The target is drawn as a line.

    .venv/bin/python benchmarks/run_curves.py --target 2410.4 --title Hopper-v5 \\
        --out benchmarks/results/hopper_diagnosis/curves.png \\
        'guard 0.03x (Table I, seed 0)=sqlite:///benchmarks/results/reproduction/studies.db#Hopper-v5-acp#1#0' \\
        'no guard=benchmarks/results/hopper_diagnosis/acp-noguard.json'
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load_curve(source: str) -> tuple[list[float], list[float]]:
    """(steps, mean returns) of one run or one seed of a study trial."""
    if "#" in source:
        import optuna

        storage, study, trial, seed = source.split("#")
        optuna.logging.set_verbosity(optuna.logging.ERROR)
        attrs = optuna.load_study(study_name=study, storage=storage).trials[int(trial)].user_attrs
        curve = next((c for c in attrs.get("curves", []) if c["seed"] == int(seed)), None)
        if curve is None:
            raise SystemExit(f"run_curves: {study} trial {trial} has no curve of seed {seed}")
    else:
        curve = json.loads(Path(source).read_text())["curve"]
    return curve["steps"], curve["mean"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="LABEL=SOURCE")
    p.add_argument("--target", type=float, required=True, help="G_tar, drawn as a line")
    p.add_argument("--title", default="")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for run in args.runs:
        label, sep, source = run.partition("=")
        if not sep:
            sys.exit(f"run_curves: {run!r} is not LABEL=SOURCE")
        steps, mean = load_curve(source)
        ax.plot([s / 1e3 for s in steps], mean, label=label, linewidth=1.2)
    ax.axhline(args.target, color="k", linestyle="--", linewidth=1, label=f"G_tar {args.target:g}")
    ax.set_xlabel("fine-tuning steps (thousands)")
    ax.set_ylabel("return (30-episode mean)")
    ax.set_title(args.title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
