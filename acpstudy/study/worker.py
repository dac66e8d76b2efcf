"""One worker process: pull trials of a study until it holds enough finished ones.

Heartbeats let workers notice a killed worker's trial, which then becomes FAIL and is re-enqueued
(:mod:`.retry`); SIGINT/SIGTERM mark the running trial FAIL (reason recorded), re-enqueue it and
stop the worker cleanly (:mod:`.signals`). After ``max_failures`` failed trials in a row the
worker stops with :class:`~acpstudy.errors.StudyError`.
"""

from __future__ import annotations

import logging
import os
import platform
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from ..checkpoints import CHECKPOINT_EVERY
from ..errors import StudyError
from ..methods import NP
from ..objectives import Objective
from ..pipelines import default_cache_dir
from ..signals import StopGate, stop_once, stop_signals_ignored
from ..storage import StorageOptions, artifact_store
from ..storage.queries import trial_counts
from .artifacts import ensure_expert, study_artifact_location, study_demonstrations
from .retry import RetryStaleTrial, fail_stale_trials
from .service import load_spec, name_the_objective, open_study_storage
from .spec import make_pruner, make_sampler
from .status import find_study

__all__ = ["INTERRUPTED", "MAX_FAILURES", "WorkerReport", "run_worker"]

log = logging.getLogger(__name__)
#: One line per finished or retried trial: shown by the CLI at its default verbosity.
progress_log = logging.getLogger("acpstudy.progress")

#: Failed trials in a row after which a worker stops (a missing package, a broken setting: every
#: further trial would fail the same way).
MAX_FAILURES = 3

INTERRUPTED = "interrupted (SIGINT/SIGTERM): the worker stopped"


class _NoWaitingTrial(Exception):
    """Another worker took the last waiting trial first."""


class _WorkerStudy(optuna.Study):
    """A study that, when ``only_waiting`` is set, runs a waiting trial or none.

    When the waiting trials alone make up the trials still to run, a worker must not sample a
    new one: it saw a trial waiting, but another worker may pop it first, and Optuna's ``ask``
    would then create one more trial than the study was asked for. Relies on Optuna's
    ``Study._pop_waiting_trial_id`` (optuna is pinned in pyproject.toml).
    """

    only_waiting = False

    def _pop_waiting_trial_id(self) -> int | None:
        trial_id = super()._pop_waiting_trial_id()
        if trial_id is None and self.only_waiting:
            raise _NoWaitingTrial
        return trial_id


def _checkpoint_root(given: str | os.PathLike[str] | None, artifacts: str, cache: Path, study: str) -> Path:
    if given is not None:
        return Path(given)
    if "://" not in artifacts:  # a local (or shared) artifact folder: beside the study's artifacts
        return Path(artifacts) / "checkpoints"
    return cache / "checkpoints" / study


@dataclass(frozen=True)
class WorkerReport:
    trials: int  #: trials this worker ran to an end (any state)
    interrupted: bool


def run_worker(
    study_name: str,
    storage_url: str | None = None,
    *,
    n_trials: int | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    artifacts: str | None = None,
    options: StorageOptions | None = None,
    worker_index: int = 0,
    poll_seconds: float = 2.0,
    max_failures: int | None = MAX_FAILURES,
    sampler_seed: int | None = None,
    checkpoints: str | os.PathLike[str] | None = None,
    checkpoint_every: int = CHECKPOINT_EVERY,
    linger: bool = True,
) -> WorkerReport:
    """Work on the study until it holds ``n_trials`` finished trials (None: the grid size or forever).

    While the last trials run elsewhere the worker waits instead of leaving: if one of them dies,
    its stale trial is failed and re-enqueued and this worker takes it. With ``linger=False`` it
    leaves then (a queue of studies moves on; a dead trial is failed and retried by the next worker
    of the study, whose start looks for stale trials). After ``max_failures``
    trials of this worker failed in a row (None: never) it raises :class:`StudyError`.

    ``sampler_seed`` seeds this worker's sampler (None: drawn from the study name, worker index,
    process id and clock, so that concurrent workers sample apart); every trial records it as its
    ``sampler_seed`` user attribute. Every ``checkpoint_every`` seconds (0: never) the seed in
    flight saves a checkpoint below ``checkpoints`` (default: ``checkpoints/`` in the study's
    artifact folder, or in the cache when that is not a local folder), and a retried trial's seed
    resumes from it (:mod:`acpstudy.checkpoints`). Optuna's own INFO lines are the caller's to silence (the CLI
    does: :func:`acpstudy.cli_args.quiet_optuna`); this worker logs one line per trial itself.
    """
    options = options or StorageOptions()
    storage = open_study_storage(storage_url, heartbeat=True, options=options)
    study = _WorkerStudy(study_name=find_study(storage, study_name, storage_url).study_name, storage=storage)
    spec = load_spec(study)
    target = n_trials if n_trials is not None else spec.grid_size
    if sampler_seed is None:
        sampler_seed = zlib.crc32(f"{study_name}|{worker_index}|{os.getpid()}|{time.time_ns()}".encode()) & 0x7FFFFFFF
    log.info("worker %d: sampler seed %d", worker_index, sampler_seed)
    study.sampler = make_sampler(spec, sampler_seed)
    study.pruner = make_pruner(spec)
    name_the_objective(study)  # studies created before acpstudy named it
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    location = artifacts or study_artifact_location(study, storage_url)
    store = artifact_store(location)
    demos = study_demonstrations(study, cache, store)
    expert = None
    if spec.method != NP and demos is None:
        expert = ensure_expert(study, spec, cache_dir=cache, artifacts=location)

    def upload(trial: optuna.Trial, path: Path) -> str:
        return optuna.artifacts.upload_artifact(artifact_store=store, file_path=str(path), study_or_trial=trial)

    objective = Objective(
        task=spec.task_spec(),
        method=spec.method,
        seeds=spec.seeds,
        budget=spec.budget,
        space=spec.space,
        cache_dir=cache,
        expert=expert,
        demonstrations=demos,
        upload=upload,
        worker=f"{platform.node()}:{os.getpid()}:{worker_index}",
        checkpoints=_checkpoint_root(checkpoints, location, cache, study.study_name) if checkpoint_every else None,
        checkpoint_every=float(checkpoint_every),
        shortfall=spec.shortfall(),
    )
    ran = 0
    current: list[int] = []  # the number of the trial this worker runs (or last ran)
    gate = StopGate()
    failed: list[FrozenTrial] = []  # this worker's failed trials since its last success

    def remember(study: optuna.Study, trial: FrozenTrial) -> None:  # after Optuna told the trial's end
        nonlocal ran
        ran += 1
        _log_trial(worker_index, trial)
        failed[:] = [*failed, trial] if trial.state == TrialState.FAIL else []

    def objective_with_number(trial: optuna.Trial) -> float:
        current[:] = [trial.number]
        try:
            gate.release()  # a stop that came while Optuna popped the trial lands here
        except KeyboardInterrupt:
            trial.set_user_attr("failure", INTERRUPTED)
            raise
        trial.set_user_attr("sampler_seed", sampler_seed)
        try:
            return objective(trial)
        finally:  # a stop inside Optuna's tell left the trial RUNNING (UnboundLocalError): it lands after
            gate.hold()

    with stop_once(gate):
        try:
            while True:
                fail_stale_trials(study)
                counts = trial_counts(study)
                finished = counts[TrialState.COMPLETE] + counts[TrialState.PRUNED]
                if target is not None and finished >= target:
                    break
                busy, waiting = counts[TrialState.RUNNING], counts[TrialState.WAITING]
                if target is not None and finished + busy >= target and waiting == 0:
                    if not linger:
                        progress_log.info("worker %d: the last %d trial(s) of %s run elsewhere; leaving (--no-linger)",
                                          worker_index, busy, study_name)
                        break
                    time.sleep(poll_seconds)  # the last trials run elsewhere; stay in case one dies
                    continue
                study.only_waiting = target is not None and finished + busy + waiting >= target
                gate.hold()
                try:
                    study.optimize(objective_with_number, n_trials=1, catch=(Exception,), callbacks=[remember],
                                   gc_after_trial=True)
                except _NoWaitingTrial:
                    continue  # look again: the study may be complete, or a trial may fail and come back
                finally:
                    gate.release()  # the trial is told (or the objective never ran: the sampler raised)
                if max_failures is not None and len(failed) >= max_failures:
                    last = failed[-1]
                    raise StudyError(
                        f"worker {worker_index}: {len(failed)} trials in a row failed (trials "
                        f"{', '.join(str(t.number) for t in failed)}; last: {last.user_attrs.get('failure', '?')}); "
                        "stopping: fix the cause and run the worker again"
                    )
        except KeyboardInterrupt as exc:
            with stop_signals_ignored():
                _requeue_interrupted(study, storage, current, str(exc) or "SIGINT")
            return WorkerReport(trials=ran, interrupted=True)
    return WorkerReport(trials=ran, interrupted=False)


def _requeue_interrupted(study: optuna.Study, storage: BaseStorage, current: list[int], reason: str) -> None:
    """The trial this worker ran, failed if a stop left it RUNNING, and re-enqueued. Through the
    storage's public API: the study's trials are not loaded (thousands, with their curves).

    A deliberate stop re-enqueues it however often it was stopped before, and is recorded as a
    stop: ``max_retry`` bounds the retries of trials whose workers die (a trial that keeps killing
    them), not the stops of a long run that resumes. Counted against it, the fourth stop of one
    trial left a study of one trial without it, and the next worker sampled another configuration
    in its place; so did one death after three stops, until stops were told apart."""
    if not current:
        return
    study_id = storage.get_study_id_from_name(study.study_name)
    trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, current[0])
    trial = storage.get_trial(trial_id)
    if trial.state == TrialState.RUNNING:  # interrupted outside optimize's own handling
        storage.set_trial_user_attr(trial_id, "failure", f"interrupted by {reason}")
        storage.set_trial_state_values(trial_id, TrialState.FAIL)
        trial = storage.get_trial(trial_id)
    if trial.state == TrialState.FAIL:
        RetryStaleTrial(max_retry=None)(study, trial, reason=f"its worker was stopped by {reason}", stopped=True)


def _log_trial(worker_index: int, trial: FrozenTrial) -> None:
    secs = (
        (trial.datetime_complete - trial.datetime_start).total_seconds()
        if trial.datetime_complete and trial.datetime_start
        else 0.0
    )
    attrs = trial.user_attrs
    reached = f"{attrs.get('n_reached', 0)}/{len(attrs.get('seeds', []))} seeds reached"
    value = f"value {trial.value:,.0f}" if trial.value is not None else attrs.get("failure", "")
    progress_log.info("worker %d: trial %d %s %s (%s) in %.0f s", worker_index, trial.number, trial.state.name, value,
                      reached, secs)
