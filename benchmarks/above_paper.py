"""Where ACP needs more steps than the paper's, and the measured reason (issue 15, item 4).

Reads the storage (``acpstudy.reports.collect``: per task ACP's cell, its per-seed records and
evaluation curves) and the shipped experts, and sets beside ACP's n_tot and the paper's:

* G_tar's rule, shortened from ``acpstudy tasks`` (the zoo's PPO score after 1e6 steps, an
  off-policy agent's score, Gymnasium's threshold, or measured with PPO);
* the expert's algorithm and normalised return (in brackets its recheck on 400 fresh episodes),
  and on how many tasks ACP reached G_tar with a PPO expert and with an off-policy one;
* how far fine-tuning got, normalised (R - R_trivial) / (G_tar - R_trivial) with the expert
  window's R_trivial (1.0 = G_tar), mean over seeds: BC's step-0 return, the best evaluation of
  each seed's curve, the last evaluation;
* the critic's held-out explained variance (mean over seeds), and where the seeds recorded it (from
  the twenty-sixth session on) the rollout episodes its targets came from (with one episode the
  held-out set is that episode's last part in time, not another episode);
* a kind, by a fixed rule on those numbers (first that applies):
  ``at most the paper's``; ``BC at G_tar`` (step 0 at 0.95 or more on average: n_tot is then
  n_exp + n_rol + the first evaluations, and every rollout step is overhead);
  ``reached, later`` (every seed reached); ``misses near G_tar`` (some seed missed, and the
  seeds' best evaluations average 0.9 or more: G_tar sits where PPO's curve levels off);
  ``misses far below`` (the best evaluations average under 0.9).

The figure puts each task at (BC's step-0 return, best evaluation within the budget), both
normalised: below the line y = 1, ACP's fine-tuning never reached G_tar on the average seed.

    .venv/bin/python benchmarks/above_paper.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/reproduction/above_paper.md \\
        --figure benchmarks/results/reproduction/figures/above-paper
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from acp_vs_ap import expert_text  # this directory: the scripts run as benchmarks/<name>.py

from acpstudy.experts import ExpertConfig
from acpstudy.experts.bank import bank_entries
from acpstudy.reports.collect import MethodResult, collect
from acpstudy.tasks import PAPER_TASKS, get_task, paper_table

NEAR = 0.9  #: best evaluations at this normalised return or more: "misses near G_tar"
AT_TARGET = 0.95  #: BC's step-0 return at this or more: "BC at G_tar"


def target_rule(source: str) -> str:
    """G_tar's source in a few words."""
    s = source.lower()
    if s.startswith("rl_zoo3 benchmark: ppo"):
        return "zoo PPO, 1e6 steps"
    if s.startswith("rl_zoo3 benchmark:"):
        return f"zoo {s.split(':', 1)[1].split()[0].upper()} (off-policy)"
    if s.startswith("gymnasium"):
        return "Gymnasium threshold"
    if s.startswith("measured"):
        return "measured (PPO)"
    return source[:30]


@dataclass(frozen=True)
class Row:
    task: str
    n_tot: float  #: penalised mean (a missed seed at its budget)
    reached: int
    seeds: int
    paper: float | None
    rule: str
    expert: str
    start: float | None  #: normalised, mean over seeds
    best: float | None
    final: float | None
    ev: float | None
    untrained: str | None = None  #: why the critic had no targets (a blank EV), from the records
    algo: str = ""  #: the expert's algorithm ("" where the bank has no expert of the task)
    episodes: tuple[int, ...] = ()  #: the critic targets' rollout episodes, per seed that recorded them

    @property
    def kind(self) -> str:
        if self.paper is not None and self.reached == self.seeds and self.n_tot <= self.paper:
            return "at most the paper's"
        if self.start is not None and self.start >= AT_TARGET:
            return "BC at G_tar"
        if self.reached == self.seeds:
            return "reached, later"
        if self.best is not None and self.best >= NEAR:
            return "misses near G_tar"
        return "misses far below"


def _mean(xs: list[float | None]) -> float | None:
    kept = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(kept)) if kept else None


def row_of(result: MethodResult, trivial: float | None, expert: str, algo: str = "") -> Row:
    task = get_task(result.task)
    target = result.target if result.target is not None else task.target_return

    def norm(v: float | None) -> float | None:
        if v is None or trivial is None or not math.isfinite(v) or target == trivial:
            return None
        return (v - trivial) / (target - trivial)

    bests = [norm(max(c.mean)) for c in result.curves]
    pen = result.penalised_mean()
    return Row(
        task=task.name, n_tot=pen if pen is not None else result.mean("n_tot"), reached=result.n_reached,
        seeds=result.seeds,
        paper=paper_table().get(task.name, {}).get("acp_tot"), rule=target_rule(task.target_source),
        expert=expert,
        start=_mean([norm(s.pretrained_return) for s in result.per_seed]),
        best=_mean(bests),
        final=_mean([norm(s.final_return) for s in result.per_seed]),
        ev=_mean([s.critic_heldout_ev for s in result.per_seed]),
        untrained=untrained_critic(result),
        algo=algo,
        episodes=tuple(s.critic_episodes for s in result.per_seed if s.critic_episodes is not None),
    )


def untrained_critic(result: MethodResult) -> str | None:
    """Why no seed of an ACP cell has a held-out EV, or None if one has.

    A state is the critic's target only if T_ext - T recorded steps follow it or its episode
    terminated (``acpstudy.pretraining.critic_targets``); with no target the critic is not
    pretrained at all. (Held out: whole episodes, or the tail of a single one, so any target set
    of two or more states has an EV.) Seeds record their target count since the twenty-first
    session; for older ones the rollout length against T_ext - T says it.
    """
    seeds = result.per_seed
    if not seeds or any(s.critic_heldout_ev is not None for s in seeds):
        return None
    counts = [s.critic_targets for s in seeds if s.critic_targets is not None]
    tail = next((s.t_ext for s in seeds if s.t_ext), None)
    tail = None if tail is None else tail - get_task(result.task).time_limit
    n_rol = max(s.n_rol for s in seeds)
    if counts and max(counts) == 0:
        why = "0 targets recorded"
    elif tail is not None and n_rol < tail:
        why = (f"n_rol = {n_rol:,.0f} steps, shorter than the T_ext - T = {tail:,} steps a state's "
               "return needs after it, and no rollout episode terminated")
    else:
        return "no EV recorded"
    return f"{why}: the critic stayed untrained (ACP's critic pretraining did nothing on this task)"


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "" if v is None else format(v, fmt)


def _episodes(r: Row) -> str:
    """`` (1 ep.)``, `` (1-4 ep.)`` over the seeds that recorded it, else nothing."""
    if not r.episodes:
        return ""
    low, high = min(r.episodes), max(r.episodes)
    return f" ({low} ep.)" if low == high else f" ({low}-{high} ep.)"


def table(rows: list[Row], missing: list[str]) -> str:
    lines = ["| task | ACP n_tot | paper | G_tar rule | expert (recheck) | BC step 0 | best | final "
             "| critic EV | kind |",
             "|---|---:|---:|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        n = f"{r.n_tot / 1000:.1f}" + ("" if r.reached == r.seeds else f" ({r.reached}/{r.seeds})")
        lines.append(f"| {r.task} | {n} | {_f(None if r.paper is None else r.paper / 1000, '.1f')} | {r.rule} "
                     f"| {r.expert} | {_f(r.start)} | {_f(r.best)} | {_f(r.final)} | {_f(r.ev)}{_episodes(r)} "
                     f"| {r.kind} |")
    lines += [f"| {name} | n/a | | | | | | | | no ACP trial |" for name in missing]
    kinds: dict[str, list[str]] = {}
    for r in rows:
        kinds.setdefault(r.kind, []).append(r.task)
    summary = [f"* **{k}** ({len(v)}): {', '.join(v)}" for k, v in kinds.items()]
    summary += ["", by_algorithm(rows)] if any(r.algo for r in rows) else []
    notes = [f"Critic EV blank ({r.task}): {r.untrained}." for r in rows if r.untrained]
    summary += [""] + notes if notes else []
    return "\n".join([__doc__.split("\n\n")[0], "", *lines, "", *summary]) + "\n"


def by_algorithm(rows: list[Row]) -> str:
    """On how many tasks ACP reached G_tar on every seed, by the family of the task's expert: PPO
    (the fine-tuner's own Gaussian policy) or off-policy (TD3, SAC, TQC)."""
    parts = []
    for family, members in (("PPO", lambda a: a == "ppo"), ("off-policy", lambda a: a not in ("", "ppo"))):
        of = [r for r in rows if members(r.algo)]
        if of:
            reached = [r.task for r in of if r.reached == r.seeds]
            parts.append(f"with {family} experts ACP reached on every seed on {len(reached)} of {len(of)} "
                         f"tasks ({', '.join(reached) or 'none'})")
    return "By the expert's algorithm: " + "; ".join(parts) + "."


#: Where a point's name may go, in points from the point (tried in this order, nearest first) and
#: its alignment; the far ones are drawn with a leader to their point.
_NEAR_SPOTS = ((5, 3, "left"), (-5, 3, "right"), (5, -9, "left"), (-5, -9, "right"), (0, 7, "center"),
               (0, -13, "center"))
LABEL_SPOTS = tuple((dx * k, dy * k, ha) for k in (1, 2.5, 4, 6) for dx, dy, ha in _NEAR_SPOTS)
LEADER = {"arrowstyle": "-", "lw": 0.4, "color": "0.55", "shrinkA": 0, "shrinkB": 3}  #: name to its point


def _place_labels(fig: Any, ax: Any, labels: list[tuple[str, float, float]]) -> None:
    """Each name at the first of LABEL_SPOTS where it stays inside the axes and overlaps no name
    placed before and no point (else at the first spot): neighbouring tasks' names no longer print
    over each other."""
    from matplotlib.text import Text

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    dots = [(px - 4, py - 4, px + 4, py + 4) for px, py in (ax.transData.transform((x, y)) for _, x, y in labels)]
    boxes: list[tuple[float, float, float, float]] = []

    def place(name: str, x: float, y: float, spot: tuple[float, float, str]) -> tuple[Any, Any]:
        dx, dy, ha = spot
        ann = ax.annotate(name, (x, y), textcoords="offset points", xytext=(dx, dy), ha=ha, fontsize=6,
                          arrowprops=LEADER)
        ann.update_positions(renderer)  # where the offset puts it (else it is measured at its point)
        return ann, Text.get_window_extent(ann, renderer)  # the name alone, not its leader

    def free(b: Any) -> bool:
        inside = frame.x0 <= b.x0 and b.x1 <= frame.x1 and frame.y0 <= b.y0 and b.y1 <= frame.y1
        return inside and not any(b.x0 < x1 and x0 < b.x1 and b.y0 < y1 and y0 < b.y1
                                  for x0, y0, x1, y1 in boxes + dots)

    for name, x, y in labels:
        for spot in LABEL_SPOTS:
            ann, box = place(name, x, y, spot)
            if free(box):
                break
            ann.remove()
        else:  # nowhere free: the nearest spot
            ann, box = place(name, x, y, LABEL_SPOTS[0])
        boxes.append((box.x0, box.y0, box.x1, box.y1))


def figure(rows: list[Row], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"at most the paper's": "tab:green", "BC at G_tar": "tab:olive", "reached, later": "tab:blue",
               "misses near G_tar": "tab:orange", "misses far below": "tab:red"}
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=150)
    low = -0.3  # Ant's BC starts at -2.1 (below standing still): drawn at the edge, its value named
    labels = []
    for kind, colour in colours.items():
        pts = [r for r in rows if r.kind == kind and r.start is not None and r.best is not None]
        for r in pts:
            assert r.start is not None and r.best is not None
            x, clipped = max(r.start, low), r.start < low
            ax.scatter([x], [r.best], color=colour, s=36, marker="<" if clipped else "o",
                       label=kind if r is pts[0] else None)
            labels.append((f"{r.task} ({r.start:.2f})" if clipped else r.task, x, r.best))
    ax.set_xlim(low - 0.05, 1.2)
    ax.set_ylim(min([-0.15, *(y for _, _, y in labels)]) - 0.05, 1.25)
    ax.axhline(1.0, color="0.4", lw=0.8, ls="--")
    ax.plot([0, 1.1], [0, 1.1], color="0.8", lw=0.8)
    ax.set(xlabel="BC's step-0 return, normalised (1 = G_tar)",
           ylabel="best evaluation within the budget, normalised",
           title=f"ACP: from where BC starts to how far PPO gets ({len(rows)} tasks)")
    ax.legend(fontsize=7, loc="lower right")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    _place_labels(fig, ax, labels)  # after the layout: the overlaps are measured where the names end up
    fig.savefig(out.with_suffix(".png"))
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True, help="the Table I storage (sqlite:///... or postgresql://...)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--figure", type=Path, help="also draw BC's start against the best evaluation (PNG)")
    args = p.parse_args()
    results = collect(args.storage, PAPER_TASKS).results
    experts = {e.task: e.info for e in bank_entries(config=ExpertConfig())}
    rows, missing = [], []
    for env_id in PAPER_TASKS:
        result = results.get((env_id, "acp"))
        if result is None or not result.per_seed:
            missing.append(get_task(env_id).name)
            continue
        info = experts.get(env_id)
        trivial = None if info is None or not info.window else info.window.get("baseline")
        rows.append(row_of(result, trivial, expert_text(info), "" if info is None else info.algo))
    text = table(rows, missing)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    if args.figure is not None:
        figure(rows, args.figure)


if __name__ == "__main__":
    main()
