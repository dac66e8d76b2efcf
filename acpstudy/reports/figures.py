"""The paper's figures from collected results: one description, two renderers.

Each figure is first described as a :class:`Figure` (title, axes, series with optional bands),
then drawn by matplotlib (PNG and PDF files) and by plotly (stored in the study for
optuna-dashboard). The data and the pictures cannot drift apart.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..fileio import replacing
from ..methods import ABLATION_METHODS, ACP, AP, COMPARED, METHODS, TABLE_METHODS
from ..records import SeedCurve
from .ablations import AblationRow
from .cells import _name
from .collect import MethodResult, SweepResult
from .paper import PAPER_KEYS
from .table import Table
from .targets import shipped_window

__all__ = ["Figure", "Series", "ablation_figure", "learning_curves", "normalised_return", "paper_figure",
           "reduction_figure", "sweep_figure", "sweep_values"]

COLORS = {name: v.color for name, v in METHODS.items()}
#: The reduction figure's lowest axis value (%); what lies below is written under the axis.
REDUCTION_FLOOR = -200.0


@dataclass(frozen=True)
class Series:
    label: str
    x: tuple[float, ...]
    y: tuple[float, ...]
    low: tuple[float, ...] | None = None  #: band (mean - std, or CI)
    high: tuple[float, ...] | None = None
    color: str | None = None
    marker: bool = False
    highlight: int | None = None  #: index of a point to mark (the minimum of a sweep)
    partial: tuple[bool, ...] | None = None  #: bar: a lower bound (not every seed reached G_tar), hatched
    texts: tuple[str, ...] | None = None  #: bar: a word above each bar ("": none)


@dataclass(frozen=True)
class Figure:
    slug: str  #: file stem and dashboard graph id
    title: str
    xlabel: str
    ylabel: str
    series: tuple[Series, ...]
    kind: str = "line"  #: "line" or "bar" (bar: x are category indices, categories name them)
    categories: tuple[str, ...] = ()
    logx: bool = False
    logy: bool = False
    hlines: tuple[tuple[float, str], ...] = ()  #: (y, label)
    ylim: tuple[float, float] | None = None  #: the y axis's range (None: the data's)
    notes: tuple[str, ...] = field(default_factory=tuple)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-").lower()


# -- descriptions ----------------------------------------------------------------------------


def _step_mean(curves: Sequence[SeedCurve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds on the union of evaluation steps; a seed that stopped early
    (it reached G_tar) keeps its last return."""
    grid = np.unique(np.concatenate([np.asarray(c.steps, float) for c in curves]))
    rows = []
    for c in curves:
        steps, mean = np.asarray(c.steps, float), np.asarray(c.mean, float)
        idx = np.searchsorted(steps, grid, side="right") - 1
        rows.append(np.where(idx >= 0, mean[np.clip(idx, 0, None)], np.nan))
    values = np.vstack(rows)
    return grid, np.nanmean(values, axis=0), np.nanstd(values, axis=0)


def learning_curves(task: str, results: dict[str, MethodResult | None]) -> Figure | None:
    """Fig. 2: return over fine-tuning steps, mean ± std over seeds, one line per method."""
    series = []
    for method in TABLE_METHODS:
        r = results.get(method)
        if r is None or not r.curves:
            continue
        x, m, s = _step_mean(r.curves)
        series.append(Series(f"{METHODS[method].label} ({len(r.curves)} seeds)", tuple(x), tuple(m), tuple(m - s),
                             tuple(m + s), COLORS[method]))
    if not series:
        return None
    # G_tar as the study recorded it (reading the task registry would import torch)
    target = next((r.target for r in results.values() if r is not None and r.target is not None), None)
    return Figure(f"curves-{_slug(_name(task))}", f"{_name(task)}: learning curves", "fine-tuning steps",
                  "mean evaluation return", tuple(series),
                  hlines=((float(target), "G_tar"),) if target is not None else ())


def reduction_figure(table: Table) -> Figure | None:
    """Sample reduction of ACP per task against NP, AP and PIRL (with bootstrap CIs)."""
    if not table.rows:
        return None
    cats = tuple(_name(r.task) for r in table.rows)
    series = []
    for x in COMPARED:
        ys = [r.reductions[x] for r in table.rows]
        if all(v is None for v in ys):
            continue
        lo = [r.reduction_cis[x][0] for r in table.rows]
        hi = [r.reduction_cis[x][1] for r in table.rows]
        series.append(Series(f"vs {METHODS[x].label}", tuple(float(i) for i in range(len(cats))),
                             tuple(math.nan if v is None else v for v in ys), tuple(lo), tuple(hi), COLORS[x]))
    if not series:
        return None
    # One loss of several hundred percent (and its interval) would flatten every other bar: the axis
    # stops at REDUCTION_FLOOR and the note gives what lies below it.
    cut = [f"{cat} {s.label}: {v:.0f}% (CI {lo:.0f} to {hi:.0f}%)" for s in series
           for cat, v, lo, hi in zip(cats, s.y, s.low or s.y, s.high or s.y)
           if not math.isnan(v) and min(v, lo if not math.isnan(lo) else v) < REDUCTION_FLOOR]
    notes = (f"axis cut at {REDUCTION_FLOOR:.0f}%: {', '.join(cut)}",) if cut else ()
    return Figure("reductions", "Sample reduction of ACP", "", "fewer environment steps (%)", tuple(series),
                  kind="bar", categories=cats, ylim=(REDUCTION_FLOOR, 110.0) if cut else None, notes=notes)


def paper_figure(table: Table) -> Figure | None:
    """n_tot of ACP and AP per task, ours beside the paper's Table I (log scale). Ours is the
    penalised mean (a seed that missed G_tar at its budget: a lower bound), which is the strict
    mean where every seed reached."""
    rows = [r for r in table.rows if r.paper is not None and any(r.results.get(m) for m in (ACP, AP))]
    if not rows:
        return None
    cats = tuple(_name(r.task) for r in rows)
    xs = tuple(float(i) for i in range(len(cats)))
    series = []
    for m, grey in ((ACP, "#555555"), (AP, "#aaaaaa")):
        ours = [r.penalised_n_tot(m) for r in rows]
        theirs = [r.paper.get(PAPER_KEYS[m]) for r in rows if r.paper is not None]
        results = [r.results.get(m) for r in rows]
        partial = tuple(res is not None and not res.reached for res in results)
        series.append(Series(f"{METHODS[m].label} ours", xs, tuple(math.nan if v is None else v / 1000 for v in ours),
                             color=COLORS[m], partial=partial,
                             texts=tuple(f"{res.n_reached}/{res.seeds}" if p and res is not None else ""
                                         for res, p in zip(results, partial))))
        series.append(Series(f"{METHODS[m].label} paper", xs,
                             tuple(math.nan if v is None else v / 1000 for v in theirs), color=grey))
    notes = ("hatched: not every seed reached G_tar; the bar is the penalised mean (a missed seed at its budget), "
             "a lower bound, and above it the seeds that reached",) if any(any(x.partial or ()) for x in series) else ()
    return Figure("ours-vs-paper", "n_tot: ours and the paper's", "", "n_tot (thousands of steps, log)",
                  tuple(series), kind="bar", categories=cats, logy=True, notes=notes)


def ablation_figure(rows: list[AblationRow]) -> Figure | None:
    if not rows:
        return None
    cats = tuple(_name(r.task) for r in rows)
    series = []
    for method in ABLATION_METHODS:
        ys, lo, hi = [], [], []
        for row in rows:
            r = row.of(method)
            v = np.asarray(r.values("n_tot")) / 1000 if r is not None and r.reached else np.asarray([math.nan])
            ys.append(float(v.mean()))
            lo.append(float(v.mean() - v.std()))
            hi.append(float(v.mean() + v.std()))
        series.append(Series(METHODS[method].label, tuple(float(i) for i in range(len(cats))), tuple(ys), tuple(lo),
                             tuple(hi), COLORS[method]))
    return Figure("ablations", "ACP ablations", "", "n_tot (thousands of steps)", tuple(series), kind="bar",
                  categories=cats)


def normalised_return(values: np.ndarray, task: str, target: float) -> np.ndarray:
    """Return as a fraction of G_tar (positive targets), else of the way to G_tar from a trivial policy.

    The same normalisation as the expert target, so that the 0.65 line is G_exp.
    """
    if target > 0:
        fraction: np.ndarray = values / target
        return fraction
    from ..experts import trivial_return
    from ..tasks import get_task

    g_0 = trivial_return(get_task(task, target_return=target))
    way: np.ndarray = (values - g_0) / (target - g_0)
    return way


def sweep_values(sweep: SweepResult) -> list[np.ndarray]:
    """Per grid point, the seeds' measured values: the BC return at step 0 (n_exp) or n_tot in
    thousands, a missed seed at its budget (n_rol)."""
    if sweep.parameter == "n_exp":
        return [np.asarray([s["initial_return"] for s in recs if s.get("initial_return") is not None], float)
                for _, recs in sweep.points]
    return [np.asarray([s["value"] if "value" in s else s["n_tot"] for s in recs], float) / 1000
            for _, recs in sweep.points]


def sweep_figure(sweep: SweepResult) -> Figure:
    """Fig. 3b (n_tot over n_rol) or Fig. 3a (BC return normalised to G_tar over n_exp, log axis)."""
    x = np.asarray([v for v, _ in sweep.points], float)
    per = sweep_values(sweep)
    if sweep.parameter == "n_exp":
        per = [normalised_return(p, sweep.task, sweep.target) for p in per]
        ylabel, title = "BC return / G_tar", f"{_name(sweep.task)}: return after BC over n_exp"
        hlines: tuple[tuple[float, str], ...] = ((1.0, "G_tar"), (0.65, "G_exp = 0.65 G_tar"))
        window = shipped_window(sweep.task, sweep.target) if sweep.target > 0 else None
        if window is not None and window["baseline"] > 0:  # doing nothing already earns part of G_tar (Ant)
            base, frac = window["baseline"], window["fraction"]
            hlines = ((1.0, "G_tar"), ((base + frac * (sweep.target - base)) / sweep.target,
                                       f"G_exp ({frac:.2f} of the way from R_trivial)"),
                      (base / sweep.target, "R_trivial (doing nothing)"))
        highlight = None
    else:
        ylabel, title = "n_tot (thousands of steps)", f"{_name(sweep.task)}: n_tot over {sweep.parameter}"
        hlines = ()
        means = [p.mean() if len(p) else math.inf for p in per]
        highlight = int(np.argmin(means))
    m = np.asarray([p.mean() if len(p) else math.nan for p in per])
    # the band is the seeds' range: a mean ± std band of a few skewed n_tot runs dips below zero
    lo = np.asarray([p.min() if len(p) else math.nan for p in per])
    hi = np.asarray([p.max() if len(p) else math.nan for p in per])
    seeds = sorted({len(p) for p in per})
    series = Series(f"{sweep.method.upper()} (mean; band: range of {'/'.join(map(str, seeds))} seeds)", tuple(x),
                    tuple(m), tuple(lo), tuple(hi), COLORS.get(sweep.method), marker=True, highlight=highlight)
    return Figure(f"sweep-{_slug(_name(sweep.task))}-{_slug(sweep.parameter)}", title, sweep.parameter, ylabel,
                  (series,), logx=sweep.parameter == "n_exp" and bool((x > 0).all()), hlines=hlines)


# -- renderers -------------------------------------------------------------------------------


def save_matplotlib(fig: Figure, out_dir: Path) -> list[Path]:
    """``<slug>.png`` and ``<slug>.pdf`` in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f, ax = plt.subplots(figsize=(6.4, 3.8), constrained_layout=True)
    n = len(fig.series)
    for i, s in enumerate(fig.series):
        x, y = np.asarray(s.x), np.asarray(s.y)
        if fig.kind == "bar":
            width = 0.8 / n
            pos = x - 0.4 + width * (i + 0.5)
            err = None
            if s.low is not None and s.high is not None:
                lo, hi = np.asarray(s.low), np.asarray(s.high)
                err = np.nan_to_num(np.vstack([y - lo, hi - y]), nan=0.0).clip(min=0)
            bars = ax.bar(pos, y, width, yerr=err, label=s.label, color=s.color, capsize=2)
            for bar, lower in zip(bars, s.partial or ()):
                if lower:  # a lower bound: the outline in the series' colour, hatched
                    bar.set(facecolor="white", edgecolor=s.color, hatch="////", linewidth=0.8)
            if s.texts:
                ax.bar_label(bars, labels=list(s.texts), fontsize=5, rotation=90, padding=1.5, color=s.color)
        else:
            ax.plot(x, y, label=s.label, color=s.color, marker="o" if s.marker else None, ms=4)
            if s.low is not None and s.high is not None:
                ax.fill_between(x, s.low, s.high, color=s.color, alpha=0.2, lw=0)
            if s.highlight is not None:
                ax.plot([x[s.highlight]], [y[s.highlight]], marker="*", ms=14, color=s.color, ls="none")
    for level, label in fig.hlines:
        ax.axhline(level, ls="--", lw=1, color="k", alpha=0.6)
        ax.annotate(label, (0.01, level), xycoords=("axes fraction", "data"), fontsize=7, va="bottom")
    if fig.kind == "bar":
        ax.set_xticks(range(len(fig.categories)), fig.categories, rotation=30, ha="right", fontsize=8)
    if fig.logx:
        ax.set_xscale("log")
    if fig.logy:
        ax.set_yscale("log")
    if fig.ylim is not None:
        ax.set_ylim(*fig.ylim)
    elif any(s.texts for s in fig.series):  # room above the highest bar for its word
        low, high = ax.get_ylim()
        ax.set_ylim(low, high * 1.8 if fig.logy else high + 0.12 * (high - low))
    ax.set(title=fig.title, xlabel=fig.xlabel, ylabel=fig.ylabel)
    if fig.notes:  # under the axis, where a category axis has no label, wrapped to the figure's width
        notes = [textwrap.fill(n, 120) for n in fig.notes]
        ax.set_xlabel("\n".join(filter(None, [fig.xlabel, *notes])), fontsize=6)
    ax.grid(alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    if any(any(s.partial or ()) for s in fig.series):
        from matplotlib.patches import Patch

        handles.append(Patch(facecolor="white", edgecolor="k", hatch="////", label="lower bound"))
    if fig.kind == "bar":  # beside the axes: a bar chart has no empty corner
        ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    else:
        ax.legend(handles=handles, fontsize=7)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{fig.slug}.png", out_dir / f"{fig.slug}.pdf"]
    for p in paths:
        with replacing(p, suffix=p.suffix) as tmp:
            f.savefig(tmp, dpi=150)
    plt.close(f)
    return paths


def to_plotly(fig: Figure) -> Any:
    import plotly.graph_objects as go

    g = go.Figure()
    for s in fig.series:
        x = [fig.categories[int(i)] for i in s.x] if fig.kind == "bar" else list(s.x)
        y = [None if math.isnan(v) else v for v in s.y]
        if fig.kind == "bar":
            err = None
            if s.low is not None and s.high is not None:
                err = {"type": "data", "symmetric": False,
                       "array": [None if math.isnan(h) or math.isnan(v) else h - v for h, v in zip(s.high, s.y)],
                       "arrayminus": [None if math.isnan(lo) or math.isnan(v) else v - lo
                                      for lo, v in zip(s.low, s.y)]}
            pattern = {"shape": ["/" if p else "" for p in s.partial]} if s.partial else None
            g.add_bar(x=x, y=y, name=s.label, marker_color=s.color, error_y=err, marker_pattern=pattern,
                      text=list(s.texts) if s.texts else None)
            continue
        if s.low is not None and s.high is not None:
            g.add_scatter(x=x + x[::-1], y=list(s.high) + list(s.low)[::-1], fill="toself", line={"width": 0},
                          fillcolor=s.color, opacity=0.2, showlegend=False, hoverinfo="skip", name=s.label)
        g.add_scatter(x=x, y=y, name=s.label, mode="lines+markers" if s.marker else "lines",
                      line={"color": s.color})
        if s.highlight is not None:
            g.add_scatter(x=[x[s.highlight]], y=[y[s.highlight]], mode="markers", name="minimum",
                          marker={"symbol": "star", "size": 14, "color": s.color})
    for y0, label in fig.hlines:
        g.add_hline(y=y0, line_dash="dash", annotation_text=label)
    g.update_layout(title=fig.title, xaxis_title=fig.xlabel, yaxis_title=fig.ylabel, barmode="group",
                    template="plotly_white")
    if fig.logx:
        g.update_xaxes(type="log")
    if fig.logy:
        g.update_yaxes(type="log")
    if fig.ylim is not None:
        g.update_yaxes(range=list(fig.ylim))
    return g
