"""Getting an expert: the shipped bank, the local cache, or training one.

:func:`get_expert` answers, in this order: an expert of the **bank** shipped with the repository
(``benchmarks/experts/<task>/``; ``$ACPSTUDY_EXPERT_BANK`` names another folder, ``none``
disables it) whose recipe fingerprint matches; one in the local **cache**
(``$ACPSTUDY_CACHE/experts``); else it **trains** one (file-locked, so concurrent workers build it
once), resuming from the cache's snapshot of an interrupted run. Expert training is not counted
in ``n_tot``: the expert is assumed given.

An expert on disk is a folder of ``policy.npz`` (its deterministic actor,
:class:`~acpstudy.experts.actor.ActorNet`) and ``meta.json`` (its
:class:`~acpstudy.experts.record.ExpertInfo`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

from filelock import FileLock

from ..errors import ExpertError
from ..fileio import temp_dir
from ..provenance import package_versions
from ..seeding import torch_threads, training_threads
from ..tasks import TaskSpec
from .loading import load_expert
from .recipe import recipe
from .record import ACTOR_FILE, META_FILE, Expert, ExpertConfig, ExpertInfo, check_hash
from .targets import ExpertWindow, expert_window, trivial_return
from .training import SearchSettings, train_in_window

__all__ = ["bank_dir", "expert_fingerprint", "get_expert", "shipped_expert", "train_expert"]

log = logging.getLogger(__name__)

# -- identity ----------------------------------------------------------------------------------


def _window(task: TaskSpec, config: ExpertConfig, seed: int | None = None) -> ExpertWindow:
    from ..seeding import stage_seed

    s = stage_seed(config.seed if seed is None else seed, "expert")
    return expert_window(task, config.fraction, config.window, baseline=lambda: trivial_return(task, seed=s))


def expert_fingerprint(task: TaskSpec, config: ExpertConfig) -> str:
    """Everything that decides which expert ``(task, config)`` asks for: recipe, window, seed.

    The bank and the cache match on it; versions and thread counts are recorded, not matched.
    """
    algo = config.algo or task.expert_algo
    r = recipe(task, algo, backend=config.backend, budget=config.budget)
    parts = [
        task.env_id, repr(task.target_return), f"c{config.fraction:g}", f"w{config.window:g}",
        f"seed{config.seed}", r.fingerprint(),
        f"eval{config.eval_every}-{config.eval_episodes}-{config.final_episodes}",
        "baseline:max(random,centre)",
    ]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def _cache_key(task: TaskSpec, config: ExpertConfig) -> str:
    algo = config.algo or task.expert_algo
    digest = hashlib.sha256(f"{expert_fingerprint(task, config)}|threads{training_threads()}".encode()).hexdigest()
    return f"{task.env_id}/{algo}-c{config.fraction:g}-w{config.window:g}-seed{config.seed}-{digest[:10]}"


# -- training ----------------------------------------------------------------------------------


@torch_threads()
def train_expert(
    task: TaskSpec,
    config: ExpertConfig | None = None,
    *,
    snapshot_dir: str | os.PathLike[str] | None = None,
    progress: bool = False,
) -> Expert:
    """Train an expert of ``task`` until it scores inside its window (:mod:`.training`).

    With ``snapshot_dir``, the run writes resumable snapshots there and resumes from one it finds.
    Raises :class:`ExpertError` if no actor lands in the window within the budget.
    """
    config = config or ExpertConfig()
    algo = config.algo or task.expert_algo
    r = recipe(task, algo, backend=config.backend, budget=config.budget)
    window = _window(task, config)
    rollout = task.ppo.rollout_size if algo == "ppo" else 1
    settings = SearchSettings.for_recipe(r, rollout=rollout, eval_every=config.eval_every,
                                         eval_episodes=config.eval_episodes, final_episodes=config.final_episodes,
                                         snapshot_every=config.snapshot_every)
    fingerprint = expert_fingerprint(task, config)
    say = _progress_writer(task, algo) if progress else None
    outcome = train_in_window(task, r, window, settings, seed=config.seed, fingerprint=fingerprint,
                              snapshot_dir=Path(snapshot_dir) if snapshot_dir is not None else None, progress=say)
    final = outcome.final
    info = ExpertInfo(
        env_id=task.env_id, algo=algo, source="trained", backend=r.backend, seed=config.seed,
        target_return=window.low, window=window.to_dict(), achieved_return=final.mean, achieved_std=final.std,
        final_episodes=len(final.returns), normalised=window.normalise(final.mean), in_window=True,
        training_steps=outcome.steps, spent_steps=outcome.spent, overshoots=outcome.overshoots,
        resumed_from=outcome.resumed_from, reached=True, wall_seconds=outcome.wall_seconds, hyperparams=r.source,
        fingerprint=fingerprint, history=outcome.history, torch_threads=training_threads(),
        versions=dict(package_versions()), holdout=outcome.holdout,
    )
    return Expert(outcome.actor, info, model=outcome.model)


def _progress_writer(task: TaskSpec, algo: str) -> Any:
    """Progress lines of an expert training, on the ``acpstudy.progress`` logger (the CLI shows it)."""
    progress_log = logging.getLogger("acpstudy.progress")

    def say(message: str) -> None:
        progress_log.info("expert %s %s: %s", algo, task.env_id, message)

    return say


# -- the bank and the cache --------------------------------------------------------------------


def bank_dir() -> Path | None:
    """The shipped expert bank: ``$ACPSTUDY_EXPERT_BANK`` (``none``: no bank), else the repository's."""
    env = os.environ.get("ACPSTUDY_EXPERT_BANK")
    if env is not None:
        return None if env.lower() in ("", "none") else Path(env)
    repo = Path(__file__).resolve().parents[2] / "benchmarks" / "experts"
    return repo if repo.is_dir() else None


def read_meta(directory: Path) -> dict[str, Any]:
    try:
        meta = json.loads((directory / META_FILE).read_text())
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
        return meta
    except (OSError, ValueError) as exc:
        raise ExpertError(f"expert record {str(directory / META_FILE)!r} is unreadable: {exc}") from None


def _from_bank(task: TaskSpec, fingerprint: str) -> Expert | None:
    bank = bank_dir()
    if bank is None or not (bank / task.env_id / META_FILE).is_file():
        return None
    folder = bank / task.env_id
    meta = read_meta(folder)
    if meta.get("fingerprint") != fingerprint:
        return None
    check_hash(folder / ACTOR_FILE, meta)
    return load_expert(folder / ACTOR_FILE, task, info=ExpertInfo.from_dict({**meta, "source": f"bank:{folder}"}))


def shipped_expert(task: TaskSpec, config: ExpertConfig | None = None) -> Expert | None:
    """The bank's expert for ``(task, config)`` if its recipe fingerprint matches, else None."""
    return _from_bank(task, expert_fingerprint(task, config or ExpertConfig()))


def get_expert(
    task: TaskSpec, config: ExpertConfig | None = None, *, cache_dir: str | os.PathLike[str], progress: bool = False
) -> Expert:
    """The expert for ``(task, config)``: from the bank, the cache, or trained (see the module doc).

    Concurrent callers (threads or processes, on one machine or a shared file system) build it
    once: the first takes the lock and trains, the rest wait and load. The expert is written to a
    temporary folder and renamed into place, so a crash leaves nothing half written; a crash
    mid-training leaves a snapshot the next call resumes from.
    """
    config = config or ExpertConfig()
    shipped = shipped_expert(task, config)
    if shipped is not None:
        return shipped
    key = _cache_key(task, config)
    final = Path(cache_dir) / "experts" / key
    final.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(final) + ".lock"):
        if (final / META_FILE).is_file():
            return load_expert(final / ACTOR_FILE, task, info=ExpertInfo.from_dict(read_meta(final)))
        log.info("training expert %s", key)
        snapshots = final.with_name(final.name + ".snapshot")
        expert = train_expert(task, config, snapshot_dir=snapshots, progress=progress)
        expert.info = ExpertInfo.from_dict({**expert.info.to_dict(), "cache_key": key})
        save_atomically(expert, final)
        shutil.rmtree(snapshots, ignore_errors=True)
        return expert


def save_atomically(expert: Expert, folder: Path) -> None:
    """Save ``expert`` into ``folder`` (replacing what is there) through a temporary folder, so
    that a crash leaves the old folder or the new one, never half of one."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_dir(folder.parent, prefix=f".{folder.name}.")
    try:
        expert.save(tmp)
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    expert.model_path = folder / ACTOR_FILE
