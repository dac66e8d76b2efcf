"""The expert bank: one in-window expert per paper task, trained here and shipped in the repository.

``<bank>/<env_id>/policy.npz`` and ``meta.json`` are what demonstrations and ``--expert`` need;
``<bank>/.snapshots/<env_id>/`` holds the resumable state of a training still under way (its
replay buffer, ``buffer.npz``, stays out of git: resumed from the repository alone, an off-policy
run refills its buffer before it updates again).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ExpertError, TaskError
from ..tasks import DISCRETE_TASKS, PAPER_TASKS, get_task
from .record import META_FILE, ExpertConfig, ExpertInfo
from .snapshots import snapshot_buffer_kind
from .store import bank_dir, expert_fingerprint, save_atomically, train_expert

__all__ = ["BankEntry", "bank_entries", "default_bank", "train_into_bank"]


@dataclass(frozen=True)
class BankEntry:
    task: str
    status: str  #: "shipped", "training" (a snapshot exists), "none", or "no target"
    algo: str
    backend: str
    info: ExpertInfo | None
    snapshot_steps: int | None
    #: an off-policy training's snapshot: its replay buffer "whole" (resumes exactly), a "tail"
    #: (``experts pack``) or "none" (refilled with the policy on resume); None: no such snapshot
    snapshot_buffer: str | None
    target: float | None
    expert_target: float | None
    fingerprint_matches: bool

    @property
    def normalised(self) -> float | None:
        """The expert's normalised return against the task's *current* G_tar (the record's own
        holds the target it was trained for, which a registry change can leave behind)."""
        i = self.info
        if i is None or i.achieved_return is None:
            return None
        w = i.window or {}
        if self.target is None or "baseline" not in w or math.isclose(float(w.get("target", math.nan)), self.target):
            return i.normalised
        span = self.target - float(w["baseline"])
        return None if span <= 0 else (i.achieved_return - float(w["baseline"])) / span

    @property
    def in_window(self) -> bool | None:
        i, x = self.info, self.normalised
        if i is None:
            return None
        if x is None:  # G_tar no longer lies above the record's R_0
            return False
        w = i.window or {}
        if "fraction" not in w or "width" not in w:
            return i.in_window
        return bool(float(w["fraction"]) <= x <= float(w["fraction"]) + float(w["width"]))

    def to_dict(self) -> dict[str, Any]:
        i = self.info
        return {
            "task": self.task,
            "status": self.status,
            "algo": self.algo,
            "backend": self.backend,
            "snapshot_buffer": self.snapshot_buffer,
            "training_steps": None if i is None else i.training_steps,
            "spent_steps": None if i is None else i.spent_steps,
            "wall_seconds": None if i is None else i.wall_seconds,
            "return": None if i is None else i.achieved_return,
            "return_std": None if i is None else i.achieved_std,
            "episodes": None if i is None else i.final_episodes,
            "expert_target": self.expert_target,
            "window_high": None if i is None or not i.window else i.window["high"],
            "target": self.target,
            "normalised": self.normalised,
            "in_window": self.in_window,
            "overshoots": None if i is None else i.overshoots,
            "sha256": None if i is None else i.file_sha256,
            "recipe_matches": self.fingerprint_matches,
            "snapshot_steps": self.snapshot_steps,
            "recheck": None if i is None else i.recheck,
            "holdout": None if i is None else i.holdout,
        }


def default_bank() -> Path:
    bank = bank_dir()
    if bank is None:
        raise ExpertError("no expert bank: $ACPSTUDY_EXPERT_BANK is 'none' and no bank=PATH was given")
    return bank


def bank_entries(bank: Path | None = None, config: ExpertConfig | None = None) -> list[BankEntry]:
    """Every registry task (the paper's, then the discrete ones) with what the bank holds for it,
    then the tasks of the user's own the bank holds (``experts train --target``), by name."""
    bank = bank or default_bank()
    config = config or ExpertConfig()
    registry = (*PAPER_TASKS, *DISCRETE_TASKS)
    own = sorted(p.name for p in bank.iterdir() if p.name not in registry and not p.name.startswith(".")
                 and (p / META_FILE).is_file()) if bank.is_dir() else []
    rows = []
    for env_id in (*registry, *own):
        folder, snap = bank / env_id, bank / ".snapshots" / env_id
        info = None
        if (folder / META_FILE).is_file():
            info = ExpertInfo.from_dict(json.loads((folder / META_FILE).read_text()))
        # a task of the user's own: at the G_tar its expert was trained for (its record's window)
        target = None if env_id in registry or info is None else (info.window or {}).get("target")
        try:
            task = get_task(env_id, target_return=None if target is None else float(target))
        except TaskError as exc:  # a module:EnvId whose module is not importable here: listed, not taken
            assert info is not None  # registry tasks always resolve
            rows.append(BankEntry(task=env_id, status=f"unavailable ({exc})", algo=info.algo, backend=info.backend,
                                  info=info, snapshot_steps=None, snapshot_buffer=None, target=target,
                                  expert_target=info.target_return, fingerprint_matches=False))
            continue
        algo = config.algo or task.expert_algo
        snapshot_steps = snapshot_buffer = None
        if (snap / "state.json").is_file():
            snapshot_steps = int(json.loads((snap / "state.json").read_text()).get("steps", 0))
            if algo != "ppo":
                snapshot_buffer = snapshot_buffer_kind(snap)
        matches = False
        if task.target_return is None:
            status = "no target"
        else:
            matches = info is not None and info.fingerprint == expert_fingerprint(task, config)
            status = "shipped" if info is not None else "training" if snapshot_steps is not None else "none"
        rows.append(BankEntry(
            task=env_id, status=status, algo=algo if info is None else info.algo,
            backend="" if info is None else info.backend, info=info, snapshot_steps=snapshot_steps,
            snapshot_buffer=snapshot_buffer,
            target=task.target_return, expert_target=None if info is None else info.target_return,
            fingerprint_matches=matches,
        ))
    return rows


def train_into_bank(env_id: str, config: ExpertConfig | None = None, *, bank: Path | None = None,
                    replace: bool = False, progress: bool = True, target_return: float | None = None,
                    r_max: float | None = None) -> ExpertInfo:
    """Train (or resume) the expert of ``env_id`` and put it in the bank. A task outside the
    registry (a Gymnasium id, or ``module:EnvId``) needs ``target_return``, its G_tar, as a study
    of it does; a study at that G_tar then takes the bank's expert, on any machine."""
    bank = bank or default_bank()
    config = config or ExpertConfig()
    task = get_task(env_id, target_return=target_return, r_max=r_max)
    folder = bank / task.env_id
    fingerprint = expert_fingerprint(task, config)
    if (folder / META_FILE).is_file():
        old = ExpertInfo.from_dict(json.loads((folder / META_FILE).read_text()))
        if old.fingerprint == fingerprint:
            return old
        if not replace:
            raise ExpertError(f"the bank already holds another {task.env_id} expert ({folder}); pass replace=True")
    snapshots = bank / ".snapshots" / task.env_id
    expert = train_expert(task, config, snapshot_dir=snapshots, progress=progress)
    expert.info = ExpertInfo.from_dict({**expert.info.to_dict(), "source": "bank", "cache_key": ""})
    save_atomically(expert, folder)
    shutil.rmtree(snapshots, ignore_errors=True)
    return expert.info

