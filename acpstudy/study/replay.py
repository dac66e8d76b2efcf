"""``study replay``: one seed of a stored trial, run again with today's code, beside its record.

A trial records the configuration it ran (``config``), where it ran (``provenance``: package
versions, git revision, torch threads, CPU) and, per seed, its step counts and evaluation curve. A
replay rebuilds the configuration a worker of the study would run for the trial's parameters
today, names every field where it differs from the recorded one (a default that changed since)
and every part of the provenance that differs, runs the seed and compares what it gives with the
record: the step counts, whether it reached G_tar, the returns, the curve point by point (to the 4
decimals the record keeps). With the recorded configuration, versions and kind of CPU, and a seed
that never resumed from a checkpoint, a seed repeats exactly (one torch thread, every generator
seeded from the run seed). The CPU is part of it: torch's AVX2 and AVX-512 kernels train different
weights from the same seeds (InvertedDoublePendulum's ACP default pass, seed 0: BC's step-0 return
6,062 as recorded on 2026-12-15, on a machine whose CPU was not recorded; 6,792 replayed on an AVX2
machine, at today's revision and at the recorded one alike). Nothing is written to the storage.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..formatting import EvaluationLines, format_table
from ..records import ABSENT, Change, SeedCurve, SeedResult, dict_changes

__all__ = ["Replay", "format_replay", "register_replay", "replay_trial"]

_COMPARED = ("n_exp", "n_rol", "n_fro", "n_fine", "n_tot", "reached", "pretrained_return", "final_return")


def _rounded(value: Any) -> Any:
    return round(value, 4) if isinstance(value, float) and math.isfinite(value) else value


@dataclass(frozen=True)
class Replay:
    """A stored seed beside its replay (``now`` None: the configuration was compared, nothing ran)."""

    study: str
    trial: int
    seed: int
    config_changes: tuple[Change, ...]
    version_changes: tuple[Change, ...]  #: package versions and the git revision, recorded -> now
    recorded: SeedResult
    recorded_curve: SeedCurve | None
    now: SeedResult | None = None
    curve: SeedCurve | None = None

    def outcome_changes(self) -> list[Change]:
        if self.now is None:
            return []
        pairs = ((k, _rounded(getattr(self.recorded, k)), _rounded(getattr(self.now, k))) for k in _COMPARED)
        return [c for k, a, b in pairs for c in dict_changes(a, b, k)]

    def curve_difference(self) -> Change | None:
        """The first evaluation where the two curves differ (its step as the key), or None."""
        if self.curve is None or self.recorded_curve is None:
            return None
        old, new = self.recorded_curve.to_dict(), self.curve.to_dict()
        for i, (s, a, t, b) in enumerate(zip(old["steps"], old["mean"], new["steps"], new["mean"])):
            if s != t or a != b:
                return Change(f"evaluation {i} (steps {s:,} / {t:,})", a, b)
        if len(old["steps"]) != len(new["steps"]):
            return Change("evaluations", len(old["steps"]), len(new["steps"]))
        return None

    @property
    def repeated(self) -> bool:
        """The run gave what the record holds: every compared count and return, and the curve."""
        return self.now is not None and not self.outcome_changes() and self.curve_difference() is None

    def to_dict(self) -> dict[str, Any]:
        def rows(changes: Any) -> list[dict[str, Any]]:
            return [{"key": c.key, "recorded": c.recorded, "now": c.now} for c in changes]

        curve = self.curve_difference()
        return {
            "study": self.study, "trial": self.trial, "seed": self.seed,
            "config_changes": rows(self.config_changes), "version_changes": rows(self.version_changes),
            "recorded": self.recorded.to_dict(), "now": None if self.now is None else self.now.to_dict(),
            "outcome_changes": rows(self.outcome_changes()), "curve_difference": rows([curve] if curve else []),
            "repeated": None if self.now is None else self.repeated,
        }


def replay_trial(name: str, storage_url: str | None, number: int, *, seed: int | None = None,
                 run: bool = True, cache_dir: Path | None = None, progress: bool = False) -> Replay:
    """Trial ``number`` of study ``name``, its ``seed`` (default: its first finished one) run again."""
    from ..objectives.objective import Objective, seed_curve, seed_result
    from ..pipelines import default_cache_dir, run_pipeline
    from .service import load_study

    study, spec = load_study(name, storage_url, write=False)
    try:
        trial_id = study._storage.get_trial_id_from_study_id_trial_number(study._study_id, number)
    except KeyError:
        raise ConfigError(f"study {study.study_name!r} has no trial {number}") from None
    attrs = study._storage.get_trial(trial_id).user_attrs
    records = {int(s["seed"]): s for s in attrs.get("per_seed") or () if s.get("seed") is not None}
    if not records or "params" not in attrs:
        raise ConfigError(f"trial {number} of study {study.study_name!r} has no finished seed to replay")
    if seed is None:  # the first of the trial's seeds that finished
        seed = next(s for s in [int(s) for s in attrs.get("seeds") or ()] + sorted(records) if s in records)
    if seed not in records:
        raise ConfigError(f"trial {number} of study {study.study_name!r} has no finished seed {seed} "
                          f"(its finished seeds: {', '.join(map(str, sorted(records)))})")
    cache = cache_dir if cache_dir is not None else default_cache_dir()
    objective = Objective(task=spec.task_spec(), method=spec.method, seeds=spec.seeds, budget=spec.budget,
                          space=spec.space, cache_dir=cache, shortfall=spec.shortfall())
    config = objective.config_for(dict(attrs["params"]), seed)
    described = {k: v for k, v in config.to_dict().items() if k != "seed"}
    versions = _provenance_changes(attrs.get("provenance") or {})
    curves = {int(c["seed"]): c for c in attrs.get("curves") or () if c.get("seed") is not None}
    replay = Replay(study.study_name, number, seed, tuple(dict_changes(attrs.get("config", {}), described)),
                    tuple(versions), SeedResult.from_dict(records[seed]),
                    SeedCurve.from_dict(curves[seed]) if seed in curves else None)
    if not run:
        return replay
    expert, demos = _inputs(study, spec, storage_url, cache, progress)
    result = run_pipeline(config, cache_dir=cache, expert=expert, demonstrations=demos, progress=progress,
                          # without bars, a stderr line per evaluation (at most one per 10 s)
                          reporter=None if progress else EvaluationLines(config.task.target_return))
    return dataclasses.replace(replay, now=seed_result(result, spec.budget, spec.shortfall()), curve=seed_curve(result))


def _provenance_changes(recorded: dict[str, Any]) -> list[Change]:
    """Package versions, git revision, torch threads and CPU, recorded -> now. The CPU matters: torch's
    kernels (AVX2 or AVX-512) give different trained weights at the same revision and seeds."""
    from ..provenance import collect_provenance

    now = collect_provenance()
    changes = dict_changes(recorded.get("versions", {}), now.versions)
    for key, value in (("git_revision", now.git_revision), ("torch_threads", now.torch_threads), ("cpu", now.cpu)):
        changes += dict_changes(recorded.get(key, ABSENT), value, key.replace("_", " "))
    return changes


def _inputs(study: Any, spec: Any, storage_url: str | None, cache: Path, progress: bool) -> tuple[Any, Any]:
    """The study's expert or own demonstrations, as its workers get them."""
    from ..methods import NP
    from ..storage import artifact_store
    from .artifacts import ensure_expert, study_artifact_location, study_demonstrations

    location = study_artifact_location(study, storage_url)
    demos = study_demonstrations(study, cache, artifact_store(location))
    if spec.method == NP or demos is not None:
        return None, demos
    return ensure_expert(study, spec, cache_dir=cache, artifacts=location, progress=progress), None


def _changes(title: str, changes: tuple[Change, ...] | list[Change]) -> str:
    if not changes:
        return f"{title}: as recorded"
    lines = [f"{title}: {len(changes)} difference(s)"]
    lines += [f"  {c.key}: {_show(c.recorded)} recorded, {_show(c.now)} now" for c in changes]
    return "\n".join(lines)


def _show(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def format_replay(r: Replay) -> str:
    lines = [f"{r.study} trial {r.trial}, seed {r.seed}", _changes("configuration", r.config_changes),
             _changes("versions", r.version_changes)]
    if r.recorded.resumed_at:
        steps = ", ".join(f"{s:,}" for s in r.recorded.resumed_at)
        lines.append(f"the recorded seed resumed from checkpoints at {steps} fine-tuning steps")
    if r.now is None:
        return "\n".join(lines)
    now = r.now
    lines += ["", format_table(("", "recorded", "now"),
                               [(k, _rounded(getattr(r.recorded, k)), _rounded(getattr(now, k))) for k in _COMPARED])]
    curve = r.curve_difference()
    if r.recorded_curve is None:
        lines.append("curve: none recorded")
    elif curve is None:
        lines.append(f"curve: {len(r.recorded_curve.steps)} evaluations, as recorded")
    else:
        lines.append(f"curve: differs first at {curve.key}: {curve.recorded} recorded, {curve.now} now")
    changed = [c.key for c in r.outcome_changes()] + (["curve"] if curve else [])
    lines.append("repeated: yes" if r.repeated else f"repeated: no ({', '.join(changed)})")
    return "\n".join(lines)


def _cmd_replay(args: Any) -> int:
    r = replay_trial(args.study, args.storage, args.trial, seed=args.seed, run=not args.config_only,
                     cache_dir=args.cache_dir, progress=sys.stderr.isatty())
    print(json.dumps(r.to_dict(), indent=2) if args.json else format_replay(r))
    differs = bool(r.config_changes) if args.config_only else not r.repeated
    return 1 if args.check and differs else 0


def register_replay(ssub: Any) -> None:
    p = ssub.add_parser("replay", help="run one seed of a stored trial again and compare it with its record")
    p.add_argument("--study", required=True)
    p.add_argument("--trial", type=int, required=True, help="the trial's number")
    p.add_argument("--seed", type=int, help="which of its finished seeds (default: the first)")
    p.add_argument("--config-only", action="store_true",
                   help="compare the configuration and versions only; run nothing")
    p.add_argument("--check", action="store_true",
                   help="exit 1 unless the seed repeated (with --config-only: unless the configuration is as recorded)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.add_argument("--cache-dir", type=Path, help="expert and BC cache (default: $ACPSTUDY_CACHE or ~/.cache/acpstudy)")
    p.add_argument("--storage", help="storage URL (default: sqlite:///acpstudy.db)")
    p.set_defaults(handler=_cmd_replay)
