"""Create, resume, work on and inspect studies.

* :func:`create_study` validates everything first and only then touches the storage: a bad
  sampler, pruner, bound, an existing study of another task, method or direction, or an existing
  study with other settings writes nothing (``update=True`` changes its sampler and pruner). For
  pretraining methods it builds the study's expert once and stores it as a study artifact, so
  every worker on every machine uses the same expert.
* :func:`run_worker` is one worker process: it pulls trials until the study holds the requested
  number of finished (COMPLETE or PRUNED) trials, and stops with an error after
  ``max_failures`` failed trials in a row. Heartbeats let workers notice a killed worker's
  trial, which then becomes FAIL and is re-enqueued; SIGINT/SIGTERM mark the running trial FAIL
  (reason recorded), re-enqueue it and stop the worker cleanly.
* :func:`run_workers` spawns N local worker processes (``acpstudy worker``) and shows progress.
* :func:`study_status` reads trials by state, the best trial and time per trial, without
  loading the trials (:mod:`acpstudy.storage.queries`).

Progress (one line per finished trial, per retried trial, and from :func:`run_workers` without a
terminal) goes to the ``acpstudy.progress`` logger, which the CLI shows at its default verbosity.
"""

from __future__ import annotations

import contextlib
import logging
import os
import platform
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from filelock import FileLock
from optuna.trial import FrozenTrial, TrialState

from ..data import Trajectories, load_trajectories
from ..demonstrations import load_demonstrations
from ..errors import ConfigError, StudyError
from ..experts import Expert, get_expert, load_expert
from ..methods import NP
from ..minari_datasets import is_minari
from ..objectives import RESULT_ATTRS, Objective
from ..pipelines import default_cache_dir
from ..provenance import collect_provenance
from ..storage import (
    ARTIFACTS_ATTR,
    StorageOptions,
    artifact_store,
    default_artifact_location,
    open_storage,
    record_artifact_location,
    resolve_artifact_location,
)
from ..storage.queries import trial_counts
from .spec import DEMOS_ATTR, EXPERT_ATTR, METRIC_NAMES, SPEC_ATTR, UPDATABLE, StudySpec, make_pruner, make_sampler
from .status import StudyStatus, find_study, list_studies, study_status

__all__ = [
    "StudyStatus",
    "WorkerReport",
    "create_study",
    "ensure_expert",
    "list_studies",
    "load_spec",
    "load_study",
    "run_worker",
    "run_workers",
    "study_status",
    "worker_command",
]

log = logging.getLogger(__name__)
#: One line per finished or retried trial and the progress of ``study run``: shown by the CLI
#: at its default verbosity, with or without a terminal.
progress_log = logging.getLogger("acpstudy.progress")

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
#: Failed trials in a row after which a worker stops (a missing package, a broken setting: every
#: further trial would fail the same way).
MAX_FAILURES = 3


def _study_names(storage: Any) -> list[str]:
    return [s.study_name for s in storage.get_all_studies()]


def load_spec(study: optuna.Study) -> StudySpec:
    raw = study.user_attrs.get(SPEC_ATTR)
    if raw is None:
        raise ConfigError(f"study {study.study_name!r} was not created by acpstudy (no {SPEC_ATTR} attribute)")
    return StudySpec.from_dict(raw)


def load_study(
    name: str,
    storage_url: str | None,
    *,
    heartbeat: bool = False,
    options: StorageOptions | None = None,
    write: bool | None = None,
) -> tuple[optuna.Study, StudySpec]:
    """The study and its spec; ``write`` (default: with ``heartbeat``, i.e. for a worker) refuses
    a read-only storage file up front."""
    options = options or StorageOptions()
    retry = RetryStaleTrial(max_retry=options.max_retry, grace_period=options.grace_period) if heartbeat else None
    storage = open_storage(storage_url, heartbeat=heartbeat, options=options, create=False,
                           write=heartbeat if write is None else write, stale_trial_callback=retry)
    study = find_study(storage, name, storage_url)
    return study, load_spec(study)


def create_study(
    name: str,
    spec: StudySpec,
    *,
    storage_url: str | None = None,
    artifacts: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    build_expert: bool = True,
    expert_file: str | os.PathLike[str] | None = None,
    demos_file: str | os.PathLike[str] | None = None,
    progress: bool = False,
    update: bool = False,
) -> tuple[optuna.Study, bool]:
    """Create the study, or resume it if one of the same definition exists.

    Returns the study and whether it was created. Everything that can be checked without the
    storage is checked first; then the storage is opened and an existing study compared: one of
    another task, method or direction, or with other settings (seeds, budget, space, ...), is
    refused with the differences named. ``update=True`` lets the sampler and pruner (and their
    options) change — they steer the search but do not change what a trial's value means; the
    rest would make the existing trials incomparable with new ones.
    """
    task = spec.task_spec()  # unknown task, missing target: raise before any write
    demos = load_demonstrations(demos_file, task) if demos_file else None
    expert = load_expert(expert_file, task) if expert_file else None
    storage = open_storage(storage_url, heartbeat=False)
    if name in _study_names(storage):
        study = optuna.load_study(study_name=name, storage=storage)
        direction = study.direction.name.lower()
        if direction != spec.direction:
            raise ConfigError(f"study {name!r} exists with direction {direction}, not {spec.direction}: "
                              "choose another --study name")
        existing = study.user_attrs.get(SPEC_ATTR)
        if existing is None:
            raise ConfigError(f"study {name!r} exists but was not created by acpstudy")
        old = StudySpec.from_dict(existing)
        if old.identity() != spec.identity():
            raise ConfigError(
                f"study {name!r} exists for task {old.task}, method {old.method}, direction {old.direction}; "
                f"not {spec.task}, {spec.method}, {spec.direction}: choose another --study name"
            )
        changes = old.differences(spec)
        if changes:
            frozen = list(dict.fromkeys(field for field, _ in changes if field not in UPDATABLE))
            if frozen or not update:
                advice = (f"{', '.join(frozen)} cannot change once trials ran: give the study's own or another "
                          "--study name" if frozen else "pass --update to change them")
                raise ConfigError(f"study {name!r} exists with other settings: {'; '.join(c for _, c in changes)} "
                                  f"({advice})")
            study.set_user_attr(SPEC_ATTR, spec.to_dict())
            log.warning("study %s updated: %s", name, "; ".join(c for _, c in changes))
        else:
            log.info("study %s exists: resuming it", name)
        return study, False
    location = record_artifact_location(artifacts or default_artifact_location(storage_url))
    study = optuna.create_study(study_name=name, storage=storage, direction="minimize")
    study.set_user_attr(SPEC_ATTR, spec.to_dict())
    study.set_user_attr("acpstudy.created", collect_provenance().to_dict())
    study.set_user_attr("acpstudy.task", task.to_dict())
    study.set_user_attr(ARTIFACTS_ATTR, location)
    _name_the_objective(study)
    if spec.default_trial and spec.sampler != "grid" and spec.space.dimensions:
        # a search starts from what is known to work: the defaults are trial 0
        study.enqueue_trial(spec.default_point(), user_attrs={"origin": "default configuration"})
    store = artifact_store(location)
    if demos is not None and is_minari(demos_file):  # type: ignore[arg-type]
        # every worker on every machine gets the dataset from the artifact store, as acpstudy's npz
        with tempfile.TemporaryDirectory() as tmp:
            _store_file_artifact(study, store, demos.save(Path(tmp) / "demonstrations.npz"), DEMOS_ATTR,
                                 source=str(demos_file))
    elif demos is not None:
        _store_file_artifact(study, store, Path(demos_file), DEMOS_ATTR)  # type: ignore[arg-type]
    elif expert is not None:
        _store_expert(study, store, expert)
    elif build_expert and spec.method != NP:
        ensure_expert(study, spec, cache_dir=cache_dir, artifacts=location, progress=progress)
    return study, True


def _name_the_objective(study: optuna.Study) -> None:
    """optuna-dashboard labels the value "Objective 0" unless the study names it."""
    if study.metric_names != METRIC_NAMES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(list(METRIC_NAMES))


def study_artifact_location(study: optuna.Study, storage_url: str | None = None) -> str:
    """The study's artifact store, usable from any working directory (see
    :func:`~acpstudy.storage.resolve_artifact_location`)."""
    return resolve_artifact_location(study.user_attrs.get(ARTIFACTS_ATTR), storage_url)


# -- experts and demonstrations as study artifacts ---------------------------------------------


def _tar_directory(directory: Path, out: Path) -> Path:
    with tarfile.open(out, "w:gz") as tar:
        for item in sorted(directory.iterdir()):
            if item.is_file():
                tar.add(item, arcname=item.name)
    return out


def _store_expert(study: optuna.Study, store: Any, expert: Expert) -> None:
    if expert.model_path is None:  # pragma: no cover - experts here always come from a file
        raise ConfigError("the expert has no model file to store")
    with tempfile.TemporaryDirectory() as tmp:
        staging = Path(tmp) / "expert"
        staging.mkdir()
        for f in expert.model_path.parent.iterdir():
            if f.name in ("model.zip", "vecnormalize.pkl", "meta.json"):
                shutil.copy2(f, staging / f.name)
        if not (staging / "model.zip").exists():
            shutil.copy2(expert.model_path, staging / "model.zip")
        archive = _tar_directory(staging, Path(tmp) / "expert.tar.gz")
        artifact_id = optuna.artifacts.upload_artifact(
            artifact_store=store, file_path=str(archive), study_or_trial=study
        )
    study.set_user_attr(EXPERT_ATTR, {"artifact_id": artifact_id, "info": expert.info.to_dict()})


def _store_file_artifact(study: optuna.Study, store: Any, path: Path, attr: str, *, source: str | None = None) -> None:
    artifact_id = optuna.artifacts.upload_artifact(artifact_store=store, file_path=str(path), study_or_trial=study)
    study.set_user_attr(attr, {"artifact_id": artifact_id, "file": path.name, "source": source or str(path)})


def _download(store: Any, artifact_id: str, dest: Path) -> Path:
    """Download an artifact to ``dest`` atomically (Optuna refuses an existing target file)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".{dest.name}.{os.getpid()}.{time.time_ns()}"
    try:
        optuna.artifacts.download_artifact(artifact_store=store, artifact_id=artifact_id, file_path=str(tmp))
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)
    return dest


def ensure_expert(
    study: optuna.Study,
    spec: StudySpec,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    artifacts: str | None = None,
    progress: bool = False,
) -> Expert:
    """The study's expert: downloaded from its artifact, or built once (file lock) and stored."""
    task = spec.task_spec()
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    store = artifact_store(artifacts or study_artifact_location(study))
    attr = study.user_attrs.get(EXPERT_ATTR)
    if attr is None:
        expert = get_expert(task, spec.expert_config, cache_dir=cache, progress=progress)
        # Another worker may have stored one meanwhile: the first stored expert wins.
        if study.user_attrs.get(EXPERT_ATTR) is None:
            _store_expert(study, store, expert)
            return expert
        attr = study.user_attrs[EXPERT_ATTR]
    local = cache / "study-experts" / attr["artifact_id"]
    with FileLock(str(local) + ".lock"):
        if not (local / "model.zip").is_file():
            archive = _download(store, attr["artifact_id"], local.with_suffix(".tar.gz"))
            staging = Path(tempfile.mkdtemp(dir=local.parent, prefix=f".{local.name}."))
            with tarfile.open(archive) as tar:
                tar.extractall(staging, filter="data")
            os.replace(staging, local)
            archive.unlink()
    return load_expert(local / "model.zip", task)


def _study_demonstrations(study: optuna.Study, cache_dir: Path, store: Any) -> Trajectories | None:
    """The study's own demonstrations file (``--demos`` at creation), from ``store``, or None."""
    attr = study.user_attrs.get(DEMOS_ATTR)
    if attr is None:
        return None
    dest = cache_dir / "study-demos" / attr["artifact_id"] / attr["file"]
    with FileLock(str(dest) + ".lock"):
        if not dest.is_file():
            _download(store, attr["artifact_id"], dest)
    return load_trajectories(dest)


# -- workers -------------------------------------------------------------------------------------


def _fail_stale_trials(study: optuna.Study) -> None:
    """Optuna's own stale-trial check (what ``optimize`` runs before each trial), done here too so
    that a waiting worker notices a dead one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


class RetryStaleTrial:
    """Re-enqueue a failed trial's parameters (Optuna's ``RetryHeartbeatStaleTrialCallback``),
    without what the failed run recorded, and say so in the log.

    Optuna's callback copies every user and system attribute into the retry, so a retried trial
    that then completed kept the original's ``failure`` and its artifact records. The retry keeps
    only what defines it: its parameters, ``origin`` and the retry history.
    """

    def __init__(self, *, max_retry: int | None, grace_period: int | None = None) -> None:
        self.max_retry, self.grace_period = max_retry, grace_period

    def __call__(self, study: optuna.Study, trial: FrozenTrial, *, reason: str | None = None) -> None:
        history = [*trial.system_attrs.get("retry_history", []), trial.number]
        original = trial.system_attrs.get("failed_trial", trial.number)
        worker = trial.user_attrs.get("worker", "?")
        why = reason or f"no heartbeat for {self.grace_period} s (its worker {worker} died?)"
        if self.max_retry is not None and len(history) > self.max_retry:
            log.warning("trial %d of %s failed: %s; not retried (retried %d times already)",
                        trial.number, study.study_name, why, self.max_retry)
            return
        user_attrs = {k: v for k, v in trial.user_attrs.items() if k not in RESULT_ATTRS}
        system_attrs = {"failed_trial": original, "retry_history": history}
        if "fixed_params" in trial.system_attrs:
            system_attrs["fixed_params"] = trial.system_attrs["fixed_params"]
        study.add_trial(optuna.create_trial(state=TrialState.WAITING, params=trial.params,
                                            distributions=trial.distributions, user_attrs=user_attrs,
                                            system_attrs=system_attrs))
        log.warning("trial %d of %s marked FAIL and re-enqueued (retry %d of %s): %s", trial.number, study.study_name,
                    len(history), self.max_retry if self.max_retry is not None else "unlimited", why)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM behaves like Ctrl-C: the running trial is marked FAIL and the worker stops."""
    if threading.current_thread() is not threading.main_thread():  # only the main thread has handlers
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _hold_stop_signals() -> set[int | signal.Signals] | None:
    """Hold SIGINT/SIGTERM back until :func:`_release_stop_signals`: between Optuna popping a
    trial (RUNNING in the storage) and the objective learning its number, an interrupt would
    leave that trial RUNNING and unknown to the worker."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)


def _release_stop_signals(previous: set[int | signal.Signals] | None) -> None:
    """Deliver what was held back (a KeyboardInterrupt is raised here)."""
    if previous is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def _stop_signals_ignored() -> Iterator[None]:
    """While a stopping worker re-enqueues its trial, a second signal (ctrl-C reaches the whole
    process group, and ``study run`` then sends SIGTERM too) must not interrupt it half-way."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class _NoInterruptTraceback(logging.Filter):
    """Optuna logs a trial stopped by Ctrl-C/SIGTERM with its traceback; the reason is enough."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            record.exc_info, record.exc_text = None, None
        return True


logging.getLogger("optuna.study._optimize").addFilter(_NoInterruptTraceback())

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
) -> WorkerReport:
    """Work on the study until it holds ``n_trials`` finished trials (None: the grid size or forever).

    While the last trials run elsewhere the worker waits instead of leaving: if one of them dies,
    its stale trial is failed and re-enqueued and this worker takes it. After ``max_failures``
    trials of this worker failed in a row (None: never) it raises :class:`StudyError`.
    """
    options = options or StorageOptions()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # one line per trial comes from _log_trial
    loaded, spec = load_study(study_name, storage_url, heartbeat=True, options=options)
    study = _WorkerStudy(study_name=loaded.study_name, storage=loaded._storage)
    target = n_trials if n_trials is not None else spec.grid_size
    seed = zlib.crc32(f"{study_name}|{worker_index}|{os.getpid()}|{time.time_ns()}".encode()) & 0x7FFFFFFF
    study.sampler = make_sampler(spec, seed)
    study.pruner = make_pruner(spec)
    _name_the_objective(study)  # studies created before acpstudy named it
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    location = artifacts or study_artifact_location(study, storage_url)
    store = artifact_store(location)
    demos = _study_demonstrations(study, cache, store)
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
    )
    ran = 0
    current: list[int] = []  # the number of the trial this worker runs (or last ran)
    held: list[set[int | signal.Signals] | None] = [None]
    failed: list[FrozenTrial] = []  # this worker's failed trials since its last success

    def remember(study: optuna.Study, trial: FrozenTrial) -> None:
        _log_trial(worker_index, trial)
        failed[:] = [*failed, trial] if trial.state == TrialState.FAIL else []

    def objective_with_number(trial: optuna.Trial) -> float:
        current[:] = [trial.number]
        try:
            _release_stop_signals(held[0])  # a stop that came while Optuna popped the trial lands here
        except KeyboardInterrupt:
            trial.set_user_attr("failure", INTERRUPTED)
            raise
        finally:
            held[0] = None
        return objective(trial)

    with _sigterm_as_interrupt():
        try:
            while True:
                _fail_stale_trials(study)
                counts = trial_counts(study)
                finished = counts[TrialState.COMPLETE] + counts[TrialState.PRUNED]
                if target is not None and finished >= target:
                    break
                busy, waiting = counts[TrialState.RUNNING], counts[TrialState.WAITING]
                if target is not None and finished + busy >= target and waiting == 0:
                    time.sleep(poll_seconds)  # the last trials run elsewhere; stay in case one dies
                    continue
                study.only_waiting = target is not None and finished + busy + waiting >= target
                held[0] = _hold_stop_signals()
                try:
                    study.optimize(objective_with_number, n_trials=1, catch=(Exception,), callbacks=[remember],
                                   gc_after_trial=True)
                except _NoWaitingTrial:
                    continue  # look again: the study may be complete, or a trial may fail and come back
                finally:
                    _release_stop_signals(held[0])  # the objective never ran (e.g. the sampler raised)
                    held[0] = None
                ran += 1
                if max_failures is not None and len(failed) >= max_failures:
                    last = failed[-1]
                    raise StudyError(
                        f"worker {worker_index}: {len(failed)} trials in a row failed (trials "
                        f"{', '.join(str(t.number) for t in failed)}; last: {last.user_attrs.get('failure', '?')}); "
                        "stopping: fix the cause and run the worker again"
                    )
        except KeyboardInterrupt as exc:
            with _stop_signals_ignored():
                _requeue_interrupted(study, current, str(exc) or "SIGINT", options)
            return WorkerReport(trials=ran, interrupted=True)
    return WorkerReport(trials=ran, interrupted=False)


def _requeue_interrupted(study: optuna.Study, current: list[int], reason: str, options: StorageOptions) -> None:
    if not current:
        return
    trial_id = study._storage.get_trial_id_from_study_id_trial_number(study._study_id, current[0])
    trial = study._storage.get_trial(trial_id)
    if trial.state == TrialState.RUNNING:  # interrupted outside optimize's own handling
        study._storage.set_trial_user_attr(trial_id, "failure", f"interrupted by {reason}")
        study._storage.set_trial_state_values(trial_id, TrialState.FAIL)
        trial = study._storage.get_trial(trial_id)
    if trial.state == TrialState.FAIL:
        RetryStaleTrial(max_retry=options.max_retry)(study, trial, reason=f"its worker was stopped by {reason}")


def _log_trial(worker_index: int, trial: FrozenTrial) -> None:
    secs = (
        (trial.datetime_complete - trial.datetime_start).total_seconds()
        if trial.datetime_complete and trial.datetime_start
        else 0.0
    )
    attrs = trial.user_attrs
    reached = f"{attrs.get('n_reached', 0)}/{len(attrs.get('seeds', []))} seeds reached"
    value = f"n_tot {trial.value:,.0f}" if trial.value is not None else attrs.get("failure", "")
    progress_log.info("worker %d: trial %d %s %s (%s) in %.0f s", worker_index, trial.number, trial.state.name, value,
                      reached, secs)


def worker_command(
    study_name: str,
    storage_url: str | None,
    *,
    n_trials: int | None,
    cache_dir: Path | None,
    artifacts: str | None,
    worker_index: int,
    options: StorageOptions,
    max_failures: int | None = MAX_FAILURES,
) -> list[str]:
    """The exact ``acpstudy worker`` command line a local (or container) worker runs."""
    cmd = [
        sys.executable,
        "-m",
        "acpstudy",
        "worker",
        "--study",
        study_name,
        "--worker-index",
        str(worker_index),
        "--heartbeat-interval",
        str(options.heartbeat_interval),
        "--grace-period",
        str(options.grace_period),
    ]
    if storage_url:
        cmd += ["--storage", storage_url]
    if n_trials is not None:
        cmd += ["--n-trials", str(n_trials)]
    if cache_dir is not None:
        cmd += ["--cache-dir", str(cache_dir)]
    if artifacts is not None:
        cmd += ["--artifacts", artifacts]
    if max_failures != MAX_FAILURES:
        cmd += ["--max-failures", str(max_failures or 0)]
    return cmd


def run_workers(
    study_name: str,
    storage_url: str | None,
    *,
    n_workers: int,
    n_trials: int | None,
    cache_dir: Path | None = None,
    artifacts: str | None = None,
    options: StorageOptions | None = None,
    progress: bool = True,
    max_failures: int | None = MAX_FAILURES,
) -> list[int]:
    """Spawn ``n_workers`` local worker processes and wait; returns their exit codes.

    ``progress``: a progress bar on a terminal, else a line on the ``acpstudy.progress`` logger
    whenever the counts change. Ctrl-C or SIGTERM stops the workers (each re-enqueues its trial)
    and is then raised again as KeyboardInterrupt, so that the caller reports a stop, not an error.
    """
    options = options or StorageOptions()
    study, spec = load_study(study_name, storage_url, write=True)
    total = n_trials if n_trials is not None else spec.grid_size
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    procs = []
    bar = None
    last: tuple[int, ...] | None = None

    def show() -> None:
        nonlocal last
        c = trial_counts(study)
        done = c[TrialState.COMPLETE] + c[TrialState.PRUNED]
        if bar is not None:
            bar.n = min(total or 0, done)
            bar.set_postfix(running=c[TrialState.RUNNING], failed=c[TrialState.FAIL])
            bar.refresh()
        elif progress and (now := (done, c[TrialState.RUNNING], c[TrialState.FAIL], c[TrialState.WAITING])) != last:
            last = now
            progress_log.info("study %s: %d%s trials finished, %d running, %d failed, %d waiting", study_name, done,
                              f"/{total}" if total is not None else "", *now[1:])

    with _sigterm_as_interrupt():  # a SIGTERM to `study run` stops its workers too, not orphans them
        try:
            for i in range(n_workers):
                cmd = worker_command(study_name, storage_url, n_trials=n_trials, cache_dir=cache_dir,
                                     artifacts=artifacts, worker_index=i, options=options, max_failures=max_failures)
                procs.append(subprocess.Popen(cmd, env=env))
            if progress and total is not None and sys.stderr.isatty():
                from tqdm.auto import tqdm

                bar = tqdm(total=total, desc=f"{study_name} trials", unit="trial", leave=True)
            while any(p.poll() is None for p in procs):
                show()
                time.sleep(1.0)
        except KeyboardInterrupt:
            with _stop_signals_ignored():
                for p in procs:
                    if p.poll() is None:  # SIGTERM, not SIGINT: a worker started from a background job ignores SIGINT
                        p.send_signal(signal.SIGTERM)
                for p in procs:
                    p.wait(timeout=300)
            raise
        finally:
            if bar is not None:
                show()
                bar.close()
    show()
    return [p.wait() for p in procs]
