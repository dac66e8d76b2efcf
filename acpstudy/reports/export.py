"""``acpstudy export``: Table I, the ablations, the sweeps and the figures, from a storage.

Steps: re-evaluate the best trial of every tuning study on fresh seeds (stored as studies of
their own, reused later), collect, write the tables (LaTeX, Markdown, CSV) and the figures (PNG,
PDF) into ``out_dir``, a ``report.json`` recording where every number came from, and write the
same table (a markdown note) and figures (plotly) into the studies for optuna-dashboard.
Every file is written whole (a temporary file renamed) so that an interrupted export never
leaves half a table.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna

from ..errors import DataError
from ..fileio import replacing
from ..provenance import collect_provenance
from ..storage import open_storage
from ..tasks import PAPER_TASKS
from . import figures as F
from .ablations import ablation_csv, ablation_markdown, ablation_table
from .collect import REEVAL_SEEDS, Collection, collect
from .reeval import reevaluate
from .table import Table, table_one, to_csv, to_latex, to_markdown
from .targets import shipped_window

__all__ = ["FORMATS", "ExportReport", "export"]

log = logging.getLogger(__name__)

FORMATS = {"latex": "tex", "markdown": "md", "csv": "csv"}
NOTE_HEADER = "<!-- written by acpstudy export -->"


@dataclass
class ExportReport:
    table: Table
    collection: Collection
    files: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    dashboard_figures: int = 0


def _write(path: Path, text: str) -> Path:
    with replacing(path) as tmp:
        tmp.write_text(text)
    return path


def export(
    storage_url: str | None,
    *,
    out_dir: Path = Path("acpstudy-report"),
    formats: Iterable[str] = tuple(FORMATS),
    reeval: bool = True,
    reeval_seeds: Iterable[int] = REEVAL_SEEDS,
    workers: int = 1,
    cache_dir: Path | None = None,
    dashboard: bool = True,
    figures: bool = True,
    progress: bool = False,
    tasks: Iterable[str] | None = None,
    reeval_methods: Iterable[str] | None = None,
    paper_tasks: bool = False,
    checkpoints: str | None = None,
) -> ExportReport:
    """``paper_tasks``: Table I gets a row for each of the paper's 15 tasks (with ``tasks``, each of them
    among those), in its order, studies or not.
    ``checkpoints``: the re-evaluation workers' mid-seed checkpoints (see :func:`reevaluate`)."""
    formats = tuple(formats)
    tasks = None if tasks is None else tuple(tasks)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise DataError(f"unknown export format {unknown[0]!r}; choose from {', '.join(FORMATS)}")
    # a missing or (for an export that writes into it) read-only storage: one line, nothing written
    open_storage(storage_url, heartbeat=False, create=False, write=reeval or dashboard)
    problems: list[str] = []
    if reeval:
        problems += reevaluate(storage_url, seeds=reeval_seeds, workers=workers, cache_dir=cache_dir,
                               progress=progress, tasks=tasks, methods=reeval_methods, checkpoints=checkpoints)
    collection = collect(storage_url, tasks=tasks)
    if not collection.studies:
        raise DataError(collection.problems[0] if collection.problems else "no acpstudy studies to export")
    # with --task as well: only the paper's tasks among those asked for, still in the paper's order
    rows = [t for t in PAPER_TASKS if tasks is None or t in tasks] if paper_tasks else None
    table = table_one(collection, tasks=rows)
    problems = list(dict.fromkeys([*problems, *table.problems]))
    report = ExportReport(table=table, collection=collection, problems=problems)
    for fmt in formats:
        render = {"latex": to_latex, "markdown": to_markdown, "csv": to_csv}[fmt]
        report.files.append(_write(out_dir / f"table1.{FORMATS[fmt]}", render(table)))
    abl = ablation_table(collection)
    if abl:
        report.files.append(_write(out_dir / "ablations.md", ablation_markdown(abl)))
        report.files.append(_write(out_dir / "ablations.csv", ablation_csv(abl)))
    figs = _figures(table, collection, abl, problems) if figures or dashboard else {}
    if figures:
        for fig in figs.values():
            report.files += F.save_matplotlib(fig, out_dir / "figures")
    if collection.sweeps:
        report.files.append(_write(out_dir / "sweeps.json", json.dumps(_sweep_data(collection), indent=2) + "\n"))
        report.files.append(_write(out_dir / "sweeps.md", sweeps_markdown(collection)))
    report.files.append(_write(out_dir / "report.json", json.dumps(_provenance(report, storage_url), indent=2,
                                                                    default=str) + "\n"))
    if dashboard:
        report.dashboard_figures = _publish(storage_url, table, collection, figs, problems)
    return report


def _figures(table: Table, collection: Collection, abl: list[Any], problems: list[str]) -> dict[str, F.Figure]:
    out: dict[str, F.Figure] = {}
    candidates: list[F.Figure | None] = [F.learning_curves(row.task, row.results) for row in table.rows]
    candidates += [F.reduction_figure(table), F.paper_figure(table), F.ablation_figure(abl)]
    for sweep in collection.sweeps:
        try:
            candidates.append(F.sweep_figure(sweep))
        except (KeyError, TypeError, ValueError) as exc:
            problems.append(f"study {sweep.study}: sweep figure left out ({exc})")
    for fig in candidates:
        if fig is not None:
            out[fig.slug] = fig
    return out


def _sweep_data(collection: Collection) -> list[dict[str, Any]]:
    return [{"study": s.study, "task": s.task, "method": s.method, "parameter": s.parameter, "target": s.target,
             "points": [{"value": v, "per_seed": list(recs)} for v, recs in s.points]} for s in collection.sweeps]


def sweeps_markdown(collection: Collection) -> str:
    """The Fig. 3 sweeps as tables: per grid value the seeds' BC return (n_exp; also as the
    figure's fraction of G_tar, and of the way from the task's trivial return) or n_tot (n_rol),
    mean and range."""
    out = ["Fig. 3 sweeps (`sweeps.json` holds every record; figures: `figures/sweep-*.png`). \"mean / G_tar\""
           " is the figure's normalisation: for a target at or below zero, the fraction of the way from the"
           " trivial return to G_tar. \"of the way\" is (mean - R_trivial) / (G_tar - R_trivial) with the"
           " R_trivial of the task's shipped expert window (the better of random and centre actions), as"
           " above_paper.md and acp_vs_ap.md normalise BC's start: below 0, BC does worse than doing nothing.", ""]
    for sw in sorted(collection.sweeps, key=lambda s: (s.parameter, s.task)):
        bc = sw.parameter == "n_exp"
        what = "BC return at step 0" if bc else "n_tot (thousands; a missed seed at its budget)"
        base = (shipped_window(sw.task, sw.target) or {}).get("baseline") if bc else None
        out += [f"**{sw.task}, {sw.method.upper()} over {sw.parameter}** (G_tar {sw.target:.4g}"
                + (f", R_trivial {base:.4g}" if base is not None else "") + f"; {what})", "",
                f"| {sw.parameter} | seeds | mean | range |" + (" mean / G_tar | of the way |" if bc else " reached |"),
                "|---:|---:|---:|---:|---:|" + ("---:|" if bc else "")]
        for (value, recs), xs in zip(sw.points, F.sweep_values(sw)):
            if not len(xs):
                continue
            if bc:
                way = "" if base is None else f"{(float(xs.mean()) - base) / (sw.target - base):.2f}"
                last = f"{float(F.normalised_return(xs, sw.task, sw.target).mean()):.2f} | {way}"
            else:
                last = f"{sum(bool(r.get('reached')) for r in recs)}/{len(recs)}"
            out.append(f"| {value:,.0f} | {len(xs)} | {xs.mean():,.4g} | {xs.min():,.4g} to {xs.max():,.4g} | {last} |")
        out.append("")
    return "\n".join(out)


def _provenance(report: ExportReport, storage_url: str | None) -> dict[str, Any]:
    return {
        "storage": report.collection.storage,
        "created": collect_provenance().to_dict(),
        "sources": [
            {"task": r.task, "method": r.method, "study": r.study, "best_trial": r.trial, "numbers_from": r.source,
             "reevaluated": r.reevaluated, "seeds": [s.seed for s in r.per_seed], "params": r.params}
            for r in report.collection.results.values()
        ],
        "sweeps": [s.study for s in report.collection.sweeps],
        "problems": report.problems,
        "files": [str(p) for p in report.files],
    }


def _publish(storage_url: str | None, table: Table, collection: Collection, figs: dict[str, F.Figure],
             problems: list[str]) -> int:
    """The table as a note and the figures as plotly graphs, into the studies they come from."""
    from optuna_dashboard import save_note, save_plotly_graph_object

    storage = open_storage(storage_url, heartbeat=False, create=False)
    note = f"{NOTE_HEADER}\n# acpstudy report\n\n{to_markdown(table)}"
    targets: dict[str, list[str]] = {}
    shared = [s for s in ("reductions", "ablations") if s in figs]
    for (task, _method), r in collection.results.items():
        curves = f"curves-{F._slug(task.split('-v')[0])}"
        targets.setdefault(r.study, []).extend([*([curves] if curves in figs else []), *shared])
    for sweep in collection.sweeps:
        slug = f"sweep-{F._slug(sweep.task.split('-v')[0])}-{F._slug(sweep.parameter)}"
        targets.setdefault(sweep.study, []).extend([slug] if slug in figs else [])
    written = 0
    for name, slugs in sorted(targets.items()):
        try:
            study = optuna.load_study(study_name=name, storage=storage)
            save_note(study, note)
            for slug in dict.fromkeys(slugs):
                save_plotly_graph_object(study, F.to_plotly(figs[slug]), graph_object_id=slug)
                written += 1
        except Exception as exc:  # a study that cannot take the figures must not stop the export
            problems.append(f"study {name}: dashboard figures not written ({type(exc).__name__}: {exc})")
    return written
