"""The paper's Table I (and the ablation table) from collected results, in three formats.

Rules, as in the paper unless said otherwise:

* every count is the mean over the method's seeds (re-evaluation seeds, 3 by default); the
  Markdown and CSV tables add a 95% percentile-bootstrap confidence interval over those seeds
  (the paper has none) and the seed count;
* a method whose seeds did not all reach ``G_tar`` within the budget shows "−" (its n_tot is not
  defined); the reduction against it is then 100%, as the paper defines it;
* sample reduction of ACP against X: ``1 - n_tot(ACP) / n_tot(X)`` in percent;
* the lowest n_tot of a row is bold;
* averages: the mean reduction against NP over the tasks where NP converged, against AP and
  against PIRL over all tasks with both; across tasks also an interquartile mean (IQM: the mean
  of the middle 50%, the trimmed mean of Agarwal et al. 2021) and a bootstrap CI over tasks.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..methods import ABLATIONS, ACP, ACP_NO_EXT, ACP_NO_RES, AP, COMPARED, METHODS, NP, PIRL, TABLE_METHODS
from .collect import Collection, MethodResult

__all__ = ["AblationRow", "Table", "TableRow", "ablation_table", "bootstrap_ci", "iqm", "table_one"]

BOOTSTRAP_SAMPLES = 2000


def bootstrap_ci(values: Sequence[float], *, seed: int = 0, stat: Any = np.mean) -> tuple[float, float]:
    """95% percentile-bootstrap interval of ``stat`` (NaN, NaN for fewer than 2 values)."""
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    samples = stat(x[rng.integers(0, len(x), size=(BOOTSTRAP_SAMPLES, len(x)))], axis=1)
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return (float(lo), float(hi))


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: drop the lowest and highest quarter (``floor(n/4)`` each), average the rest."""
    x = np.sort(np.asarray(values, dtype=float))
    if len(x) == 0:
        return math.nan
    k = len(x) // 4
    return float(np.mean(x[k:len(x) - k]))


def _iqm_axis(x: np.ndarray, axis: int) -> np.ndarray:
    x = np.sort(x, axis=axis)
    k = x.shape[axis] // 4
    iqm: np.ndarray = np.mean(np.take(x, range(k, x.shape[axis] - k), axis=axis), axis=axis)
    return iqm


def reduction(acp: MethodResult | None, other: MethodResult | None) -> float | None:
    """``100 (1 - n_tot(ACP) / n_tot(X))``; 100 where X did not converge; None where undefined."""
    if acp is None or other is None or not acp.reached:
        return None
    if not other.reached:
        return 100.0
    return 100.0 * (1.0 - acp.mean("n_tot") / other.mean("n_tot"))


def reduction_ci(acp: MethodResult | None, other: MethodResult | None, seed: int = 0) -> tuple[float, float]:
    """Bootstrap over the seeds of both methods independently (NaN where undefined)."""
    if acp is None or other is None or not acp.reached or not other.reached:
        return (math.nan, math.nan)
    a, o = np.asarray(acp.values("n_tot")), np.asarray(other.values("n_tot"))
    if len(a) < 2 or len(o) < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    ma = a[rng.integers(0, len(a), size=(BOOTSTRAP_SAMPLES, len(a)))].mean(axis=1)
    mo = o[rng.integers(0, len(o), size=(BOOTSTRAP_SAMPLES, len(o)))].mean(axis=1)
    lo, hi = np.percentile(100.0 * (1.0 - ma / mo), [2.5, 97.5])
    return (float(lo), float(hi))


@dataclass(frozen=True)
class TableRow:
    task: str
    results: dict[str, MethodResult | None]  #: np, ap, pirl, acp (None: no study)
    reductions: dict[str, float | None]  #: vs np, ap, pirl
    reduction_cis: dict[str, tuple[float, float]]

    def n_tot(self, method: str) -> float | None:
        r = self.results.get(method)
        return r.mean("n_tot") if r is not None and r.reached else None

    @property
    def best(self) -> str | None:
        tots = {m: self.n_tot(m) for m in TABLE_METHODS}
        done = {m: v for m, v in tots.items() if v is not None}
        return min(done, key=lambda m: done[m]) if done else None

    @property
    def missing(self) -> list[str]:
        return [m for m in TABLE_METHODS if self.results.get(m) is None]


@dataclass(frozen=True)
class Average:
    against: str
    tasks: tuple[str, ...]
    values: tuple[float, ...]

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else math.nan

    @property
    def iqm(self) -> float:
        return iqm(self.values)

    @property
    def ci(self) -> tuple[float, float]:
        return bootstrap_ci(self.values)

    @property
    def iqm_ci(self) -> tuple[float, float]:
        return bootstrap_ci(self.values, stat=_iqm_axis)


@dataclass(frozen=True)
class Table:
    rows: tuple[TableRow, ...]
    averages: dict[str, Average]
    problems: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def seed_counts(self) -> list[int]:
        return sorted({r.seeds for row in self.rows for r in row.results.values() if r is not None})


def table_one(collection: Collection) -> Table:
    """Table I of every task that has at least one of the four methods."""
    rows = []
    problems = list(collection.problems)
    for task in collection.tasks:
        results = {m: collection.results.get((task, m)) for m in TABLE_METHODS}
        if not any(results.values()):
            continue
        acp = results[ACP]
        reds = {x: reduction(acp, results[x]) for x in COMPARED}
        cis = {x: reduction_ci(acp, results[x]) for x in COMPARED}
        row = TableRow(task, results, reds, cis)
        for m in row.missing:
            problems.append(f"{task}: no study of method {m}; its columns show 'n/a'")
        for m, r in results.items():
            if r is not None and not r.reevaluated:
                problems.append(f"{task} {m}: best trial {r.trial} of {r.study} is not re-evaluated "
                                "(numbers from the search itself)")
        rows.append(row)
    averages = {}
    for x in COMPARED:
        used = [(row.task, row.reductions[x]) for row in rows if row.reductions[x] is not None]
        if x == NP:  # the paper averages against NP only where NP converged
            used = [(t, v) for t, v in used if (r := _row(rows, t).results[NP]) is not None and r.reached]
        averages[x] = Average(x, tuple(t for t, _ in used), tuple(float(v) for t, v in used if v is not None))
    return Table(tuple(rows), averages, tuple(dict.fromkeys(problems)))


def _row(rows: Sequence[TableRow], task: str) -> TableRow:
    return next(r for r in rows if r.task == task)


# -- cells -----------------------------------------------------------------------------------


def _k(steps: float) -> str:
    """Steps in thousands, one decimal, as the paper prints them."""
    return f"{steps / 1000:.1f}"


def _name(task: str) -> str:
    return task.split("-v")[0]


def _cell(r: MethodResult | None, key: str) -> str | None:
    if r is None:
        return None
    return _k(r.mean(key))


def _pct(v: float | None) -> str:
    return "n/a" if v is None else ("100%" if v == 100.0 else f"{v:.1f}%")


def _ci_k(ci: tuple[float, float]) -> str:
    return "" if math.isnan(ci[0]) else f" [{_k(ci[0])}, {_k(ci[1])}]"


def _ci_pct(ci: tuple[float, float]) -> str:
    return "" if math.isnan(ci[0]) else f" [{ci[0]:.1f}, {ci[1]:.1f}]"


COLUMNS = (
    (NP, "n_tot", f"{METHODS[NP].label} n_PPO"),
    (ACP, "n_exp", "n_exp"),
    (AP, "n_fine", f"{METHODS[AP].label} n_fine"),
    (AP, "n_tot", f"{METHODS[AP].label} n_tot"),
    (PIRL, "n_fro", f"{METHODS[PIRL].label} n_fro"),
    (PIRL, "n_fine", f"{METHODS[PIRL].label} n_fine"),
    (PIRL, "n_tot", f"{METHODS[PIRL].label} n_tot"),
    (ACP, "n_rol", f"{METHODS[ACP].label} n_rol"),
    (ACP, "n_fine", f"{METHODS[ACP].label} n_fine"),
    (ACP, "n_tot", f"{METHODS[ACP].label} n_tot"),
)


def _n_exp(row: TableRow) -> MethodResult | None:
    """The n_exp column: ACP's, else AP's, else PIRL's (they share the demonstrations)."""
    return next((row.results[m] for m in (ACP, AP, PIRL) if row.results[m] is not None), None)


def _value(row: TableRow, method: str, key: str, *, ci: bool, fmt: str) -> str:
    r = _n_exp(row) if key == "n_exp" else row.results.get(method)
    if r is None:
        return "n/a"
    if key == "n_tot" and not r.reached:
        dash = {"latex": "$-$", "markdown": "−", "csv": ""}[fmt]
        return dash + (f" ({r.n_reached}/{r.seeds} reached)" if fmt == "markdown" else "")
    text = _k(r.mean(key))
    if ci and key in ("n_tot", "n_fine", "n_fro"):
        text += _ci_k(bootstrap_ci(r.values(key)))
    if key == "n_tot" and row.best == method:
        text = {"latex": f"\\textbf{{{text}}}", "markdown": f"**{text}**", "csv": text}[fmt]
    return text


# -- formats ---------------------------------------------------------------------------------


def to_markdown(table: Table) -> str:
    seeds = "/".join(map(str, table.seed_counts)) or "0"
    head = [c[2] for c in COLUMNS] + ["red. vs NP", "red. vs AP", "red. vs PIRL"]
    lines = [
        "Table I: environment steps in thousands to reach G_tar (mean over "
        f"{seeds} seeds, 95% bootstrap CI in brackets; − = not reached within the budget; "
        "bold = lowest n_tot).",
        "",
        "| Environment | " + " | ".join(head) + " |",
        "|---|" + "---:|" * len(head),
    ]
    for row in table.rows:
        cells = [_value(row, m, k, ci=True, fmt="markdown") for m, k, _ in COLUMNS]
        cells += [_pct(row.reductions[x]) + _ci_pct(row.reduction_cis[x]) for x in COMPARED]
        lines.append(f"| {_name(row.task)} | " + " | ".join(cells) + " |")
    lines += ["", "Average sample reduction of ACP (over tasks; 95% bootstrap CI over tasks):", ""]
    lines += ["| against | tasks | mean | IQM |", "|---|---:|---:|---:|"]
    for x, avg in table.averages.items():
        lines.append(f"| {METHODS[x].label} | {len(avg.values)} | {_pct(avg.mean if avg.values else None)}"
                     f"{_ci_pct(avg.ci)} | {_pct(avg.iqm if avg.values else None)}{_ci_pct(avg.iqm_ci)} |")
    lines += ["", "Seeds per method: " + "; ".join(
        f"{_name(row.task)} " + ", ".join(f"{m} {r.seeds}{'' if r.reevaluated else ' (search)'}"
                                          for m, r in row.results.items() if r is not None)
        for row in table.rows)]
    if table.problems:
        lines += ["", "Missing or left out:", ""] + [f"- {p}" for p in table.problems]
    return "\n".join(lines) + "\n"


def to_latex(table: Table) -> str:
    """The table body in the paper's layout (spacer columns included), ready for ``\\input``."""
    lines = [
        "\\begin{tabular}{c c p{1pt} c c c p{1pt} c c c p{1pt} c c c p{1pt} c c c}",
        "\\hline",
        "Environment & NP & & & \\multicolumn{2}{c}{AP} & & \\multicolumn{3}{c}{PIRL} & & "
        "\\multicolumn{3}{c}{ACP} & & \\multicolumn{3}{c}{Sample Reduction} \\\\",
        "\\cline{2-2}\\cline{5-6}\\cline{8-10}\\cline{12-14}\\cline{16-18}",
        " & $n^{\\mathrm{NP}}_{\\mathrm{PPO}}$ & & $n^{\\mathrm{exp}}$ & $n^{\\mathrm{fine}}_{\\mathrm{PPO}}$ & "
        "$n^{\\mathrm{tot}}_{\\mathrm{AP}}$ & & $n^{\\mathrm{fro}}_{\\mathrm{PPO}}$ & "
        "$n^{\\mathrm{fine}}_{\\mathrm{PPO}}$ & "
        "$n^{\\mathrm{tot}}_{\\mathrm{PIRL}}$ & & $n^{\\mathrm{rol}}$ & $n^{\\mathrm{fine}}_{\\mathrm{PPO}}$ & "
        "$n^{\\mathrm{tot}}_{\\mathrm{ACP}}$ & & NP & AP & PIRL \\\\",
        "\\hline",
    ]
    for row in table.rows:
        v = [_value(row, m, k, ci=False, fmt="latex") for m, k, _ in COLUMNS]
        red = [_pct(row.reductions[x]).replace("%", "\\%") for x in COMPARED]
        cells = [f"\\texttt{{{_name(row.task)}}}", v[0], "", v[1], v[2], v[3], "", v[4], v[5], v[6], "",
                 v[7], v[8], v[9], "", *red]
        lines.append(" & ".join(cells) + " \\\\")
    lines.append("\\hline")
    avg = [_pct(table.averages[x].mean if table.averages[x].values else None).replace("%", "\\%") for x in COMPARED]
    lines.append(f"\\multicolumn{{15}}{{l}}{{Average}} & {avg[0]} & {avg[1]} & {avg[2]} \\\\")
    lines += ["\\hline", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["env"]
    for m, k, _ in COLUMNS:
        header.append(f"{m}_{k}" if k != "n_exp" else "n_exp")
        if k in ("n_tot", "n_fine", "n_fro"):
            header += [f"{m}_{k}_ci_low", f"{m}_{k}_ci_high"]
    for m in TABLE_METHODS:
        header += [f"{m}_seeds", f"{m}_reached", f"{m}_reevaluated"]
    for x in COMPARED:
        header += [f"reduction_vs_{x}", f"reduction_vs_{x}_ci_low", f"reduction_vs_{x}_ci_high"]
    header.append("missing")
    w.writerow(header)

    def num(v: float | None) -> str:
        return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.6g}"

    for row in table.rows:
        out: list[str] = [_name(row.task)]
        for m, k, _ in COLUMNS:
            r = _n_exp(row) if k == "n_exp" else row.results[m]
            defined = r is not None and (k != "n_tot" or r.reached)
            out.append(num(r.mean(k)) if defined and r is not None else "")
            if k in ("n_tot", "n_fine", "n_fro"):
                ci = bootstrap_ci(r.values(k)) if defined and r is not None else (math.nan, math.nan)
                out += [num(ci[0]), num(ci[1])]
        for m in TABLE_METHODS:
            r = row.results[m]
            out += ["", "", ""] if r is None else [str(r.seeds), str(r.reached).lower(), str(r.reevaluated).lower()]
        for x in COMPARED:
            out += [num(row.reductions[x]), num(row.reduction_cis[x][0]), num(row.reduction_cis[x][1])]
        out.append(" ".join(row.missing))
        w.writerow(out)
    for x, avg in table.averages.items():
        for stat, value, ci in (("mean", avg.mean, avg.ci), ("iqm", avg.iqm, avg.iqm_ci)):
            cells = [f"average_{stat}_vs_{x}"] + [""] * (len(header) - 2)
            cells[header.index(f"reduction_vs_{x}")] = num(value if avg.values else None)
            cells[header.index(f"reduction_vs_{x}_ci_low")] = num(ci[0])
            cells[header.index(f"reduction_vs_{x}_ci_high")] = num(ci[1])
            w.writerow([*cells, ""])
    return buf.getvalue()


# -- ablations -------------------------------------------------------------------------------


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
        return f"{_k(r.mean('n_tot'))}{_ci_k(bootstrap_ci(r.values('n_tot')))} ({r.seeds})"

    for row in rows:
        lines.append(f"| {_name(row.task)} | {cell(row.acp)} | {cell(row.no_ext)} | {cell(row.no_res)} | "
                     f"{_pct(row.gain(row.no_ext))} | {_pct(row.gain(row.no_res))} |")
    for label, attr in (("extended step limit", "no_ext"), ("residual architecture", "no_res")):
        gains = [g for row in rows if (g := row.gain(getattr(row, attr))) is not None]
        if gains:
            lines.append(f"\nMean over {len(gains)} task(s), {label}: {np.mean(gains):.1f}% fewer steps"
                         f"{_ci_pct(bootstrap_ci(gains))}.")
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
