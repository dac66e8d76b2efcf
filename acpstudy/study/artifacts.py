"""Experts and demonstrations as study artifacts: every worker on every machine uses the same.

The study's expert is stored once (a tarball of its model, normalisation statistics and record)
and downloaded into the local cache under a file lock; a study's own demonstrations file likewise.
"""

from __future__ import annotations

import logging
import os
import shutil
import tarfile
import tempfile
from pathlib import Path
from typing import Any

import optuna
from filelock import FileLock
from optuna.artifacts.exceptions import ArtifactNotFound

from ..data import Trajectories, load_trajectories
from ..errors import ConfigError, ExpertError
from ..experts import Expert, get_expert, load_expert, shipped_expert
from ..fileio import replacing, temp_dir
from ..pipelines import default_cache_dir
from ..storage import ARTIFACTS_ATTR, artifact_store, resolve_artifact_location
from .spec import DEMOS_ATTR, EXPERT_ATTR, StudySpec

log = logging.getLogger(__name__)

__all__ = [
    "ensure_expert", "store_expert", "store_file_artifact", "study_artifact_location", "study_demonstrations",
]


def study_artifact_location(study: optuna.Study, storage_url: str | None = None) -> str:
    """The study's artifact store, usable from any working directory (see
    :func:`~acpstudy.storage.resolve_artifact_location`)."""
    return resolve_artifact_location(study.user_attrs.get(ARTIFACTS_ATTR), storage_url)


def _tar_directory(directory: Path, out: Path) -> Path:
    with tarfile.open(out, "w:gz") as tar:
        for item in sorted(directory.iterdir()):
            if item.is_file():
                tar.add(item, arcname=item.name)
    return out


def store_expert(study: optuna.Study, store: Any, expert: Expert) -> None:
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


def store_file_artifact(study: optuna.Study, store: Any, path: Path, attr: str, *, source: str | None = None) -> None:
    artifact_id = optuna.artifacts.upload_artifact(artifact_store=store, file_path=str(path), study_or_trial=study)
    study.set_user_attr(attr, {"artifact_id": artifact_id, "file": path.name, "source": source or str(path)})


def _download(store: Any, artifact_id: str, dest: Path) -> Path:
    """Download an artifact to ``dest`` atomically (Optuna refuses an existing target file)."""
    with replacing(dest, create=False) as tmp:
        optuna.artifacts.download_artifact(artifact_store=store, artifact_id=artifact_id, file_path=str(tmp))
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
            store_expert(study, store, expert)
            return expert
        attr = study.user_attrs[EXPERT_ATTR]
    local = cache / "study-experts" / attr["artifact_id"]
    with FileLock(str(local) + ".lock"):
        if not (local / "model.zip").is_file():
            try:
                archive = _download(store, attr["artifact_id"], local.with_suffix(".tar.gz"))
            except ArtifactNotFound:
                return _shipped_stand_in(study, spec, attr)
            staging = temp_dir(local.parent, prefix=f".{local.name}.")
            with tarfile.open(archive) as tar:
                tar.extractall(staging, filter="data")
            os.replace(staging, local)
            archive.unlink()
    return load_expert(local / "model.zip", task)


def _shipped_stand_in(study: optuna.Study, spec: StudySpec, attr: dict[str, Any]) -> Expert:
    """The study's expert when its artifact is gone (the artifact folder stays on the machine that
    created the study, and a committed storage travels without it): the shipped expert of the
    bank, if it is the very file the study stored (same sha256); anything else is an error."""
    recorded = dict(attr.get("info") or {})
    want = recorded.get("file_sha256") or ""
    expert = shipped_expert(spec.task_spec(), spec.expert_config) if want else None
    if expert is None or expert.info.file_sha256 != want:
        raise ExpertError(
            f"study {study.study_name!r}: its expert (artifact {attr['artifact_id']}) is missing from the artifact "
            f"store and no shipped expert has its sha256 {want[:12] or '(none recorded)'}; "
            "restore the study's artifact folder, or pass the expert file with --expert")
    log.warning("study %s: expert artifact %s not found; using the shipped expert with the same sha256 %s",
                study.study_name, attr["artifact_id"], want[:12])
    return expert


def study_demonstrations(study: optuna.Study, cache_dir: Path, store: Any) -> Trajectories | None:
    """The study's own demonstrations file (``--demos`` at creation), from ``store``, or None."""
    attr = study.user_attrs.get(DEMOS_ATTR)
    if attr is None:
        return None
    dest = cache_dir / "study-demos" / attr["artifact_id"] / attr["file"]
    with FileLock(str(dest) + ".lock"):
        if not dest.is_file():
            _download(store, attr["artifact_id"], dest)
    return load_trajectories(dest)
