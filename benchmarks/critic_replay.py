"""The critic's pretraining data per task, replayed from Table I's ACP default passes (issue 15, items 4-5).

Every ACP seed stores its critic's held-out explained variance, and from 68a1691 on also the number
of rollout states that were its targets (``critic_targets``) and the rollout episodes they came from
(``critic_episodes``). Table I's default passes ran before that. This script re-runs each task's
ACP default pass (study ``<task>-acp``, its best COMPLETE trial, every parameter fixed to the
trial's values by :func:`acpstudy.reports.collect.reeval_spec`, on the trial's own seeds, with the
study's expert) through its pretraining stages, cutting fine-tuning at ``--budget`` steps (default
2,048: the stages before fine-tuning do not depend on it). Each replay is a study of the replay
storage, ``<study>.replay-t<N>``, run by one ``acpstudy worker``; a stopped run resumes from that
storage.

Per task it reports n_rol, T_ext - T (a state of a cut episode is a target only if that many
recorded steps follow it), the targets and their episodes per seed (with one episode the critic's
held-out set is that episode's own last part in time), the replay's held-out EV against the one the
default pass recorded (equal to four digits where the stages replayed exactly; where code changed
in between they may not be), and ACP's reached count in the default pass.

    .venv/bin/python benchmarks/critic_replay.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        --replay sqlite:///benchmarks/results/critic_replay/studies.db --run \\
        --out benchmarks/results/critic_replay/critic_replay.md
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import statistics
import subprocess
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import optuna

from acpstudy.provenance import collect_provenance
from acpstudy.reports.collect import reeval_spec
from acpstudy.storage import open_storage
from acpstudy.storage.queries import best_trial
from acpstudy.study.names import EXPERT_ATTR, SPEC_ATTR
from acpstudy.study.spec import StudySpec
from acpstudy.tasks import PAPER_TASKS, get_task

BUDGET = 2048


@dataclass(frozen=True)
class Replay:
    task: str
    source: str  #: study and trial replayed
    n_rol: float
    tail: int | None  #: T_ext - T
    recorded_ev: tuple[float | None, ...]  #: the default pass's, per seed
    ev: tuple[float | None, ...]  #: the replay's, per seed
    targets: tuple[int | None, ...]
    episodes: tuple[int | None, ...]
    reached: int
    seeds: int

    @property
    def exact(self) -> bool:
        """Every seed's EV as recorded (to the four digits stored), or none on both (no targets)."""
        return all(a == b if a is None or b is None else abs(a - b) < 5e-5 for a, b in zip(self.recorded_ev, self.ev))


def replay_name(source: str, trial: int) -> str:
    return f"{source}.replay-t{trial}"


def plan(storage: str, replay: str, tasks: Iterable[str], budget: int = BUDGET) -> list[tuple[str, str, int]]:
    """(task, source study, trial) of each task's ACP default pass, its replay study created in
    ``replay`` (or found there), with the source study's expert and artifact store."""
    from acpstudy.study.artifacts import study_artifact_location
    from acpstudy.study.service import create_study

    source_storage = open_storage(storage, heartbeat=False, create=False, write=False)
    names = {s.study_name for s in source_storage.get_all_studies()}
    out = []
    for task in tasks:
        source = f"{task}-acp"
        if source not in names:
            continue
        study = optuna.load_study(study_name=source, storage=source_storage)
        best = best_trial(study)
        if best is None:
            continue
        spec = StudySpec.from_dict(study.user_attrs[SPEC_ATTR])
        spec = dataclasses.replace(reeval_spec(spec, best, best.user_attrs.get("seeds") or spec.seeds), budget=budget)
        rstudy, created = create_study(replay_name(source, best.number), spec, storage_url=replay, build_expert=False,
                                       artifacts=study_artifact_location(study, storage))
        if created:
            rstudy.set_user_attr("acpstudy.replay_of", {"storage": storage, "study": source, "trial": best.number})
            for attr in (EXPERT_ATTR, "acpstudy.demonstrations"):
                if attr in study.user_attrs:
                    rstudy.set_user_attr(attr, study.user_attrs[attr])  # the same expert, no rebuild
        out.append((task, source, best.number))
    return out


def run(replay: str, name: str, cache_dir: Path | None = None) -> None:
    """The replay's one trial, by an ``acpstudy worker`` with torch on one thread (a no-op once done)."""
    from acpstudy.storage import StorageOptions
    from acpstudy.study.spawn import worker_command

    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    cmd = worker_command(name, replay, n_trials=1, cache_dir=cache_dir, artifacts=None, worker_index=0,
                         options=StorageOptions())
    subprocess.run(cmd, env=env, check=True)


def _seeds(trial: optuna.trial.FrozenTrial, key: str) -> tuple:
    return tuple(s.get(key) for s in trial.user_attrs.get("per_seed", []))


def result(storage: str, replay: str, task: str, source: str, trial: int) -> Replay | None:
    """The replay beside the default pass, or None while the replay has no finished trial."""
    done = best_trial(optuna.load_study(study_name=replay_name(source, trial), storage=replay))
    if done is None:
        return None
    recorded = optuna.load_study(study_name=source, storage=storage).trials[trial]
    t_ext = next((s.get("t_ext") for s in done.user_attrs["per_seed"] if s.get("t_ext")), None)
    seeds = recorded.user_attrs.get("per_seed", [])
    return Replay(task=get_task(task).name, source=f"{source} t{trial}", n_rol=max(s["n_rol"] for s in seeds),
                  tail=None if t_ext is None else t_ext - get_task(task).time_limit,
                  recorded_ev=_seeds(recorded, "critic_heldout_ev"), ev=_seeds(done, "critic_heldout_ev"),
                  targets=_seeds(done, "critic_targets"), episodes=_seeds(done, "critic_episodes"),
                  reached=sum(bool(s["reached"]) for s in seeds), seeds=len(seeds))


def replayed_episodes(replay: str) -> dict[str, tuple[str, tuple[int | None, ...]]]:
    """Per task name, the run replayed (``"<study> t<N>"``) and its seeds' critic episodes, read
    from the replays' storage alone; a task without a finished replay is absent."""
    storage = open_storage(replay, heartbeat=False, create=False, write=False)
    out = {}
    for summary in storage.get_all_studies():
        match = re.fullmatch(r"(.+)-acp\.replay-t(\d+)", summary.study_name)
        if match is None:
            continue
        done = best_trial(optuna.load_study(study_name=summary.study_name, storage=storage))
        if done is not None:
            out[get_task(match[1]).name] = (f"{match[1]}-acp t{match[2]}", _seeds(done, "critic_episodes"))
    return out


def _list(xs: tuple, fmt: str = "") -> str:
    return " / ".join("-" if x is None else format(x, fmt) for x in xs)


def table(rows: list[Replay]) -> str:
    lines = ["| task | default pass | ACP reached | n_rol | T_ext - T | targets | their episodes "
             "| held-out EV (replay) | as recorded |",
             "|---|---|---:|---:|---:|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.task} | {r.source} | {r.reached}/{r.seeds} | {r.n_rol:,.0f} | "
                     f"{'' if r.tail is None else f'{r.tail:,}'} | {_list(r.targets, ',')} | {_list(r.episodes)} | "
                     f"{_list(r.ev, '.2f')} | {'yes' if r.exact else 'no: ' + _list(r.recorded_ev, '.2f')} |")
    one = [r.task for r in rows if any(e == 1 for e in r.episodes)]
    none = [r.task for r in rows if any(t == 0 for t in r.targets)]
    notes = [f"* One episode on some seed (held out: its own tail): {', '.join(one) or 'none'}.",
             f"* No target on some seed (the critic stayed untrained): {', '.join(none) or 'none'}.",
             by_episodes(rows)]
    return "\n".join([*lines, "", *notes]) + "\n"


def by_episodes(rows: list[Replay], few: int = 2) -> str:
    """The held-out EV's median over the seeds whose targets came from ``few`` episodes or fewer,
    and over those with more (seeds with an EV only)."""
    pairs = [(e, v) for r in rows for e, v in zip(r.episodes, r.ev) if e and v is not None]
    parts = []
    for label, keep in ((f"1-{few} episodes", lambda e: e <= few), (f"more than {few}", lambda e: e > few)):
        evs = [v for e, v in pairs if keep(e)]
        parts.append(f"{label}: median {statistics.median(evs):.2f} over {len(evs)} seed(s)" if evs
                     else f"{label}: no seed")
    return "* The critic's held-out EV by its targets' episodes, " + "; ".join(parts) + "."


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True, help="the Table I storage (read only)")
    p.add_argument("--replay", required=True, help="the replays' storage (created if missing)")
    p.add_argument("--task", action="append", dest="tasks", help="only this task (repeatable; default: the paper's)")
    p.add_argument("--budget", type=int, default=BUDGET, help="fine-tuning steps of each replay (default 2048)")
    p.add_argument("--run", action="store_true", help="run the replays not yet done (else report only)")
    p.add_argument("--cache-dir", type=Path, help="expert cache (default: $ACPSTUDY_CACHE or ~/.cache/acpstudy)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    planned = plan(args.storage, args.replay, args.tasks or PAPER_TASKS, args.budget)
    rows, waiting = [], []
    for task, source, trial in planned:
        if args.run:
            print(f"== {task}: replaying {source} trial {trial}", flush=True)
            run(args.replay, replay_name(source, trial), args.cache_dir)
        row = result(args.storage, args.replay, task, source, trial)
        if row is None:
            waiting.append(get_task(task).name)
        else:
            rows.append(row)
    text = "\n".join([
        __doc__.split("\n\n")[0], "", table(rows),
        *([f"Not replayed yet: {', '.join(waiting)}.", ""] if waiting else []),
        f"Replays in `{args.replay}` of `{args.storage}`, written by `benchmarks/critic_replay.py` at git "
        f"{collect_provenance().git_revision}; each trial's configuration, seeds and versions are in the storages.",
    ]) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
