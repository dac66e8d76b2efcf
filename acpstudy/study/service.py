"""Create and resume studies.

* :func:`create_study` validates everything first and only then touches the storage: a bad
  sampler, pruner, bound, an existing study of another task, method or direction, or an existing
  study with other settings writes nothing (``update=True`` changes its sampler and pruner). For
  pretraining methods it builds the study's expert once and stores it as a study artifact
  (:mod:`.artifacts`), so every worker on every machine uses the same expert.
* :func:`load_study` opens an existing one with its spec.

The rest of the service: :mod:`.worker` (one worker process), :mod:`.spawn` (local worker
processes with progress), :mod:`.status` (counts without loading trials).
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage

from ..demonstrations import load_demonstrations
from ..errors import ConfigError
from ..experts import load_expert
from ..methods import NP
from ..minari_datasets import is_minari
from ..provenance import collect_provenance
from ..storage import (
    ARTIFACTS_ATTR,
    StorageOptions,
    artifact_store,
    default_artifact_location,
    open_storage,
    record_artifact_location,
)
from .artifacts import ensure_expert, store_expert, store_file_artifact
from .retry import RetryStaleTrial
from .spec import DEMOS_ATTR, METRIC_NAMES, SPEC_ATTR, UPDATABLE, StudySpec
from .status import find_study

__all__ = ["create_study", "load_spec", "load_study", "name_the_objective", "open_study_storage"]

log = logging.getLogger(__name__)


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
    storage = open_study_storage(storage_url, heartbeat=heartbeat, options=options, write=write)
    study = find_study(storage, name, storage_url)
    return study, load_spec(study)


def open_study_storage(
    storage_url: str | None, *, heartbeat: bool = False, options: StorageOptions | None = None,
    write: bool | None = None,
) -> BaseStorage:
    """The storage of existing studies; with ``heartbeat`` (a worker's), stale trials of dead
    workers are re-enqueued (:class:`~.retry.RetryStaleTrial`)."""
    options = options or StorageOptions()
    retry = RetryStaleTrial(max_retry=options.max_retry, grace_period=options.grace_period) if heartbeat else None
    storage: BaseStorage = open_storage(storage_url, heartbeat=heartbeat, options=options, create=False,
                                        write=heartbeat if write is None else write, stale_trial_callback=retry)
    return storage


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
        return _resume(optuna.load_study(study_name=name, storage=storage), spec, update), False
    location = record_artifact_location(artifacts or default_artifact_location(storage_url))
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction="minimize")
    except optuna.exceptions.DuplicatedStudyError:  # another process created it since the check
        return _resume(_created_elsewhere(storage, name), spec, update), False
    study.set_user_attr(SPEC_ATTR, spec.to_dict())
    study.set_user_attr("acpstudy.created", collect_provenance().to_dict())
    study.set_user_attr("acpstudy.task", task.to_dict())
    study.set_user_attr(ARTIFACTS_ATTR, location)
    name_the_objective(study)
    if spec.default_trial and spec.sampler != "grid" and spec.space.dimensions:
        # a search starts from what is known to work: the defaults are trial 0
        study.enqueue_trial(spec.default_point(), user_attrs={"origin": "default configuration"})
    store = artifact_store(location)
    if demos is not None and is_minari(demos_file):  # type: ignore[arg-type]
        # every worker on every machine gets the dataset from the artifact store, as acpstudy's npz
        with tempfile.TemporaryDirectory() as tmp:
            store_file_artifact(study, store, demos.save(Path(tmp) / "demonstrations.npz"), DEMOS_ATTR,
                                 source=str(demos_file))
    elif demos is not None:
        store_file_artifact(study, store, Path(demos_file), DEMOS_ATTR)  # type: ignore[arg-type]
    elif expert is not None:
        store_expert(study, store, expert)
    elif build_expert and spec.method != NP:
        ensure_expert(study, spec, cache_dir=cache_dir, artifacts=location, progress=progress)
    return study, True


def _resume(study: optuna.Study, spec: StudySpec, update: bool) -> optuna.Study:
    """The existing study ``study``, if its definition matches ``spec`` (or may be updated to it)."""
    name = study.study_name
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
            f"not {spec.task}, {spec.method}, {spec.direction}: choose another study name"
        )
    changes = old.differences(spec)
    if changes:
        frozen = list(dict.fromkeys(field for field, _ in changes if field not in UPDATABLE))
        if frozen or not update:
            advice = (f"{', '.join(frozen)} cannot change once trials ran: give the study's own or another "
                      "study name" if frozen else "pass update=True to change them")
            raise ConfigError(f"study {name!r} exists with other settings: {'; '.join(c for _, c in changes)} "
                              f"({advice})")
        study.set_user_attr(SPEC_ATTR, spec.to_dict())
        log.warning("study %s updated: %s", name, "; ".join(c for _, c in changes))
    else:
        log.info("study %s exists: resuming it", name)
    return study


def _created_elsewhere(storage: BaseStorage, name: str, wait: float = 30.0) -> optuna.Study:
    """A study another process has just created, once its definition is stored (its first write)."""
    study = optuna.load_study(study_name=name, storage=storage)
    deadline = time.monotonic() + wait
    while SPEC_ATTR not in study.user_attrs and time.monotonic() < deadline:
        time.sleep(0.2)
    return study


def name_the_objective(study: optuna.Study) -> None:
    """optuna-dashboard labels the value "Objective 0" unless the study names it."""
    if study.metric_names != METRIC_NAMES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(list(METRIC_NAMES))
