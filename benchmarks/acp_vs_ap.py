"""The paper's open question from our data: on which tasks does ACP not improve over AP, and what
do they have in common? (issue 15, item 5)

Reads an exported Table I (``acpstudy export --paper-tasks``, ``table1.csv``) and sets beside
each task's reduction of ACP against AP what might explain it:

* the episode: T (Gymnasium's time limit) and whether it ends early (the task can terminate:
  measured, the share of 30 episodes of the task's shipped expert that terminated before T);
* T_ext - T, the extra steps of ACP's extended step limit (mean over ACP's seeds);
* how close BC starts: the step-0 return of AP and of ACP, normalised (R - R_trivial) /
  (G_tar - R_trivial) with the expert window's R_trivial (1.0 = at G_tar);
* the critic's fit: its explained variance on held-out rollout episodes (mean over seeds);
  "untrained" where n_rol <= T_ext - T, so that no rollout return was within tau of its value;
  and the rollout episodes its targets came from (mean over the cell's seeds that recorded it;
  where they predate the record, per seed from the replay of the task's ACP default pass,
  ``benchmarks/critic_replay.py``, with ``--replay``, marked "†");
* the expert's algorithm and normalised return (``acpstudy experts``; in brackets its recheck on 400 fresh
  episodes, ``acpstudy experts recheck``).

A reduction is the strict one where both methods reached G_tar on every seed, else the penalised
one (every seed counted, a miss at its budget), marked "pen.".

    .venv/bin/python benchmarks/acp_vs_ap.py --table benchmarks/results/reproduction/table1.csv \\
        --out benchmarks/results/reproduction/acp_vs_ap.md --figure benchmarks/results/reproduction/figures/acp-vs-ap \\
        --replay sqlite:///benchmarks/results/critic_replay/studies.db
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from critic_replay import replayed_episodes  # this directory: the scripts run as benchmarks/<name>.py

from acpstudy.errors import StorageError
from acpstudy.evaluation import VectorEvaluator
from acpstudy.experts import ExpertConfig
from acpstudy.experts.bank import bank_entries
from acpstudy.experts.loading import load_expert
from acpstudy.experts.record import ExpertInfo
from acpstudy.experts.store import bank_dir
from acpstudy.tasks import PAPER_TASKS, get_task


def _terminates(env_id: str) -> float | None:
    """Share of 30 deterministic episodes of the shipped expert that ended before T."""
    bank = bank_dir()
    path = None if bank is None else bank / env_id / "policy.npz"
    if path is None or not path.is_file():
        return None
    task = get_task(env_id)
    expert = load_expert(path, task)
    with VectorEvaluator(env_id, n_episodes=30, seed=12_345, flatten=not task.goal_conditioned) as ev:
        lengths = ev.evaluate(expert.act).lengths
    return float(np.mean([n < task.time_limit for n in lengths]))


def _num(row: dict[str, str], key: str) -> float | None:
    v = row.get(key, "")
    return float(v) if v not in ("", None) else None


def expert_text(info: ExpertInfo | None) -> str:
    """The expert's algorithm and normalised return as its training recorded it, and its recheck
    on fresh episodes where one ran (``acpstudy experts recheck``)."""
    if info is None:
        return ""
    rc = info.recheck
    return f"{info.algo} {info.normalised:.2f}" + ("" if not rc else f" ({rc['normalised']:.2f})")


def episodes_text(row: dict[str, str], replayed: tuple[str, tuple[int | None, ...]] | None) -> str:
    """The critic's rollout episodes: the cell's seed mean where its seeds recorded them, else the
    default pass's replay per seed, marked "†"."""
    mean = _num(row, "acp_critic_episodes")
    if mean is not None:
        return f"{mean:.1f}".removesuffix(".0")
    if replayed is None or not any(e is not None for e in replayed[1]):
        return ""
    return " / ".join("-" if e is None else str(e) for e in replayed[1]) + " †"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--table", type=Path, required=True, help="table1.csv of acpstudy export --paper-tasks")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--figure", type=Path, help="also draw ACP's reduction against AP over the BC policy's "
                   "normalised step-0 return, one point per task (PNG and PDF)")
    p.add_argument("--replay", help="the critic replays' storage (benchmarks/critic_replay.py): the episodes of "
                   "cells whose seeds predate the record")
    args = p.parse_args()
    if not args.table.is_file():
        raise SystemExit(f"acp_vs_ap: no such table: {args.table}")
    rows = {r["env"]: r for r in csv.DictReader(args.table.open())}
    experts = {e.task: e for e in bank_entries(config=ExpertConfig())}
    try:
        replayed = {} if args.replay is None else replayed_episodes(args.replay)
    except StorageError as exc:
        raise SystemExit(f"acp_vs_ap: {exc}") from None
    from_replay = False
    points: list[tuple[str, float, float, bool, bool]] = []  # task, AP step 0, reduction, ends early, strict
    lines = ["| task | T | ends early | T_ext − T | AP step 0 | ACP step 0 | critic EV | critic episodes "
             "| expert (recheck) | ACP vs AP |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for env_id in PAPER_TASKS:
        task = get_task(env_id)
        row = rows.get(task.name)
        entry = experts.get(env_id)
        if row is None or _num(row, "acp_n_tot_penalised") is None or _num(row, "ap_n_tot_penalised") is None:
            lines.append(f"| {task.name} | {task.time_limit} | | | | | | | | not run |")
            continue
        info = entry.info if entry is not None else None
        trivial = None if info is None or not info.window else info.window.get("baseline")
        target = _num(row, "target")

        def norm(key: str, row: dict[str, str] = row, trivial: float | None = trivial,
                 target: float | None = target) -> str:
            v = _num(row, key)
            if v is None or trivial is None or target is None or target == trivial:
                return ""
            return f"{(v - trivial) / (target - trivial):.2f}"

        t_ext = _num(row, "acp_t_ext")
        ev = _num(row, "acp_critic_heldout_ev")
        n_rol = _num(row, "acp_n_rol")
        # no rollout state's return within tau: the critic stayed untrained (Swimmer, gamma 0.9999)
        untrained = ev is None and t_ext is not None and n_rol is not None and n_rol <= t_ext - task.time_limit
        strict = _num(row, "reduction_vs_ap")
        both = row.get("acp_reached") == "true" and row.get("ap_reached") == "true"
        red = f"{strict:.1f}%" if both and strict is not None else f"{_num(row, 'penalised_reduction_vs_ap'):.1f}% pen."
        ends = _terminates(env_id)
        start, value = norm("ap_step0_return"), strict if both else _num(row, "penalised_reduction_vs_ap")
        if start and value is not None:
            points.append((task.name, float(start), value, bool(ends and ends > 0.5), both))
        episodes = episodes_text(row, replayed.get(task.name))
        from_replay = from_replay or episodes.endswith("†")
        lines.append(
            f"| {task.name} | {task.time_limit} | {'' if ends is None else f'{ends:.0%}'} | "
            f"{'' if t_ext is None else f'{t_ext - task.time_limit:,.0f}'} | {norm('ap_step0_return')} | "
            f"{norm('acp_step0_return')} | {'untrained' if untrained else '' if ev is None else f'{ev:.2f}'} | "
            f"{episodes} | {expert_text(info)} | {red} |")
    notes = [] if not from_replay else [
        "", "† The cell's seeds predate the record of the episodes: per seed, those of the task's ACP default pass "
        "replayed (`benchmarks/critic_replay.py`, `../critic_replay/`); a cell from a re-evaluation or a search "
        "ran other seeds or settings."]
    text = "\n".join([__doc__.split("\n\n")[0], "", *lines, *notes]) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    if args.figure is not None:
        _figure(points, args.figure)


def _figure(points: list[tuple[str, float, float, bool, bool]], out: Path) -> None:
    """ACP's reduction against AP over where BC starts (1.0 = at G_tar): the open question at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=150)
    for name, start, value, ends, strict in points:
        ax.scatter([start], [value], marker="o" if ends else "s", s=40,
                   facecolors="tab:blue" if strict else "none", edgecolors="tab:blue")
        ax.annotate(name, (start, value), textcoords="offset points", xytext=(5, 4), fontsize=7)
    ax.margins(x=0.2, y=0.15)
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.axhline(30.9, color="tab:red", lw=0.8, ls="--", label="paper's mean over 15 tasks (30.9%)")
    ax.set(xlabel="AP's step-0 return, normalised ((R - R_trivial) / (G_tar - R_trivial); 1 = at G_tar)",
           ylabel="ACP's reduction against AP (%)",
           title=f"When does ACP help over AP? ({len(points)} tasks)")
    ax.set_yscale("symlog", linthresh=100)
    ax.text(0.01, 0.01, "circle: episodes end early (terminations); square: they run to T\n"
            "filled: strict (all seeds reached); open: penalised", transform=ax.transAxes, fontsize=6, va="bottom")
    ax.legend(fontsize=7, loc="upper right")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"))
    fig.savefig(out.with_suffix(".pdf"))
    plt.close(fig)


if __name__ == "__main__":
    main()
