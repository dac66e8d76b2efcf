"""Create, resume, work on and inspect studies.

* :func:`create_study` validates everything first and only then touches the storage: a bad
  sampler, pruner, bound or an existing study of another task, method or direction writes
  nothing. For pretraining methods it builds the study's expert once and stores it as a study
  artifact, so every worker on every machine uses the same expert.
* :func:`run_worker` is one worker process: it pulls trials until the study holds the requested
  number of finished (COMPLETE or PRUNED) trials. Heartbeats let workers notice a killed
  worker's trial, which then becomes FAIL and is re-enqueued; SIGINT/SIGTERM mark the running
  trial FAIL (reason recorded), re-enqueue it and stop the worker cleanly.
* :func:`run_workers` spawns N local worker processes (``acpstudy worker``) and shows progress.
* :func:`study_status` reads trials by state, the best trial and time per trial.
"""

from __future__ import annotations

import contextlib
import logging
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from filelock import FileLock
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import FrozenTrial, TrialState

from ..data import Trajectories, load_trajectories
from ..errors import ConfigError
from ..experts import Expert, get_expert, load_expert
from ..objectives import Objective
from ..pipelines import default_cache_dir
from ..provenance import collect_provenance
from ..storage import StorageOptions, artifact_store, default_artifact_location, open_storage, redact
from .spec import DEMOS_ATTR, EXPERT_ATTR, SPEC_ATTR, StudySpec, make_pruner, make_sampler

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

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)


def _study_names(storage: Any) -> list[str]:
    return [s.study_name for s in storage.get_all_studies()]


def load_spec(study: optuna.Study) -> StudySpec:
    raw = study.user_attrs.get(SPEC_ATTR)
    if raw is None:
        raise ConfigError(f"study {study.study_name!r} was not created by acpstudy (no {SPEC_ATTR} attribute)")
    return StudySpec.from_dict(raw)


def load_study(
    name: str, storage_url: str | None, *, heartbeat: bool = False, options: StorageOptions | None = None
) -> tuple[optuna.Study, StudySpec]:
    storage = open_storage(storage_url, heartbeat=heartbeat, options=options, create=False)
    names = _study_names(storage)
    if name not in names:
        import difflib

        close = difflib.get_close_matches(name, names, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else (f"; it holds {', '.join(names)}" if names else "")
        raise ConfigError(f"no study {name!r} in {redact(storage_url or 'sqlite:///acpstudy.db')}{hint}")
    study = optuna.load_study(study_name=name, storage=storage)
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
) -> tuple[optuna.Study, bool]:
    """Create the study, or resume it if one of the same task, method and direction exists.

    Returns the study and whether it was created. Everything that can be checked without the
    storage is checked first; then the storage is opened and an existing study compared.
    """
    task = spec.task_spec()  # unknown task, missing target: raise before any write
    demos = load_trajectories(demos_file) if demos_file else None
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
        log.info("study %s exists: resuming it", name)
        return study, False
    study = optuna.create_study(study_name=name, storage=storage, direction="minimize")
    study.set_user_attr(SPEC_ATTR, spec.to_dict())
    study.set_user_attr("acpstudy.created", collect_provenance().to_dict())
    study.set_user_attr("acpstudy.task", task.to_dict())
    location = artifacts or default_artifact_location(storage_url)
    study.set_user_attr("acpstudy.artifacts", location)
    if spec.default_trial and spec.sampler != "grid" and spec.space.dimensions:
        # a search starts from what is known to work: the defaults are trial 0
        study.enqueue_trial(spec.default_point(), user_attrs={"origin": "default configuration"})
    store = artifact_store(location)
    if demos is not None:
        _store_file_artifact(study, store, Path(demos_file), DEMOS_ATTR)  # type: ignore[arg-type]
    elif expert is not None:
        _store_expert(study, store, expert)
    elif build_expert and spec.method != "np":
        ensure_expert(study, spec, cache_dir=cache_dir, artifacts=location, progress=progress)
    return study, True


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


def _store_file_artifact(study: optuna.Study, store: Any, path: Path, attr: str) -> None:
    artifact_id = optuna.artifacts.upload_artifact(artifact_store=store, file_path=str(path), study_or_trial=study)
    study.set_user_attr(attr, {"artifact_id": artifact_id, "file": path.name})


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
    store = artifact_store(artifacts or study.user_attrs.get("acpstudy.artifacts") or "acpstudy-artifacts")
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


def _counts(study: optuna.Study) -> dict[TrialState, int]:
    counts = dict.fromkeys(TrialState, 0)
    for t in study.get_trials(deepcopy=False):
        counts[t.state] += 1
    return counts


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM behaves like Ctrl-C: the running trial is marked FAIL and the worker stops."""

    def handler(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _NoInterruptTraceback(logging.Filter):
    """Optuna logs a trial stopped by Ctrl-C/SIGTERM with its traceback; the reason is enough."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            record.exc_info, record.exc_text = None, None
        return True


logging.getLogger("optuna.study._optimize").addFilter(_NoInterruptTraceback())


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
) -> WorkerReport:
    """Work on the study until it holds ``n_trials`` finished trials (None: the grid size or forever).

    While the last trials run elsewhere the worker waits instead of leaving: if one of them dies,
    its stale trial is failed and re-enqueued and this worker takes it.
    """
    options = options or StorageOptions()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # one line per trial comes from _log_trial
    study, spec = load_study(study_name, storage_url, heartbeat=True, options=options)
    target = n_trials if n_trials is not None else spec.grid_size
    seed = zlib.crc32(f"{study_name}|{worker_index}|{os.getpid()}|{time.time_ns()}".encode()) & 0x7FFFFFFF
    study.sampler = make_sampler(spec, seed)
    study.pruner = make_pruner(spec)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    location = artifacts or study.user_attrs.get("acpstudy.artifacts") or default_artifact_location(storage_url)
    store = artifact_store(location)
    demos = _study_demonstrations(study, cache, store)
    expert = None
    if spec.method != "np" and demos is None:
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
    current: list[int] = []

    def remember(study: optuna.Study, trial: FrozenTrial) -> None:
        _log_trial(worker_index, trial)

    def objective_with_number(trial: optuna.Trial) -> float:
        current[:] = [trial.number]
        return objective(trial)

    with _sigterm_as_interrupt():
        try:
            while True:
                _fail_stale_trials(study)
                counts = _counts(study)
                finished = counts[TrialState.COMPLETE] + counts[TrialState.PRUNED]
                if target is not None and finished >= target:
                    break
                busy = counts[TrialState.RUNNING]
                if target is not None and finished + busy >= target and counts[TrialState.WAITING] == 0:
                    time.sleep(poll_seconds)  # the last trials run elsewhere; stay in case one dies
                    continue
                study.optimize(
                    objective_with_number, n_trials=1, catch=(Exception,), callbacks=[remember], gc_after_trial=True
                )
                ran += 1
        except KeyboardInterrupt as exc:
            _requeue_interrupted(study, current, str(exc) or "SIGINT", options)
            return WorkerReport(trials=ran, interrupted=True)
    return WorkerReport(trials=ran, interrupted=False)


def _requeue_interrupted(study: optuna.Study, current: list[int], reason: str, options: StorageOptions) -> None:
    if not current:
        return
    trial = study.get_trials(deepcopy=False)[current[0]]
    if trial.state == TrialState.RUNNING:  # interrupted outside optimize's own handling
        study._storage.set_trial_user_attr(trial._trial_id, "failure", f"interrupted by {reason}")
        study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
        trial = study.get_trials(deepcopy=False)[current[0]]
    if trial.state == TrialState.FAIL:
        RetryHeartbeatStaleTrialCallback(max_retry=options.max_retry)(study, trial)
        log.warning("worker stopped by %s: trial %d marked FAIL and re-enqueued", reason, trial.number)


def _log_trial(worker_index: int, trial: FrozenTrial) -> None:
    secs = (
        (trial.datetime_complete - trial.datetime_start).total_seconds()
        if trial.datetime_complete and trial.datetime_start
        else 0.0
    )
    attrs = trial.user_attrs
    reached = f"{attrs.get('n_reached', 0)}/{len(attrs.get('seeds', []))} seeds reached"
    value = f"n_tot {trial.value:,.0f}" if trial.value is not None else attrs.get("failure", "")
    print(
        f"worker {worker_index}: trial {trial.number} {trial.state.name} {value} ({reached}) in {secs:.0f} s",
        file=sys.stderr,
        flush=True,
    )


def worker_command(
    study_name: str,
    storage_url: str | None,
    *,
    n_trials: int | None,
    cache_dir: Path | None,
    artifacts: str | None,
    worker_index: int,
    options: StorageOptions,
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
) -> list[int]:
    """Spawn ``n_workers`` local worker processes and wait; returns their exit codes."""
    options = options or StorageOptions()
    study, spec = load_study(study_name, storage_url)
    total = n_trials if n_trials is not None else spec.grid_size
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            worker_command(
                study_name,
                storage_url,
                n_trials=n_trials,
                cache_dir=cache_dir,
                artifacts=artifacts,
                worker_index=i,
                options=options,
            ),
            env=env,
        )
        for i in range(n_workers)
    ]
    bar = None
    if progress and total is not None:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"{study_name} trials", unit="trial", leave=True)
    try:
        with _sigterm_as_interrupt():  # a SIGTERM to `study run` stops its workers too, not orphans them
            while any(p.poll() is None for p in procs):
                if bar is not None:
                    c = _counts(study)
                    bar.n = min(total or 0, c[TrialState.COMPLETE] + c[TrialState.PRUNED])
                    bar.set_postfix(running=c[TrialState.RUNNING], failed=c[TrialState.FAIL])
                    bar.refresh()
                time.sleep(1.0)
    except KeyboardInterrupt:
        for p in procs:
            if p.poll() is None:  # SIGTERM, not SIGINT: a worker started from a background job ignores SIGINT
                p.send_signal(signal.SIGTERM)
        for p in procs:
            p.wait(timeout=300)
    finally:
        if bar is not None:
            c = _counts(study)
            bar.n = min(total or 0, c[TrialState.COMPLETE] + c[TrialState.PRUNED])
            bar.close()
    return [p.wait() for p in procs]


# -- status --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyStatus:
    name: str
    task: str
    method: str
    storage: str
    counts: dict[str, int]
    best: dict[str, Any] | None
    mean_trial_seconds: float | None
    running: list[dict[str, Any]]
    sampler: str
    pruner: str
    seeds: list[int]
    budget: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def study_status(study_name: str, storage_url: str | None = None) -> StudyStatus:
    study, spec = load_study(study_name, storage_url)
    trials = study.get_trials(deepcopy=False)
    counts = {s.name: 0 for s in TrialState}
    for t in trials:
        counts[t.state.name] += 1
    durations = [
        (t.datetime_complete - t.datetime_start).total_seconds()
        for t in trials
        if t.state == TrialState.COMPLETE and t.datetime_complete and t.datetime_start
    ]
    best = None
    complete = [t for t in trials if t.state == TrialState.COMPLETE and t.value is not None]
    if complete:
        b = min(complete, key=lambda t: t.value)  # type: ignore[arg-type, return-value]
        best = {
            "number": b.number,
            "value": b.value,
            "params": b.user_attrs.get("params", b.params),
            "per_seed": b.user_attrs.get("per_seed", []),
            "reached": b.user_attrs.get("reached"),
        }
    now = time.time()
    running = [
        {"number": t.number, "seconds": now - t.datetime_start.timestamp() if t.datetime_start else None}
        for t in trials
        if t.state == TrialState.RUNNING
    ]
    return StudyStatus(
        name=study_name,
        task=spec.task,
        method=spec.method,
        storage=redact(storage_url or "sqlite:///acpstudy.db"),
        counts=counts,
        best=best,
        mean_trial_seconds=statistics.fmean(durations) if durations else None,
        running=running,
        sampler=spec.sampler,
        pruner=spec.pruner,
        seeds=list(spec.seeds),
        budget=spec.budget,
    )


def list_studies(storage_url: str | None = None) -> list[dict[str, Any]]:
    storage = open_storage(storage_url, heartbeat=False, create=False)
    out = []
    for s in storage.get_all_studies():
        spec = s.user_attrs.get(SPEC_ATTR, {})
        n = len(storage.get_all_trials(s._study_id, deepcopy=False))
        out.append(
            {
                "name": s.study_name,
                "task": spec.get("task"),
                "method": spec.get("method"),
                "purpose": spec.get("purpose"),
                "trials": n,
            }
        )
    return out
