"""Plain-text output for the terminal: tables, and a line per evaluation of a run without progress
bars (kept out of the CLI, which only parses and dispatches)."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from .methods import PIRL

if TYPE_CHECKING:  # annotations only: `study status` formats without importing torch
    from .pipelines import PipelineResult

__all__ = ["EvaluationLines", "format_result", "format_status", "format_table", "progress_bar"]


def format_table(header: Sequence[str], rows: Sequence[Sequence[object]], *, align: str | None = None) -> str:
    """A fixed-width table; ``align`` is one of 'l'/'r' per column (default: first left, rest right)."""
    cells = [[str(c) for c in header]] + [[_cell(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    align = align or "l" + "r" * (len(header) - 1)
    lines = []
    for k, row in enumerate(cells):
        parts = [c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(row, widths, align)]
        lines.append("  ".join(parts).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def progress_bar(enabled: bool, total: int, *, desc: str) -> Any:
    """A tqdm bar of ``total`` steps, or None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", dynamic_ncols=True, leave=False)


def _cell(value: object) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:,.1f}"
    return "" if value is None else str(value)


def format_result(r: PipelineResult) -> str:
    """The step breakdown of one run, the way the paper's Table I counts it."""
    walls = r.wall_seconds
    rows: list[list[object]] = [
        ["n_exp", r.n_exp, walls.get("demonstrations"), _expert_note(r)],
        ["n_rol", r.n_rol, walls.get("rollouts"), f"rollouts, episodes up to T_ext = {r.t_ext:,}" if r.t_ext else ""],
        ["n_fro", r.n_fro, None, "PIRL: actor frozen" if r.method == PIRL else ""],
        ["n_fine", r.n_fine, walls.get("finetune"), "PPO fine-tuning"],
        ["n_tot", r.n_tot, None, "n_exp + n_rol + n_fro + n_fine"],
        ["evaluation", r.eval_steps, walls.get("evaluation"), f"not counted; {len(r.curve)} evaluations"],
    ]
    table = format_table(["steps", "count", "wall s", "note"], rows, align="lrrl")
    status = "reached" if r.reached else "did NOT reach"
    head = (
        f"{r.method.upper()} on {r.env_id}, seed {r.seed}: {status} G_tar = {r.target:g} "
        f"({r.config['task']['target_source']})"
    )
    returns = f"return: final {r.final_return:.1f}"
    if r.pretrained_return is not None:
        returns = f"return: pretrained {r.pretrained_return:.1f} -> final {r.final_return:.1f}"
    if r.critic_targets is not None:
        ev = r.critic_heldout_ev
        returns += (
            f"\ncritic: {r.critic_targets['kept']:,} of {r.n_rol:,} rollout steps as targets "
            f"({r.critic_targets['episodes']:,} episode(s)), explained "
            f"variance on held-out episodes {'-' if ev is None else f'{ev:.2f}'}"
        )
    for kind, report in (r.auto or {}).items():
        if report["stopped"] == "reached":
            returns += f"\n{kind} = auto: no rollout (the BC policy reached G_tar at its step-0 evaluation)"
            continue
        judged = [x for x in report["rounds"] if x["improvement"] is not None]
        last = f", last improvement {judged[-1]['improvement']:.0%}" if judged else ""
        returns += (f"\n{kind} = auto: {report['chosen']:,} steps ({report['stopped']} after "
                    f"{len(report['rounds']) + 1} rounds{last}; tolerance {report['config']['tolerance']:.0%})")
    return f"{head}\n{table}\n{returns}"


def _expert_note(r: PipelineResult) -> str:
    if r.expert is None:
        return ""
    if r.expert.get("achieved_return") is not None:
        return f"expert {r.expert['algo']}, return {r.expert['achieved_return']:.1f}"
    return str(r.expert.get("source", ""))


def format_status(status: Any) -> str:
    """``acpstudy study status``: trials by state, the best trial and its step breakdown."""
    counts = ", ".join(f"{n.lower()} {c}" for n, c in status.counts.items() if c)
    shortfall = status.miss_value == "shortfall"  # a missed seed's value is then not its n_tot
    lines = [
        f"study {status.name}: {status.method.upper()} on {status.task} ({status.storage})",
        f"trials: {counts or 'none'}",
        f"sampler {status.sampler}, pruner {status.pruner}, seeds {status.seeds}, budget {status.budget:,}"
        + (", misses ranked by their shortfall" if shortfall else ""),
    ]
    if status.mean_trial_seconds is not None:
        lines.append(f"time per complete trial: {status.mean_trial_seconds:.1f} s (its seeds' own time)")
    for r in status.running:
        lines.append(f"running: trial {r['number']} for {r['seconds']:.0f} s" + _in_flight(r.get("in_flight"), status))
    for c in status.carried:
        left = ", ".join(str(s) for s in status.seeds if s not in c["seeds"]) or "none"
        lines.append(f"{c['state'].lower()}: trial {c['number']} carries seed(s) {', '.join(map(str, c['seeds']))} "
                     f"of a stopped run ({c['reached']} reached); to run: seed(s) {left}")
    told = {c["number"] for c in status.carried}
    if waiting := [n for n in status.waiting if n not in told]:
        lines.append(f"waiting: trial(s) {', '.join(map(str, waiting))} (the study's next worker runs them; "
                     "`acpstudy study drop` ends one nobody should run)")
    if status.best is None:
        lines.append("best: none complete yet")
        return "\n".join(lines)
    b = status.best
    lines.append(
        f"best: trial {b['number']}, {'value' if shortfall else 'mean n_tot'} {b['value']:,.0f} "
        f"({'all seeds reached' if b['reached'] else 'not all seeds reached'})"
    )
    rows = [
        [
            s["seed"],
            s["n_exp"],
            s["n_rol"],
            s["n_fro"],
            s["n_fine"],
            s["n_tot"],
            s["reached"],
            f"{s['final_return']:.1f}",
        ]
        for s in b["per_seed"]
    ]
    if rows:
        lines.append(format_table(["seed", "n_exp", "n_rol", "n_fro", "n_fine", "n_tot", "reached", "return"], rows))
    params = ", ".join(f"{k}={_short(v)}" for k, v in sorted(b["params"].items()))
    lines.append(f"params: {params or '(defaults)'}")
    return "\n".join(lines)


def _in_flight(seed: dict[str, Any] | None, status: Any) -> str:
    """``; seed 2 at 912,384 of 1,000,000 steps, return 5,210.4 (1 min ago)``, from the worker's
    ``in_flight`` record (empty for a trial without one: a worker older than the record)."""
    if not seed:
        return ""
    at = seed.get("at")
    ago = f" ({max(0.0, time.time() - at) / 60:.0f} min ago)" if isinstance(at, (int, float)) else ""
    ret = seed.get("return")
    if not isinstance(ret, (int, float)):
        return f"; seed {seed.get('seed')} started, no evaluation yet{ago}"
    steps = int(seed.get("steps", 0))
    return f"; seed {seed.get('seed')} at {steps:,} of {status.budget:,} steps, return {ret:,.1f}{ago}"


def _short(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class EvaluationLines:
    """Progress of a run without a terminal: one stderr line per fine-tuning evaluation, at most
    one every ``every`` seconds (the first and any that reaches G_tar always)."""

    def __init__(self, target: float | None, every: float = 10.0) -> None:
        self.target, self.every, self.last = target, every, -float("inf")

    def __call__(self, steps: int, mean_return: float) -> None:
        now = time.monotonic()
        reached = self.target is not None and mean_return >= self.target
        if now - self.last >= self.every or reached:
            self.last = now
            target = f" (G_tar {self.target:g})" if self.target is not None else ""
            print(f"fine-tune: {steps:,} steps, return {mean_return:.4g}{target}", file=sys.stderr, flush=True)
