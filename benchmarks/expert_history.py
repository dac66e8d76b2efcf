"""An expert training's search history, kept when its algorithm is given up: JSON and a figure.

Reads the ``state.json`` of a training's snapshot (``benchmarks/experts/.snapshots/<task>/``: every
30-episode evaluation and its confirmation on fresh episodes, the steps it resumed from, the wall
time) and writes ``history.json`` (with the recipe's source and a note) and ``history.png`` (the
evaluations and confirmations against the window; dotted lines where the training resumed) into
``--out``. Made for ``benchmarks/results/ant_sac/`` and
``swimmer_td3/``:

    .venv/bin/python benchmarks/expert_history.py benchmarks/experts/.snapshots/Ant-v5/state.json \\
      --task Ant-v5 --algo sac --out benchmarks/results/ant_sac --note "..."
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from acpstudy.experts import ExpertConfig  # noqa: E402
from acpstudy.experts.recipe import recipe  # noqa: E402
from acpstudy.experts.store import _window  # noqa: E402
from acpstudy.tasks import get_task  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("state", type=Path, help="a snapshot's state.json (or a history.json this wrote)")
    p.add_argument("--task", required=True)
    p.add_argument("--algo", required=True, help="the algorithm the snapshot trained")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--note", default="")
    args = p.parse_args()
    state = json.loads(args.state.read_text())
    state.setdefault("wall", state.get("wall_seconds", 0.0))  # also re-reads a history.json it wrote
    task = get_task(args.task)
    r = recipe(task, args.algo)
    window = _window(task, ExpertConfig())
    history = state["history"]
    record = {"task": args.task, "algo": args.algo, "backend": r.backend, "hyperparams": r.source,
              "note": args.note, "steps": state["steps"], "resumed_from": state["resumed_from"],
              "wall_seconds": state["wall"], "window": [round(window.low, 1), round(window.high, 1)],
              "baseline": round(window.baseline, 1), "history": history}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "history.json").write_text(json.dumps(record, indent=1) + "\n")
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot([e["step"] / 1e3 for e in history], [e["return"] for e in history], marker=".",
            label=f"{args.algo.upper()} ({r.backend}), 30-episode evaluations")
    confirmed = [e for e in history if "confirm" in e]
    if confirmed:
        ax.errorbar([e["step"] / 1e3 for e in confirmed], [e["confirm"] for e in confirmed],
                    yerr=[2 * e["confirm_std"] / e.get("confirm_episodes", 100) ** 0.5 for e in confirmed],
                    fmt="o", color="tab:red", markersize=4, capsize=2,
                    label="confirmations on fresh episodes (± 2 standard errors)")
    for step in state["resumed_from"]:
        ax.axvline(step / 1e3, color="grey", linestyle=":", linewidth=1)
    ax.axhspan(window.low, window.high, color="tab:green", alpha=0.25,
               label=f"window [c, c + 0.1] (trivial return {window.baseline:.4g})")
    ax.set_xlabel("training steps (thousands; dotted: resumed)")
    ax.set_ylabel("return")
    ax.set_title(f"{args.task} expert, {args.algo.upper()}: {state['steps']:,} steps, {state['wall'] / 3600:.1f} h")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "history.png", dpi=110)
    print(f"wrote {args.out}/history.json, history.png")


if __name__ == "__main__":
    main()
