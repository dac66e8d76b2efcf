"""Whether the default passes of Table I still hold for today's code (issue 15).

The default passes (studies ``<task>-<method>``, trial 0 of each: the default configuration, seeds
0-2) ran from the first sessions on, at many git revisions; defaults and stages changed since
(the guards, the screened evaluations, the critic's held-out split). Per study, ``study replay
--config-only`` rebuilds the configuration a worker would run today for the trial's parameters
and names every field that differs from the recorded one, and the package versions that do; the
``--replay STUDY`` studies have their first seed run again (``study replay``) and compared with
the record: n_tot, reached, the returns and the whole curve.

    .venv/bin/python benchmarks/drift.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --out benchmarks/results/drift/drift.md --replay InvertedPendulum-v5-acp ...
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable
from pathlib import Path

import optuna
from optuna.trial import TrialState

from acpstudy.provenance import collect_provenance
from acpstudy.records import ABSENT, Change
from acpstudy.storage import open_storage
from acpstudy.study.replay import Replay, replay_trial
from acpstudy.tasks import PAPER_TASKS

METHODS = ("np", "ap", "pirl", "acp")


def default_trial(storage: object, name: str) -> int | None:
    """The study's first COMPLETE trial of the default configuration (a stopped first try is retried
    under a later number), or None."""
    study = optuna.load_study(study_name=name, storage=storage)  # type: ignore[arg-type]
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        if t.user_attrs.get("origin") == "default configuration" and t.user_attrs.get("per_seed"):
            return t.number
    return None


def changes_text(changes: Iterable[Change]) -> str:
    """Changed fields as "`key` recorded → now; ..." (``none`` without any)."""
    return "; ".join(f"`{c.key}` {json.dumps(c.recorded)} → {json.dumps(c.now)}" for c in changes) or "none"


def _changes(r: Replay) -> str:
    return changes_text(r.config_changes)


def _versions(r: Replay) -> tuple[str, str, str]:
    """(the git revision it ran at, the CPU it ran on, the other provenance that differs), from the
    replay's recorded -> now changes (no change: today's)."""
    recorded = {c.key: c.recorded for c in r.version_changes}
    revision = str(recorded.get("git revision", "today's"))
    revision = "not recorded" if revision == ABSENT else revision[:7]
    cpu = str(recorded.get("cpu", "same as today's"))
    cpu = "not recorded" if cpu == ABSENT else cpu
    others = [f"{c.key} {c.recorded} → {c.now}" for c in r.version_changes if c.key not in ("git revision", "cpu")]
    return revision, cpu, "; ".join(others) or "none"


def _outcome(r: Replay) -> str:
    if r.now is None:
        return ""
    rec, now = r.recorded, r.now
    curve = r.curve_difference()
    note = "repeated" if r.repeated else "differs: " + ", ".join(
        [c.key for c in r.outcome_changes()] + ([f"curve from {curve.key}"] if curve else []))
    return (f"seed {r.seed}: n_tot {rec.n_tot:,} → {now.n_tot:,}, final {rec.final_return:.4g} → "
            f"{now.final_return:.4g}; {note}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--storage", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--replay", action="append", default=[], help="a default pass whose first seed runs again")
    ap.add_argument("--cache-dir", type=Path)
    args = ap.parse_args()
    storage = open_storage(args.storage, heartbeat=False, create=False, write=False)
    names = {s.study_name for s in storage.get_all_studies()}
    unknown = sorted(set(args.replay) - names)
    if unknown:
        raise SystemExit(f"drift.py: no study {', '.join(unknown)} in {args.storage}")
    rows, replays = [], []
    for task in PAPER_TASKS:
        for method in METHODS:
            name = f"{task}-{method}"
            number = default_trial(storage, name) if name in names else None
            if number is None:
                continue
            run = name in args.replay
            if run:
                print(f"replaying {name} trial {number} ...", flush=True)
            r = replay_trial(name, args.storage, number, run=run, cache_dir=args.cache_dir)
            revision, cpu, versions = _versions(r)
            rows.append(f"| {name} | {number} | {revision} | {cpu} | {versions} | {_changes(r)} | {_outcome(r)} |")
            replays.append(r.to_dict())
    changed = sum(1 for r in replays if r["config_changes"])
    ran = [r for r in replays if r["repeated"] is not None]
    today = collect_provenance()
    lines = [
        "# Do the default passes hold for today's code?", "",
        f"`benchmarks/drift.py` at {today.git_revision} over `{args.storage}`: per default pass "
        "(study `<task>-<method>`, its default-configuration trial), the git revision it ran at, the CPU it "
        f"ran on where not today's ({today.cpu}: torch's AVX2 and AVX-512 kernels train different "
        "weights from the same seeds), the package versions and torch threads that differ from today's, every "
        "configuration field a worker would run differently today (recorded → now), and for the replayed "
        "studies their first seed run again (`acpstudy study replay`).", "",
        f"**{changed} of {len(replays)} default passes would run a different configuration today; "
        f"{sum(1 for r in ran if r['repeated'])} of {len(ran)} replayed seeds repeated exactly.**", "",
        "| study | trial | ran at | on CPU | versions changed | configuration changed | replay |",
        "|---|---:|---|---|---|---|---|", *rows, "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(json.dumps(replays, indent=1) + "\n")
    print(f"wrote {args.out} ({len(rows)} studies, {changed} with configuration changes)")


if __name__ == "__main__":
    main()
