"""One setting changed against Table I's default pass, seed for seed (issue 15, item 4).

A *variant* is a default pass run again in its own storage with one setting changed (`study run
... --set NAME=VALUE`), as the study ``<task>-<method>-<suffix>``. On the kind of CPU a default
pass ran on, its seeds repeat exactly (``acpstudy study replay``, ``benchmarks/results/drift/``),
so a seed of the variant differs from the same seed of the default pass by the setting alone. This
script checks that it may say so (the two recorded configurations differ in the changed setting
only, and both ran on the same CPU) and puts per seed the step accounting and the returns of
both side by side, with a figure of their curves.

    .venv/bin/python benchmarks/variant.py --default sqlite:///benchmarks/results/reproduction/studies.db \\
        --variant sqlite:///benchmarks/results/obs_stats/studies.db --suffix obs-running \\
        --out benchmarks/results/obs_stats/variant.md --figure benchmarks/results/obs_stats/curves.png
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from drift import changes_text, default_trial
from optuna.trial import TrialState

from acpstudy.methods import METHODS
from acpstudy.records import Change, SeedCurve, SeedResult, TrialRecord, dict_changes
from acpstudy.storage import StorageError, open_storage


@dataclass(frozen=True)
class Side:
    """One of the two runs of a pair: its study, trial, CPU and per-seed records."""

    study: str
    trial: int
    cpu: str
    seeds: dict[int, SeedResult]
    curves: dict[int, SeedCurve]
    config: dict[str, Any]
    parts: str = ""  #: a variant split over studies: each study and trial

    @property
    def target(self) -> float:
        return float(self.config["task"]["target_return"])


@dataclass(frozen=True)
class Pair:
    """A variant study beside the default pass it changes."""

    base: Side
    variant: Side
    changes: tuple[Change, ...]  #: where the two recorded configurations differ

    @property
    def same_cpu(self) -> bool:
        return self.base.cpu == self.variant.cpu != "not recorded"

    @property
    def seeds(self) -> list[int]:
        return sorted(set(self.base.seeds) & set(self.variant.seeds))


def _side(storage: Any, name: str, trial: int) -> Side:
    t = optuna.load_study(study_name=name, storage=storage).trials[trial]
    record = TrialRecord.from_user_attrs(t.user_attrs)
    return Side(name, trial, str(t.user_attrs.get("provenance", {}).get("cpu") or "not recorded"),
                {int(s.seed): s for s in record.per_seed if s.seed is not None},
                {int(c.seed): c for c in record.curves if c.seed is not None}, dict(t.user_attrs.get("config") or {}))


def _finished_trial(storage: Any, name: str) -> int | None:
    """The study's COMPLETE trial with seeds, else its latest trial with a finished seed, or None."""
    done = [t for t in optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)
            if t.user_attrs.get("per_seed")]
    if not done:
        return None
    return next((t for t in done if t.state is TrialState.COMPLETE), done[-1]).number


def _merge(name: str, parts: list[Side]) -> Side:
    """One variant from the studies it was split over (seeds run by different workers); the first
    part that has a seed gives it. SystemExit if the parts ran different configurations."""
    if any(dict_changes(parts[0].config, p.config) for p in parts[1:]):
        raise SystemExit(f"variant: the studies of {name!r} ran different configurations")
    cpus = sorted({p.cpu for p in parts})
    seeds: dict[int, SeedResult] = {}
    curves: dict[int, SeedCurve] = {}
    for p in parts:
        for k, v in p.seeds.items():
            seeds.setdefault(k, v)
        for k, c in p.curves.items():
            curves.setdefault(k, c)
    label = " + ".join(f"{p.study} t{p.trial}" for p in parts)
    return Side(name, parts[0].trial, cpus[0] if len(cpus) == 1 else "mixed: " + "; ".join(cpus),
                seeds, curves, parts[0].config, label)


def _is_default_pass_name(base: str, config: dict[str, Any]) -> bool:
    """``base`` is ``<task>-<method>`` of the variant's own recorded task (any registered method)."""
    env_id = str(config.get("task", {}).get("env_id", ""))
    return base.startswith(env_id + "-") and base.removeprefix(env_id + "-") in METHODS


def _default_pass(storage: object, name: str) -> int | None:
    """The finished default-pass trial of study ``name`` in ``storage``; None if none (or no study)."""
    try:
        return default_trial(storage, name)
    except KeyError:
        return None


def pairs(default_urls: str | Sequence[str], variant_url: str, suffix: str) -> list[Pair]:
    """Every variant ``<base>-<suffix>`` with a finished seed, beside the default pass of ``<base>``.

    A variant may be split over studies ``<base>-<suffix>`` and ``<base>-<suffix>.<part>`` (say, a
    seed run by another worker: ``--seed-base 1 --seeds 1``). The default pass is looked up in each
    of ``default_urls`` in turn, the first storage that has one wins (Table I's storage beside an
    archive of passes it no longer holds, say). SystemExit if a base study has no default pass."""
    urls = [default_urls] if isinstance(default_urls, str) else list(default_urls)
    try:
        defaults = [open_storage(u, heartbeat=False, create=False, write=False) for u in urls]
        variant = open_storage(variant_url, heartbeat=False, create=False, write=False)
    except StorageError as e:
        raise SystemExit(f"variant: {e}") from None
    groups: dict[str, list[Side]] = {}
    for summary in sorted(optuna.get_all_study_summaries(variant), key=lambda s: s.study_name):
        name = summary.study_name
        key = name if name.endswith("-" + suffix) else name.split(f"-{suffix}.")[0] + "-" + suffix
        if not (name == key or name.startswith(key + ".")) or (trial := _finished_trial(variant, name)) is None:
            continue
        side = _side(variant, name, trial)
        if not _is_default_pass_name(key.removesuffix("-" + suffix), side.config):
            continue  # another suffix that ends in this one: `x-obs-running-nores` is not a `nores` of `x-obs-running`
        groups.setdefault(key, []).append(side)
    out = []
    for key, parts in groups.items():
        var = _merge(key, parts)
        base_name = key.removesuffix("-" + suffix)
        found = next(((storage, trial) for storage in defaults
                      if (trial := _default_pass(storage, base_name)) is not None), None)
        if found is None:
            raise SystemExit(f"variant: {base_name!r} has no finished default pass in {' or '.join(urls)}")
        base = _side(found[0], base_name, found[1])
        out.append(Pair(base, var, tuple(dict_changes(base.config, var.config))))
    return out


def _steps(s: SeedResult) -> str:
    return f"{s.n_tot / 1000:,.1f}k" if s.reached else f"missed (≥{float(s.value or s.n_tot) / 1000:,.1f}k)"


def _best(c: SeedCurve | None) -> str:
    if c is None:
        return "-"
    i = max(range(len(c.mean)), key=lambda k: c.mean[k])
    return f"{c.mean[i]:.4g} ({c.steps[i] / 1000:.0f}k)"


def _first(c: SeedCurve | None) -> str:
    """The first evaluation after fine-tuning began: how much of the pretrained start survived."""
    i = next((k for k, step in enumerate(c.steps) if step > 0), None) if c is not None else None
    return "-" if c is None or i is None else f"{c.mean[i]:.4g} ({int(c.steps[i]):,})"


def _mean_value(side: Side, seeds: list[int]) -> float:
    return math.fsum(float(side.seeds[s].value or side.seeds[s].n_tot) for s in seeds) / len(seeds)


def report(rows: list[Pair], suffix: str) -> str:
    lines = [f"# Variant `{suffix}` against Table I's default pass, seed for seed", "",
             "Generated by `benchmarks/variant.py`. Steps: n_tot where the seed reached G_tar, else the "
             "penalised count (n_exp + n_rol + budget); returns: the pretrained policy's (step 0), the "
             "first evaluation after fine-tuning began (at its step), the best evaluation (at its "
             "fine-tuning step) and the last.", ""]
    for p in rows:
        changes = changes_text(p.changes)
        cpu = (f"both on {p.base.cpu}, so a seed differs by the setting alone" if p.same_cpu else
               f"**not the same CPU** (default pass: {p.base.cpu}; variant: {p.variant.cpu}): "
               "the seeds differ by the machine too")
        seeds = p.seeds
        lines += [f"## {p.variant.study}", "",
                  f"Runs: {p.variant.parts}.",
                  f"Against `{p.base.study}` trial {p.base.trial}. Configuration changes: {changes}. CPU: {cpu}. "
                  f"G_tar {p.base.target:.4g}.", "",
                  "| seed | steps, default | steps, variant | step 0, default | step 0, variant "
                  "| first, default | first, variant | best, default | best, variant | final, default "
                  "| final, variant |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for s in seeds:
            b, v = p.base.seeds[s], p.variant.seeds[s]
            lines.append(f"| {s} | {_steps(b)} | {_steps(v)} | {b.pretrained_return or math.nan:.4g} | "
                         f"{v.pretrained_return or math.nan:.4g} | {_first(p.base.curves.get(s))} | "
                         f"{_first(p.variant.curves.get(s))} | {_best(p.base.curves.get(s))} | "
                         f"{_best(p.variant.curves.get(s))} | {b.final_return:.4g} | {v.final_return:.4g} |")
        if seeds:
            reached = (sum(p.base.seeds[s].reached for s in seeds), sum(p.variant.seeds[s].reached for s in seeds))
            lines += ["", f"Reached on {reached[0]} / {reached[1]} of {len(seeds)} seed(s); penalised mean steps "
                      f"{_mean_value(p.base, seeds) / 1000:,.1f}k / {_mean_value(p.variant, seeds) / 1000:,.1f}k "
                      "(default / variant)."]
            resumed = [f"seed {s} of the {name} at {', '.join(f'{x:,}' for x in side.seeds[s].resumed_at)} steps"
                       for name, side in (("default pass", p.base), ("variant", p.variant))
                       for s in seeds if side.seeds[s].resumed_at]
            if resumed:  # a checkpoint's environments start new episodes: from there the pair is not exact
                lines.append("Resumed from a checkpoint (from there on not the uninterrupted run): "
                             + "; ".join(resumed) + ".")
        lines.append("")
    return "\n".join(lines)


def figure(rows: list[Pair], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = min(3, len(rows))
    nrows = -(-len(rows) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.5 * ncols, 3.4 * nrows), squeeze=False)
    for ax in axes.flat[len(rows):]:
        ax.set_visible(False)
    for ax, p in zip(axes.flat, rows):
        for side, style in ((p.base, "-"), (p.variant, "--")):
            for k, s in enumerate(p.seeds):
                c = side.curves.get(s)
                if c is not None:
                    label = f"{'default' if side is p.base else 'variant'}, seed {s}"
                    ax.plot([x / 1000 for x in c.steps], c.mean, style, color=f"C{k}", lw=1, label=label)
        ax.axhline(p.base.target, color="k", lw=0.8, ls=":")
        ax.set_title(p.variant.study, fontsize=9)
        ax.set_xlabel("fine-tuning steps (k)")
    for row in axes:
        row[0].set_ylabel("evaluation return")
    axes.flat[len(rows) - 1].legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--default", required=True, action="append",
                    help="storage of Table I's default passes; again for another storage to look in "
                         "after it (an archive of passes Table I no longer holds)")
    ap.add_argument("--variant", required=True, help="storage of the variant studies")
    ap.add_argument("--suffix", required=True, help="the variant studies are <task>-<method>-SUFFIX")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--figure", type=Path)
    args = ap.parse_args(argv)
    rows = pairs(args.default, args.variant, args.suffix)
    if not rows:
        raise SystemExit(f"variant: no study named *-{args.suffix} with a finished seed in {args.variant}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report(rows, args.suffix))
    if args.figure is not None:
        figure(rows, args.figure)
    print(f"wrote {args.out}" + (f" and {args.figure}" if args.figure else ""))


if __name__ == "__main__":
    main()
