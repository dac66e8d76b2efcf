"""ACP's ablations (the paper's Sec. Evaluation): ACP against ACP with one component switched off."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from ..methods import ABLATIONS, ACP, ACP_NO_EXT, ACP_NO_RES
from . import stats
from .cells import _ci_k, _ci_pct, _k, _name, _pct
from .collect import Collection, MethodResult
from .table import _runs, reduction

__all__ = ["AblationRow", "ablation_csv", "ablation_markdown", "ablation_table"]


@dataclass(frozen=True)
class AblationRow:
    task: str
    acp: MethodResult | None
    no_ext: MethodResult | None
    no_res: MethodResult | None

    def of(self, method: str) -> MethodResult | None:
        """The result of ``method`` (ACP or one of its ablations) in this row."""
        return {ACP: self.acp, ACP_NO_EXT: self.no_ext, ACP_NO_RES: self.no_res}[method]

    def gain(self, other: MethodResult | None) -> float | None:
        """Percent fewer steps of ACP than the ablated variant (the paper: 10.4%, 22.1%)."""
        return reduction(self.acp, other)


def ablation_table(collection: Collection) -> list[AblationRow]:
    rows = []
    for task in collection.tasks:
        acp, ext, res = (collection.results.get((task, m)) for m in (ACP, ACP_NO_EXT, ACP_NO_RES))
        if ext is not None or res is not None:
            rows.append(AblationRow(task, acp, ext, res))
    return rows


def ablation_markdown(rows: list[AblationRow]) -> str:
    if not rows:
        return f"No ablation studies (methods {', '.join(ABLATIONS)}) in this storage.\n"
    lines = ["Ablations: n_tot in thousands (mean, 95% bootstrap CI, seeds); fewer steps of ACP than without "
             "the component (the paper: 10.4% with the extended step limit, 22.1% with the residual actor).", "",
             "| Environment | ACP | no ext. step limit | no residual | fewer steps with ext. | fewer with residual |",
             "|---|---:|---:|---:|---:|---:|"]

    def cell(r: MethodResult | None) -> str:
        if r is None:
            return "n/a"
        if not r.reached:
            return f"− ({r.seeds} seeds)"
        return f"{_k(r.mean('n_tot'))}{_ci_k(stats.mean_interval(r.values('n_tot')))} ({r.seeds})"

    for row in rows:
        lines.append(f"| {_name(row.task)} | {cell(row.acp)} | {cell(row.no_ext)} | {cell(row.no_res)} | "
                     f"{_pct(row.gain(row.no_ext))} | {_pct(row.gain(row.no_res))} |")
    for label, attr in (("extended step limit", "no_ext"), ("residual architecture", "no_res")):
        used = [(row, other) for row in rows if row.gain(other := getattr(row, attr)) is not None]
        gains = [g for row, other in used if (g := row.gain(other)) is not None]
        if gains:
            runs = [_runs(row.acp, other) for row, other in used]
            ci = stats.reductions_interval(runs, lambda v: float(np.mean(v)))
            lines.append(f"\nMean over {len(gains)} task(s), {label}: {np.mean(gains):.1f}% fewer steps{_ci_pct(ci)}.")
    return "\n".join(lines) + "\n"


def ablation_csv(rows: list[AblationRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["env", "acp_n_tot", "acp_seeds", "no_ext_n_tot", "no_ext_seeds", "no_res_n_tot", "no_res_seeds",
                "gain_ext_percent", "gain_res_percent"])
    for row in rows:
        cells: list[str] = [_name(row.task)]
        for r in (row.acp, row.no_ext, row.no_res):
            cells += ["", ""] if r is None else [f"{r.mean('n_tot'):.6g}" if r.reached else "", str(r.seeds)]
        for g in (row.gain(row.no_ext), row.gain(row.no_res)):
            cells.append("" if g is None else f"{g:.6g}")
        w.writerow(cells)
    return buf.getvalue()
