"""How far one configuration's n_tot moves between seed sets (issue 15, item 4).

A Table I cell is one configuration's mean over 3 seeds; the paper gives one such number per task
and method, from its Optuna search. Every re-evaluation in the storage (``<study>.reeval-t<k>``) runs
a trial's very configuration again on fresh seeds (1000-1002), so each is a measured pair: the
mean on the seeds the trial was chosen on (0-2 for a default pass, 0 alone for a screening
search's trial) and the mean on seeds nobody chose. Per pair:

* ``chosen`` and ``fresh``: the mean n_tot over the seeds, a seed that missed G_tar counted at its
  budget (n_exp + n_rol + the fine-tuning budget, the tables' penalised mean), with the seeds that
  reached;
* ``fresh / chosen``: their ratio; ``seed range``: the smallest and largest n_tot of one seed over
  both sets.

The summary: the median ratio over the pairs of default passes (chosen on all of their seeds, not
picked from a search) and over the pairs of searches' best trials (picked as the best of several
on the seeds shown, so the chosen mean is a minimum: its ratio shows what picking adds).

    .venv/bin/python benchmarks/seed_sets.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/reproduction/seed_sets.md --figure benchmarks/results/reproduction/figures/seed-sets
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import dataclass
from pathlib import Path

import optuna
from optuna.trial import TrialState

from acpstudy.provenance import collect_provenance
from acpstudy.reports.collect import reported_studies
from acpstudy.storage import open_storage
from acpstudy.tasks import task_name

REEVAL = ".reeval-t"


@dataclass(frozen=True)
class Pair:
    task: str
    method: str
    study: str  #: the source study
    trial: int
    searched: bool  #: the source is a search (a trial picked as its best), not a one-trial pass
    chosen: tuple[tuple[float, bool], ...]  #: (n_tot, reached) per seed the trial ran on
    fresh: tuple[tuple[float, bool], ...]  #: the same on the re-evaluation's seeds

    @staticmethod
    def mean(seeds: tuple[tuple[float, bool], ...]) -> float:
        return statistics.fmean(n for n, _ in seeds)

    @property
    def ratio(self) -> float:
        return self.mean(self.fresh) / self.mean(self.chosen)


def _seeds(trial: optuna.trial.FrozenTrial) -> tuple[tuple[float, bool], ...]:
    return tuple((float(s["n_tot"]), bool(s["reached"])) for s in trial.user_attrs.get("per_seed") or ())


def pairs(storage_url: str) -> tuple[list[Pair], list[str]]:
    """Every re-evaluation of the storage's reported studies with a COMPLETE trial, beside the
    trial it re-ran; a re-evaluation not yet run as a line of problems. A source study is a search
    if its finished trials ran more than one configuration (a retry of the same one is not)."""
    problems: list[str] = []
    storage = open_storage(storage_url, heartbeat=False, create=False, write=False)
    specs = reported_studies(storage.get_all_studies(), [])  # what the tables leave out, left out here too
    out = []
    for name, spec in sorted(specs.items()):
        if spec.purpose != "reeval" or REEVAL not in name:
            continue
        source, number = name.rsplit(REEVAL, 1)
        if source not in specs:
            continue
        done = optuna.load_study(study_name=name, storage=storage).get_trials(
            deepcopy=False, states=(TrialState.COMPLETE,))
        trials = optuna.load_study(study_name=source, storage=storage).get_trials(deepcopy=False)
        chosen = next((_seeds(t) for t in trials if t.number == int(number)), ())
        fresh = _seeds(done[0]) if done else ()
        if not chosen or not fresh:
            problems.append(f"study {name}: no finished re-evaluation of {source} trial {number} yet")
            continue
        configurations = {json.dumps(t.params, sort_keys=True) for t in trials  # what the sampler chose
                          if t.state in (TrialState.COMPLETE, TrialState.PRUNED)}
        out.append(Pair(task=task_name(spec.task), method=spec.method, study=source, trial=int(number),
                        searched=len(configurations) > 1, chosen=chosen, fresh=fresh))
    return out, problems


def _cell(seeds: tuple[tuple[float, bool], ...]) -> str:
    return f"{Pair.mean(seeds) / 1000:.1f} ({sum(r for _, r in seeds)}/{len(seeds)})"


def table(found: list[Pair]) -> str:
    lines = ["| task | method | study, trial | chosen | fresh | fresh / chosen | seed range |",
             "|---|---|---|---:|---:|---:|---:|"]
    for p in found:
        steps = [n for n, _ in (*p.chosen, *p.fresh)]
        lines.append(f"| {p.task} | {p.method} | {p.study} t{p.trial}{' (search)' if p.searched else ''} "
                     f"| {_cell(p.chosen)} | {_cell(p.fresh)} | {p.ratio:.2f} "
                     f"| {min(steps) / 1000:.1f}-{max(steps) / 1000:.1f} |")
    summary = []
    for label, of in (("default passes", [p for p in found if not p.searched]),
                      ("searches' best trials", [p for p in found if p.searched])):
        if of:
            ratios = sorted(p.ratio for p in of)
            summary.append(f"* {label} ({len(of)}): fresh / chosen median {statistics.median(ratios):.2f} "
                           f"(from {ratios[0]:.2f} to {ratios[-1]:.2f}); more steps on fresh seeds on "
                           f"{sum(r > 1 for r in ratios)} of {len(of)}")
    return "\n".join([*lines, "", *summary])


def figure(found: list[Pair], out: Path) -> None:
    """Each pair as a point (chosen, fresh), log-log, default passes and searches' bests apart;
    on the diagonal the fresh seeds need as many steps as the chosen ones."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 5.0), dpi=150)
    for searched, colour, label in ((False, "tab:blue", "default pass"), (True, "tab:orange", "search's best")):
        pts = [p for p in found if p.searched is searched]
        ax.scatter([p.mean(p.chosen) / 1000 for p in pts], [p.mean(p.fresh) / 1000 for p in pts], s=30,
                   color=colour, label=f"{label} ({len(pts)})")
    ends = [v / 1000 for p in found for v in (p.mean(p.chosen), p.mean(p.fresh))] or [1.0]
    lo, hi = min(ends) / 1.5, max(ends) * 1.5
    ax.plot([lo, hi], [lo, hi], color="grey", lw=1, ls="--", label="fresh = chosen")
    ax.set(xscale="log", yscale="log", xlim=(lo, hi), ylim=(lo, hi),
           xlabel="mean n_tot on the chosen seeds (k steps)", ylabel="mean n_tot on fresh seeds (k steps)",
           title="One configuration, two seed sets")
    ax.legend(fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"))
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True, help="the Table I storage (sqlite:///... or postgresql://...)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--figure", type=Path, help="also draw fresh against chosen, one point per pair (PNG)")
    args = p.parse_args(argv)
    found, problems = pairs(args.storage)
    source = (f"Read from `{args.storage}` by `benchmarks/seed_sets.py` at git "
              f"{collect_provenance().git_revision}; each trial's configuration, seeds, versions and "
              "revision are in the storage.")
    notes = [f"* {line}" for line in problems]
    text = "\n".join([__doc__.split("\n\n    .venv")[0], "", table(found), "", *notes,
                      *([""] if notes else []), source]) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    if args.figure is not None:
        figure(found, args.figure)


if __name__ == "__main__":
    main()
