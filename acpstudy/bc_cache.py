"""Behavioural cloning, computed once per input.

BC is the longest stage of AP, PIRL and ACP on the paper's tasks with many demonstrations
(InvertedDoublePendulum: 200 epochs over 10.4k pairs, about a minute on one core), and it is
repeated unchanged by every trial or seed that varies only what comes after it: the fine-tuning
guards, PPO's learning rate, n_rol. Its inputs determine its output exactly (the fit draws from
its own seeded generator, never from a global one; torch runs on one thread), so the cloned
weights are stored under a key of everything they depend on and loaded instead of refitted:

* the freshly built policy's parameters (its architecture and its seeded initialisation),
* the demonstrations' observations and actions, the observation statistics,
* the BC configuration and seed, and the torch version.

A hit gives the same weights and the same :class:`~acpstudy.pretraining.FitReport` as the fit
it replaces (its wall time is the original fit's). Entries live in ``<cache_dir>/bc/`` and are
written atomically; an unreadable entry is refitted and replaced, with a warning (it is derived
data: nothing is lost).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy

from .config import BCConfig
from .data import Trajectories
from .fileio import replacing
from .normalization import Normalizer
from .pretraining import FitReport, behavioural_cloning

__all__ = ["bc_key", "cached_behavioural_cloning"]

log = logging.getLogger(__name__)

#: bump when the BC objective or the entry format changes: old entries are then never read
_FORMAT = 1


def bc_key(
    policy: ActorCriticPolicy, demonstrations: Trajectories, normalizer: Normalizer, config: BCConfig, seed: int
) -> str:
    """The cache key of ``behavioural_cloning(policy, demonstrations, normalizer, config, seed=seed)``."""
    h = hashlib.sha256()
    h.update(json.dumps({"format": _FORMAT, "torch": th.__version__, "seed": seed, "bc": asdict(config)}).encode())
    h.update(type(policy).__qualname__.encode())
    for name, tensor in policy.state_dict().items():
        h.update(name.encode())
        h.update(str(tuple(tensor.shape)).encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    for array in (demonstrations.observations, demonstrations.actions):
        a = np.ascontiguousarray(array)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    rms = normalizer.obs_rms
    if rms is not None:
        h.update(np.asarray(rms.mean, dtype=np.float64).tobytes())
        h.update(np.asarray(rms.var, dtype=np.float64).tobytes())
    h.update(f"{normalizer.clip_obs}".encode())
    return h.hexdigest()[:24]


def cached_behavioural_cloning(
    policy: ActorCriticPolicy,
    demonstrations: Trajectories,
    normalizer: Normalizer,
    config: BCConfig,
    *,
    seed: int,
    cache_dir: Path | None,
) -> tuple[FitReport, bool]:
    """:func:`~acpstudy.pretraining.behavioural_cloning`, from ``cache_dir`` when it holds the
    result for these exact inputs (``cache_dir=None``: always fit). Returns the report and
    whether it came from the cache."""
    if cache_dir is None:
        return behavioural_cloning(policy, demonstrations, normalizer, config, seed=seed), False
    path = cache_dir / "bc" / f"{bc_key(policy, demonstrations, normalizer, config, seed)}.pt"
    if path.exists():
        try:
            entry = th.load(path, map_location="cpu", weights_only=True)
            policy.load_state_dict(entry["state_dict"])
            report = FitReport(**json.loads(entry["report"]))
        except Exception as exc:  # a damaged entry: refit (derived data, nothing is lost)
            log.warning("BC cache entry %s is unreadable (%s); fitting again", path, exc)
        else:
            policy.set_training_mode(False)
            return report, True
    report = behavioural_cloning(policy, demonstrations, normalizer, config, seed=seed)
    _save(path, {"state_dict": policy.state_dict(), "report": json.dumps(asdict(report))})
    return report, False


def _save(path: Path, entry: dict[str, Any]) -> None:
    with replacing(path) as tmp:
        th.save(entry, tmp)
