"""The paper's Table I (and the ablation table) from collected results, in three formats.

Rules, as in the paper unless said otherwise:

* every count is the mean over the method's seeds (re-evaluation seeds, 3 by default); the
  Markdown and CSV tables add a 95% stratified-bootstrap confidence interval over those seeds
  (:mod:`.stats`, rliable; the paper has none) and the seed count;
* a method whose seeds did not all reach ``G_tar`` within the budget shows "−" (its n_tot is not
  defined); the reduction against it is then 100%, as the paper defines it;
* sample reduction of ACP against X: ``1 - n_tot(ACP) / n_tot(X)`` in percent;
* the lowest n_tot of a row is bold;
* averages: the mean reduction against NP over the tasks where NP converged, against AP and
  against PIRL over all tasks with both; across tasks also an interquartile mean (IQM: the mean
  of the middle 50%, the trimmed mean of Agarwal et al. 2021), with stratified-bootstrap CIs that
  resample the seeds within each task (a bootstrap over two or three tasks means nothing);
* penalised (not the paper's; every seed counted): a seed that missed G_tar counts
  n_exp + n_rol + the study's whole budget (a lower bound of its true cost; the objective's value
  under the budget rule, and the same under the shortfall rule, whose extra only ranks a search's
  misses), so every method with seeds has a mean and every task with ACP and X a reduction; its
  average also over only the tasks where one of the two reached G_tar on some seed (where both
  missed everywhere, the reduction is a ratio of two budgets, e.g. NP's 1e6 with ACP's 300k);
* with ``tasks`` (``acpstudy export --paper-tasks``: the paper's 15), a row for each of them in
  that order, studies or not, and the paper's own n_tot and reductions next to ours.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..methods import ACP, AP, COMPARED, METHODS, NP, PIRL, TABLE_METHODS
from ..tasks import paper_table
from . import stats
from .cells import _ci_k, _ci_pct, _k, _name, _pct
from .collect import Collection, MethodResult
from .paper import PAPER_KEYS, at_most_paper, paper_average, paper_markdown, seed_mean

__all__ = [
    "Average", "Table", "TableRow", "paper_average", "penalised_reduction", "reduction", "reduction_ci",
    "table_one", "to_csv", "to_latex", "to_markdown",
]


def reduction(acp: MethodResult | None, other: MethodResult | None) -> float | None:
    """``100 (1 - n_tot(ACP) / n_tot(X))``; 100 where X did not converge; None where undefined."""
    if acp is None or other is None or not acp.reached:
        return None
    return stats.reduction(acp.values("n_tot"), other.values("n_tot") if other.reached else None)


def penalised_reduction(acp: MethodResult | None, other: MethodResult | None) -> float | None:
    """``100 (1 - mean(ACP) / mean(X))`` over every seed, a missed one at n_exp + n_rol + budget."""
    if acp is None or other is None:
        return None
    a, x = acp.penalised_mean(), other.penalised_mean()
    return None if a is None or x is None else 100.0 * (1.0 - a / x)


def reduction_ci(acp: MethodResult | None, other: MethodResult | None) -> tuple[float, float]:
    """Stratified-bootstrap interval over the seeds of both methods (NaN where undefined)."""
    if acp is None or other is None or not acp.reached or not other.reached:
        return (math.nan, math.nan)
    return stats.reduction_interval(acp.values("n_tot"), other.values("n_tot"))


def _runs(acp: MethodResult | None, other: MethodResult | None) -> stats.TaskRuns:
    """A task of an average: ACP's n_tot per seed, and X's (None: X did not converge)."""
    assert acp is not None and other is not None  # only tasks with a reduction are averaged
    return (tuple(acp.values("n_tot")), tuple(other.values("n_tot")) if other.reached else None)


def _some_seed_reached(row: TableRow, x: str) -> bool:
    """ACP or method ``x`` reached G_tar on at least one seed of the row's task."""
    return any(r is not None and r.n_reached > 0 for r in (row.results[ACP], row.results[x]))


@dataclass(frozen=True)
class TableRow:
    task: str
    results: dict[str, MethodResult | None]  #: np, ap, pirl, acp (None: no study)
    reductions: dict[str, float | None]  #: vs np, ap, pirl
    reduction_cis: dict[str, tuple[float, float]]
    penalised: dict[str, float | None] = field(default_factory=dict)  #: vs np, ap, pirl, every seed counted
    paper: dict[str, float | None] | None = None  #: the paper's Table I row (steps), None: not a paper task

    def penalised_n_tot(self, method: str) -> float | None:
        r = self.results.get(method)
        return None if r is None else r.penalised_mean()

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
    """ACP's reduction against one method, averaged over tasks."""

    against: str
    tasks: tuple[str, ...]
    values: tuple[float, ...]  #: the reduction on each task, percent
    runs: tuple[stats.TaskRuns, ...] = ()  #: each task's seeds, for the intervals

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else math.nan

    @property
    def iqm(self) -> float:
        return stats.iqm(self.values)

    @property
    def ci(self) -> tuple[float, float]:
        return stats.reductions_interval(self.runs, lambda v: float(np.mean(v)))

    @property
    def iqm_ci(self) -> tuple[float, float]:
        return stats.reductions_interval(self.runs, stats.iqm)


@dataclass(frozen=True)
class Table:
    rows: tuple[TableRow, ...]
    averages: dict[str, Average]
    problems: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default_factory=tuple)
    penalised: dict[str, Average] = field(default_factory=dict)  #: every seed counted (no intervals)
    #: the penalised means over the tasks where ACP or the other method reached G_tar on some seed:
    #: where both missed on every seed, the penalised reduction is a ratio of two budgets, no measurement
    penalised_measured: dict[str, Average] = field(default_factory=dict)

    @property
    def seed_counts(self) -> list[int]:
        return sorted({r.seeds for row in self.rows for r in row.results.values() if r is not None})


def table_one(collection: Collection, tasks: Sequence[str] | None = None) -> Table:
    """Table I of every task that has at least one of the four methods; with ``tasks``, a row for
    each of those (in that order), with or without studies, and the collection's other tasks after them."""
    rows = []
    problems = list(collection.problems)
    paper = paper_table()
    order = [*tasks, *(t for t in collection.tasks if t not in tasks)] if tasks is not None else collection.tasks
    for task in order:
        results = {m: collection.results.get((task, m)) for m in TABLE_METHODS}
        if not any(results.values()) and (tasks is None or task not in tasks):
            continue
        acp = results[ACP]
        reds = {x: reduction(acp, results[x]) for x in COMPARED}
        cis = {x: reduction_ci(acp, results[x]) for x in COMPARED}
        pen = {x: penalised_reduction(acp, results[x]) for x in COMPARED}
        row = TableRow(task, results, reds, cis, pen, paper.get(task.split("-v")[0]))  # Ant-v4: the paper's Ant
        if not any(results.values()):
            problems.append(f"{task}: no study yet; its row shows 'n/a'")
        else:
            problems += [f"{task}: no study of method {m}; its columns show 'n/a'" for m in row.missing]
        for m, r in results.items():
            if r is not None and not r.reevaluated:
                problems.append(f"{task} {m}: best trial {r.trial} of {r.study} is not re-evaluated "
                                "(numbers from the search itself)")
        rows.append(row)
    averages, penalised, penalised_measured = {}, {}, {}
    for x in COMPARED:
        used = [row for row in rows if row.reductions[x] is not None]
        if x == NP:  # the paper averages against NP only where NP converged
            used = [row for row in used if (r := row.results[NP]) is not None and r.reached]
        averages[x] = Average(x, tuple(row.task for row in used),
                              tuple(float(v) for row in used if (v := row.reductions[x]) is not None),
                              tuple(_runs(row.results[ACP], row.results[x]) for row in used))
        scored = [(row, v) for row in rows if (v := row.penalised.get(x)) is not None]
        penalised[x] = Average(x, tuple(row.task for row, _ in scored), tuple(float(v) for _, v in scored))
        measured = [(row, v) for row, v in scored if _some_seed_reached(row, x)]
        penalised_measured[x] = Average(x, tuple(row.task for row, _ in measured), tuple(float(v) for _, v in measured))
    return Table(tuple(rows), averages, tuple(dict.fromkeys(problems)), penalised=penalised,
                 penalised_measured=penalised_measured)


# -- cells -----------------------------------------------------------------------------------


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
        text += _ci_k(stats.mean_interval(r.values(key)))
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
    lines += ["", "Average sample reduction of ACP (over tasks; 95% stratified-bootstrap CI: the seeds resampled "
              "within each task):", ""]
    lines += ["| against | tasks | mean | IQM | penalised mean (tasks) | penalised, some seed reached (tasks) "
              "| paper (15 tasks) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for x, avg in table.averages.items():
        pens = [table.penalised.get(x), table.penalised_measured.get(x)]
        pen_text = " | ".join("n/a" if p is None or not p.values else f"{_pct(p.mean)} ({len(p.values)})" for p in pens)
        lines.append(f"| {METHODS[x].label} | {len(avg.values)} | {_pct(avg.mean if avg.values else None)}"
                     f"{_ci_pct(avg.ci)} | {_pct(avg.iqm if avg.values else None)}{_ci_pct(avg.iqm_ci)} | "
                     f"{pen_text} | {paper_average(x):.1f}% |")
    left_out = {x: [t for t in table.penalised[x].tasks if t not in table.penalised_measured[x].tasks]
                for x in table.penalised if x in table.penalised_measured}
    if any(left_out.values()):
        lines += ["", "(The last penalised mean leaves out the tasks where both methods missed G_tar on every seed, "
                  "where the penalised reduction compares two budgets, e.g. NP's 1e6 steps with ACP's 300k: "
                  + "; ".join(f"vs {METHODS[x].label} {', '.join(_name(t) for t in tasks)}"
                              for x, tasks in left_out.items() if tasks) + ".)"]
    if any(row.paper is not None for row in table.rows):
        lines += ["", *paper_markdown(table)]
    lines += ["", "Trials searched and seeds per method (\"search\": the numbers are the search trial's own, "
              "not re-evaluated on fresh seeds): " + "; ".join(
        f"{_name(row.task)} " + ", ".join(f"{m} {r.trials} trial{'s' if r.trials != 1 else ''} / {r.seeds} seeds"
                                          f"{'' if r.reevaluated else ' (search)'}"
                                          for m, r in row.results.items() if r is not None)
        for row in table.rows if any(row.results.values()))]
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
        header += [f"{m}_seeds", f"{m}_reached", f"{m}_reevaluated", f"{m}_trials"]
    for x in COMPARED:
        header += [f"reduction_vs_{x}", f"reduction_vs_{x}_ci_low", f"reduction_vs_{x}_ci_high"]
    for m in TABLE_METHODS:
        header += [f"{m}_n_reached", f"{m}_n_tot_penalised"]
    header += [f"penalised_reduction_vs_{x}" for x in COMPARED]
    header += [f"paper_{m}_n_tot" for m in TABLE_METHODS]
    header += [f"paper_reduction_vs_{x}" for x in COMPARED]
    header += ["ap_step0_return", "acp_step0_return", "acp_critic_heldout_ev", "acp_critic_episodes", "acp_t_ext",
               "target"]
    header += ["acp_at_most_paper", "missing"]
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
                ci = stats.mean_interval(r.values(k)) if defined and r is not None else (math.nan, math.nan)
                out += [num(ci[0]), num(ci[1])]
        for m in TABLE_METHODS:
            r = row.results[m]
            out += ["", "", "", ""] if r is None else [str(r.seeds), str(r.reached).lower(), str(r.reevaluated).lower(),
                                                       str(r.trials)]
        for x in COMPARED:
            out += [num(row.reductions[x]), num(row.reduction_cis[x][0]), num(row.reduction_cis[x][1])]
        for m in TABLE_METHODS:
            r = row.results[m]
            out += ["", ""] if r is None else [str(r.n_reached), num(row.penalised_n_tot(m))]
        out += [num(row.penalised.get(x)) for x in COMPARED]
        paper = row.paper or {}
        out += [num(paper.get(PAPER_KEYS[m])) for m in TABLE_METHODS]
        out += [num(paper.get(f"reduction_vs_{x}")) for x in COMPARED]
        out += [num(seed_mean(row.results[AP], "pretrained_return")),
                num(seed_mean(row.results[ACP], "pretrained_return")),
                num(seed_mean(row.results[ACP], "critic_heldout_ev")),
                num(seed_mean(row.results[ACP], "critic_episodes")), num(seed_mean(row.results[ACP], "t_ext")),
                num(next((r.target for r in row.results.values() if r is not None and r.target is not None), None))]
        out += [at_most_paper(row), " ".join(row.missing)]
        w.writerow(out)
    for x, avg in table.averages.items():
        for stat, value, ci in (("mean", avg.mean, avg.ci), ("iqm", avg.iqm, avg.iqm_ci)):
            cells = [f"average_{stat}_vs_{x}"] + [""] * (len(header) - 2)
            cells[header.index(f"reduction_vs_{x}")] = num(value if avg.values else None)
            cells[header.index(f"reduction_vs_{x}_ci_low")] = num(ci[0])
            cells[header.index(f"reduction_vs_{x}_ci_high")] = num(ci[1])
            if stat == "mean":
                cells[header.index(f"paper_reduction_vs_{x}")] = num(paper_average(x))
            w.writerow([*cells, ""])
    for kind, averages in (("penalised", table.penalised), ("penalised_measured", table.penalised_measured)):
        for x, avg in averages.items():
            cells = [f"average_{kind}_vs_{x}"] + [""] * (len(header) - 2)
            cells[header.index(f"penalised_reduction_vs_{x}")] = num(avg.mean if avg.values else None)
            w.writerow([*cells, ""])
    return buf.getvalue()
