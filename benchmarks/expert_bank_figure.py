"""The expert bank as a figure: each shipped expert's training search against its window.

One panel per task: the quick (30-episode) evaluations over training steps spent, the window
``[c, c + w]`` as a band, jumps past it (and the step back) marked, and the accepted expert's
re-evaluated return (100 or more fresh episodes). Reads ``benchmarks/experts/*/meta.json``.

    .venv/bin/python benchmarks/expert_bank_figure.py --out benchmarks/results/expert_bank.png
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from acpstudy.tasks import PAPER_TASKS  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bank", type=Path, default=Path("benchmarks/experts"))
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    metas = []
    for env_id in PAPER_TASKS:
        f = args.bank / env_id / "meta.json"
        if f.is_file():
            metas.append(json.loads(f.read_text()))
    cols = 3
    rows = max(1, math.ceil(len(metas) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, meta in zip(axes.flat, metas):
        w = meta["window"]
        hist = meta["history"]
        spent = [h["spent"] for h in hist]
        ret = [h["return"] for h in hist]
        ax.axhspan(w["low"], w["high"], color="tab:green", alpha=0.25, label="window")
        ax.axhline(w["target"], color="black", lw=0.8, ls="--", label="G_tar")
        ax.axhline(w["baseline"], color="grey", lw=0.8, ls=":", label="R_0")
        ax.plot(spent, ret, ".-", color="tab:blue", lw=0.8, ms=3, label="30-episode evaluation")
        above = [(s, r) for s, r, h in zip(spent, ret, hist) if h["where"] == "above"]
        if above:
            ax.plot(*zip(*above), "x", color="tab:red", label="jump past: step back")
        ax.plot([spent[-1]], [meta["achieved_return"]], "*", color="tab:green", ms=12,
                label=f"expert: {meta['achieved_return']:.4g} ({meta.get('final_episodes', 100)} episodes)")
        ax.set_title(f"{meta['env_id']} ({meta['algo']}, {meta.get('backend', '')})", fontsize=9)
        ax.set_xlabel("training steps spent", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="lower right")
    for ax in list(axes.flat)[len(metas):]:
        ax.axis("off")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out} ({len(metas)} experts)")


if __name__ == "__main__":
    main()
