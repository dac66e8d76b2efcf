"""Re-run each tuning study's best trial on fresh seeds (the studies :mod:`.collect` prefers).

A re-evaluation is a study of its own, ``<study>.reeval-t<trial>`` (:func:`.collect.reeval_name`),
whose one trial has every parameter fixed to the best trial's values (:func:`.collect.reeval_spec`).
Several processes may re-evaluate one storage at once (``benchmarks/table1.sh`` on both cores): each
claims a study before it starts its worker and starts first the studies nobody claimed or runs, so
that two of them work on two studies instead of one waiting on the other's trial.
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

import optuna
from optuna.trial import TrialState

from ..errors import ConfigError
from ..methods import METHODS
from ..storage import StorageOptions, open_storage
from ..storage.queries import best_trial, trial_counts
from ..study.names import EXPERT_ATTR, SPEC_ATTR
from .collect import REEVAL_SEEDS, reeval_name, reeval_spec, reported_studies

__all__ = ["claim", "next_pending", "plan_reevaluations", "reevaluate"]


CLAIM_ATTR = "acpstudy.reeval_claim"  #: {"by": host:pid, "at": unix time}: a process launched its worker
CLAIM_SECONDS = 120.0  #: a claim this old whose worker never asked for the trial is void (it died)


def next_pending(storage_url: str | None, queue: list[str], now: float | None = None) -> tuple[int, str]:
    """(index in ``queue``, what to do with it): ``"start"`` its worker, ``"done"`` (finished
    elsewhere since it was planned: drop it), or ``"wait"`` (index -1: nothing to start yet).

    First a study nobody runs; then one whose trial another process runs (its worker waits on
    that trial, or retries it if that process died: heartbeats); never one another process has
    claimed whose worker has not asked for the trial yet (a worker takes seconds to start): two
    workers asking at once would both get one, and the study two trials of the same seeds.
    """
    now = time.time() if now is None else now
    storage = open_storage(storage_url, heartbeat=False, create=False, write=False)
    busy = None
    for i, name in enumerate(queue):
        study = optuna.load_study(study_name=name, storage=storage)
        counts = trial_counts(study)
        if counts[TrialState.COMPLETE] or counts[TrialState.PRUNED]:
            return i, "done"
        if counts[TrialState.RUNNING]:
            busy = i if busy is None else busy
            continue
        claim = study.user_attrs.get(CLAIM_ATTR)
        if not isinstance(claim, dict) or now - float(claim.get("at", 0)) > CLAIM_SECONDS:
            return i, "start"
    return (busy, "start") if busy is not None else (-1, "wait")


def claim(storage_url: str | None, name: str, settle: float = 1.0) -> bool:
    """Mark ``name`` as started by this process (:func:`next_pending` of others then skips it);
    False if another process claimed it at the same moment.

    Two queues plan the same studies in lockstep, so both may find a study unclaimed in the same
    second: each writes its claim, waits ``settle`` seconds and reads it back, and only the one
    whose claim is still there (the last writer) starts it.
    """
    storage = open_storage(storage_url, heartbeat=False, create=False)
    study = optuna.load_study(study_name=name, storage=storage)
    me = f"{socket.gethostname()}:{os.getpid()}"
    study.set_user_attr(CLAIM_ATTR, {"by": me, "at": time.time()})
    time.sleep(settle)
    kept = study.user_attrs.get(CLAIM_ATTR)
    return isinstance(kept, dict) and kept.get("by") == me


def plan_reevaluations(storage_url: str | None, seeds: Iterable[int] = REEVAL_SEEDS,
                       methods: Iterable[str] = tuple(METHODS),
                       tasks: Iterable[str] | None = None) -> list[str]:
    """Create (or find) the re-evaluation study of each tuning study's best trial (of ``tasks``
    only, if given).

    Returns the names of those that still lack a finished trial.
    """
    from ..study.artifacts import study_artifact_location
    from ..study.service import create_study
    from ..study.spec import StudySpec

    storage = open_storage(storage_url, heartbeat=False, create=False)
    names = {s.study_name: s for s in storage.get_all_studies()}
    # only what the tables report: not a superseded study, nor one at a G_tar its task has since
    # left (2026-12-23: Pusher's superseded *-nofloor studies were re-run for nothing, today's task
    # defaults making them the default pass again, and its study at the old target -28.6 was
    # planned, its worker failing for an expert no longer shipped)
    reported = reported_studies(names.values(), [])
    seeds = tuple(seeds)
    wanted_methods, wanted_tasks = set(methods), None if tasks is None else set(tasks)
    pending = []
    for name, summary in sorted(names.items()):
        raw = summary.user_attrs.get(SPEC_ATTR)
        if raw is None or name not in reported:
            continue
        try:
            spec = StudySpec.from_dict(raw)
        except (ConfigError, KeyError, TypeError, ValueError):
            continue  # collect() reports it
        if spec.purpose != "tune" or spec.method not in wanted_methods:
            continue
        if wanted_tasks is not None and spec.task not in wanted_tasks:
            continue
        study = optuna.load_study(study_name=name, storage=storage)
        best = best_trial(study)
        if best is None:
            continue
        rname = reeval_name(name, best.number)
        if rname not in names:
            # another process planning the same storage may create it at the same moment: then
            # create_study resumes that one, and the attributes below are the same values
            rstudy, _ = create_study(rname, reeval_spec(spec, best, seeds), storage_url=storage_url,
                                     artifacts=study_artifact_location(study, storage_url), build_expert=False)
            rstudy.set_user_attr("acpstudy.reeval_of", {"study": name, "trial": best.number, "value": best.value})
            for attr in (EXPERT_ATTR, "acpstudy.demonstrations"):
                if attr in study.user_attrs:
                    rstudy.set_user_attr(attr, study.user_attrs[attr])  # the same expert, no rebuild
        else:
            rstudy = optuna.load_study(study_name=rname, storage=storage)
        if best_trial(rstudy) is None:
            pending.append(rname)
    return pending


def reevaluate(storage_url: str | None, *, seeds: Iterable[int] = REEVAL_SEEDS, workers: int = 1,
               cache_dir: Path | None = None, progress: bool = True,
               tasks: Iterable[str] | None = None, methods: Iterable[str] | None = None,
               checkpoints: str | None = None) -> list[str]:
    """Re-run every tuning study's best trial on fresh seeds, ``workers`` studies at a time
    (of ``tasks`` and ``methods`` only, if given).

    ``checkpoints``: the workers' mid-seed checkpoint folder (default: ``checkpoints/`` in the
    artifact folder the study recorded, which may be another machine's path, so that a stopped
    seed there restarts from its first step on this one).

    Each pending re-evaluation runs as one ``acpstudy worker`` process (torch on one thread).
    Returns the problems (worker failures) as lines.
    """
    from ..study.spawn import worker_command

    pending = plan_reevaluations(storage_url, seeds, tasks=tasks,
                                 **({} if methods is None else {"methods": methods}))
    problems: list[str] = []
    if not pending:
        return problems
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(pending), desc="re-evaluating best trials", unit="study")
    queue = list(pending)
    running: list[tuple[str, subprocess.Popen[bytes]]] = []
    try:
        while queue or running:
            while queue and len(running) < workers:
                index, action = next_pending(storage_url, queue)
                if action == "wait":  # every one left was just started elsewhere
                    break
                name = queue[index]
                if action == "start" and not claim(storage_url, name):
                    continue  # claimed by another process in the same second: next_pending skips it now
                queue.pop(index)
                if action == "done":
                    if bar is not None:
                        bar.update(1)
                    continue
                cmd = worker_command(name, storage_url, n_trials=1, cache_dir=cache_dir, artifacts=None, worker_index=0,
                                     options=StorageOptions(), checkpoints=checkpoints)
                running.append((name, subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)))
            time.sleep(0.5 if running else 5.0)
            for name, proc in [r for r in running if r[1].poll() is not None]:
                running.remove((name, proc))
                if proc.returncode != 0:
                    problems.append(f"re-evaluation {name}: worker exited with {proc.returncode}")
                if bar is not None:
                    bar.update(1)
    except KeyboardInterrupt:
        for _, p in running:
            p.terminate()
        raise
    finally:
        if bar is not None:
            bar.close()
    return problems

