"""The paper's own Table I beside ours: its columns, its averages, and per-seed means of ours."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..methods import ACP, AP, METHODS, NP, PIRL, TABLE_METHODS
from ..tasks import paper_table
from .cells import _k, _name
from .collect import MethodResult

if TYPE_CHECKING:
    from .table import Table, TableRow

__all__ = ["PAPER_KEYS", "at_most_paper", "paper_average", "paper_markdown", "seed_mean"]

#: the paper's n_tot column of each method (paper_table1.csv)
PAPER_KEYS = {NP: "np_ppo", AP: "ap_tot", PIRL: "pirl_tot", ACP: "acp_tot"}


def seed_mean(r: MethodResult | None, key: str) -> float | None:
    """Mean over the seeds that recorded ``key`` (a record may predate it: None)."""
    values = [float(v) for s in (r.per_seed if r is not None else ()) if (v := getattr(s, key)) is not None]
    return float(np.mean(values)) if values else None


def paper_average(against: str) -> float:
    """The paper's average reduction of ACP against ``against`` over its 15 tasks, by its rule
    (against NP only where NP converged): 86.1%, 30.9% and 20.5%."""
    rows = paper_table().values()
    values = [r[f"reduction_vs_{against}"] for r in rows if against != NP or r["np_ppo"] is not None]
    return float(np.mean([v for v in values if v is not None]))


def _ours(row: TableRow, method: str) -> str:
    """The strict mean where every seed reached, else ``≥`` the penalised mean (reached/seeds)."""
    r = row.results.get(method)
    if r is None:
        return "n/a"
    if r.reached:
        return _k(r.mean("n_tot"))
    pen = row.penalised_n_tot(method)
    return ("≥" + _k(pen) if pen is not None else "−") + f" ({r.n_reached}/{r.seeds})"


def paper_markdown(table: Table) -> list[str]:
    """The Markdown table "Next to the paper's Table I": ours, strict or penalised, and the paper's."""
    lines = ["Next to the paper's Table I (steps in thousands; ours: the strict mean where every seed reached, "
             "else ≥ the penalised mean with reached/seeds; paper: − = NP did not reach G_tar within 1e6):", "",
             "| Environment | " + " | ".join(f"{METHODS[m].label} ours | {METHODS[m].label} paper"
                                          for m in TABLE_METHODS) + " | ACP ≤ paper |",
             "|---|" + "---:|" * (2 * len(TABLE_METHODS) + 1)]
    for row in table.rows:
        cells = []
        for m in TABLE_METHODS:
            theirs = None if row.paper is None else row.paper.get(PAPER_KEYS[m])
            cells += [_ours(row, m), "−" if theirs is None else _k(theirs)]
        cells.append(at_most_paper(row))
        lines.append(f"| {_name(row.task)} | " + " | ".join(cells) + " |")
    return lines


def at_most_paper(row: TableRow) -> str:
    """yes / no: ACP's strict n_tot against the paper's; n/a without either."""
    ours, theirs = row.n_tot(ACP), None if row.paper is None else row.paper.get(PAPER_KEYS[ACP])
    if theirs is None or row.results.get(ACP) is None:
        return "n/a"
    return "yes" if ours is not None and ours <= theirs else "no"
