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
    """One task: each ablation next to the ACP run it is compared with. That run is ACP with the
    ablation's configuration on the ablation's seeds where the storage holds one (``matched``), so
    that a gain is the component's alone; else the task's ACP cell of Table I."""

    task: str
    no_ext: MethodResult | None
    no_res: MethodResult | None
    acp_ext: MethodResult | None  #: the ACP run ``no_ext`` is compared with
    acp_res: MethodResult | None  #: the ACP run ``no_res`` is compared with
    matched_ext: bool = False
    matched_res: bool = False

    @property
    def acp(self) -> MethodResult | None:
        """The ACP run of the row (of the first ablation present), for the figure's ACP bar."""
        return self.acp_ext if self.no_ext is not None else self.acp_res

    def of(self, method: str) -> MethodResult | None:
        """The result of ``method`` (ACP or one of its ablations) in this row."""
        return {ACP: self.acp, ACP_NO_EXT: self.no_ext, ACP_NO_RES: self.no_res}[method]

    @property
    def gain_ext(self) -> float | None:
        """Percent fewer steps of ACP than without the extended step limit (the paper: 10.4%)."""
        return reduction(self.acp_ext, self.no_ext)

    @property
    def gain_res(self) -> float | None:
        """Percent fewer steps of ACP than without the residual actor (the paper: 22.1%)."""
        return reduction(self.acp_res, self.no_res)


def _seeds(r: MethodResult) -> tuple[int, ...]:
    """The run's seeds, sorted; () if a record predates stored seeds."""
    seeds = [s.seed for s in r.per_seed]
    return () if None in seeds else tuple(sorted(s for s in seeds if s is not None))


def _same_run(acp: MethodResult, ablated: MethodResult) -> bool:
    """The same seeds, and no parameter both set and set differently (an ablation has no
    parameter of the component it switches off, the extended step limit's tau, say; tau_fraction
    only records how a sampled tau was drawn, and a re-evaluation or a fixed tau has none)."""
    seeds = _seeds(ablated)
    if not seeds or _seeds(acp) != seeds:
        return False
    return all(acp.params[k] == v for k, v in ablated.params.items() if k in acp.params and k != "tau_fraction")


def _paired(collection: Collection, task: str, ablated: MethodResult | None) -> tuple[MethodResult | None, bool]:
    if ablated is None:
        return None, False
    runs = sorted(collection.acp_runs.get(task, []), key=lambda r: (r.source, r.trial))
    match = next((r for r in runs if _same_run(r, ablated)), None)
    return (match, True) if match is not None else (collection.results.get((task, ACP)), False)


def ablation_table(collection: Collection) -> list[AblationRow]:
    rows = []
    for task in collection.tasks:
        ext, res = (collection.results.get((task, m)) for m in (ACP_NO_EXT, ACP_NO_RES))
        if ext is not None or res is not None:
            (acp_ext, m_ext), (acp_res, m_res) = _paired(collection, task, ext), _paired(collection, task, res)
            rows.append(AblationRow(task, ext, res, acp_ext, acp_res, m_ext, m_res))
    return rows


def _run_name(r: MethodResult | None, matched: bool) -> str:
    if r is None:
        return "n/a"
    seeds = _seeds(r)
    where = r.source if r.reevaluated else f"{r.study} t{r.trial}"
    on = "" if not seeds else f", seed {seeds[0]}" if len(seeds) == 1 else f", seeds {seeds[0]}-{seeds[-1]}"
    return f"{where}{on}" if matched else f"{where}{on} †"


def ablation_markdown(rows: list[AblationRow]) -> str:
    if not rows:
        return f"No ablation studies (methods {', '.join(ABLATIONS)}) in this storage.\n"
    lines = ["Ablations: n_tot in thousands (mean, 95% bootstrap CI, seeds); fewer steps of ACP than without "
             "the component (the paper: 10.4% with the extended step limit, 22.1% with the residual actor). "
             "ACP is ACP with the ablation's configuration on the ablation's seeds (the run named), so that a "
             "gain is the component's alone; where the storage holds no such run, the ACP cell of Table I (†).",
             "", "| Environment | ACP | no ext. step limit | no residual | fewer steps with ext. | fewer with residual "
             "| ACP run |", "|---|---:|---:|---:|---:|---:|---|"]

    def cell(r: MethodResult | None) -> str:
        if r is None:
            return "n/a"
        if not r.reached:
            return f"− ({r.seeds} seeds)"
        return f"{_k(r.mean('n_tot'))}{_ci_k(stats.mean_interval(r.values('n_tot')))} ({r.seeds})"

    for row in rows:
        pairs = [(acp, m) for acp, m, x in ((row.acp_ext, row.matched_ext, row.no_ext),
                                            (row.acp_res, row.matched_res, row.no_res)) if x is not None]
        if len(pairs) == 2 and pairs[0][0] is pairs[1][0]:
            pairs = pairs[:1]
        acp_cell = " / ".join(cell(acp) for acp, _ in pairs)
        run = " / ".join(_run_name(acp, m) for acp, m in pairs)
        lines.append(f"| {_name(row.task)} | {acp_cell} | {cell(row.no_ext)} | {cell(row.no_res)} | "
                     f"{_pct(row.gain_ext)} | {_pct(row.gain_res)} | {run} |")
    ext = [(row.acp_ext, row.no_ext, row.gain_ext) for row in rows]
    res = [(row.acp_res, row.no_res, row.gain_res) for row in rows]
    for label, triples in (("extended step limit", ext), ("residual architecture", res)):
        used = [(acp, other, g) for acp, other, g in triples if g is not None]
        if used:
            ci = stats.reductions_interval([_runs(acp, other) for acp, other, _ in used], lambda v: float(np.mean(v)))
            gains = [g for _, _, g in used]
            lines.append(f"\nMean over {len(gains)} task(s), {label}: {np.mean(gains):.1f}% fewer steps{_ci_pct(ci)}.")
    return "\n".join(lines) + "\n"


def ablation_csv(rows: list[AblationRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["env", "acp_n_tot", "acp_seeds", "no_ext_n_tot", "no_ext_seeds", "no_res_n_tot", "no_res_seeds",
                "gain_ext_percent", "gain_res_percent", "acp_res_n_tot", "acp_res_seeds", "acp_ext_run",
                "acp_res_run"])

    def result(r: MethodResult | None) -> list[str]:
        return ["", ""] if r is None else [f"{r.mean('n_tot'):.6g}" if r.reached else "", str(r.seeds)]

    for row in rows:
        cells: list[str] = [_name(row.task), *result(row.acp_ext), *result(row.no_ext), *result(row.no_res)]
        cells += ["" if g is None else f"{g:.6g}" for g in (row.gain_ext, row.gain_res)]
        cells += [*result(row.acp_res), _run_name(row.acp_ext, row.matched_ext),
                  _run_name(row.acp_res, row.matched_res)]
        w.writerow(cells)
    return buf.getvalue()
