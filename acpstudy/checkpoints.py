"""Mid-seed checkpoints of fine-tuning: a stopped seed resumes where it was, not from step 0.

A Table I seed of Hopper or Walker2d fine-tunes for an hour or more; a session's end or a killed
worker used to cost all of it. With checkpointing on, :func:`~acpstudy.finetune.fine_tune` saves,
at most every ``every_seconds`` (after a PPO update, never inside one):

* ``policy-<steps>.pt``: the policy's weights, its Adam state and torch's random state;
* ``state.json`` (written last, atomically; it names the ``.pt`` file and its sha256): the step
  and update counters, the schedule (evaluations so far, the frozen phase, the actor's updates),
  the ``VecNormalize`` statistics and numpy's random state.

A run of the same pipeline configuration (same seed included: the folder is named by the
configuration's hash, :func:`checkpoint_dir`) finds the folder and continues from it. The
environments start new episodes there, so a resumed seed is not bit-identical to an uninterrupted
one; its record lists the steps it resumed at (``resumed_at``). A finished (or pruned) seed's
folder is removed. An unreadable checkpoint is a one-line :class:`CheckpointError` and is left
as it is, never silently overwritten: remove it to run the seed from the start.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .errors import AcpStudyError
from .fileio import replacing

if TYPE_CHECKING:
    from .pipelines import PipelineConfig

__all__ = ["CHECKPOINT_EVERY", "STATE_FILE", "CheckpointError", "CheckpointFolder", "Checkpointing", "checkpoint_dir",
           "config_key", "parse_checkpoint_dir", "seed_checkpointing"]

log = logging.getLogger(__name__)

STATE_FILE = "state.json"
FORMAT = 1
#: Default seconds between two checkpoints of a seed: a stop loses at most this much fine-tuning.
CHECKPOINT_EVERY = 300
#: Hex digits of the configuration hash in a checkpoint folder's name (:func:`config_key`).
KEY_LENGTH = 16


class CheckpointError(AcpStudyError):
    """A checkpoint that exists but cannot be used (unreadable, damaged, or of another run)."""


@dataclass(frozen=True)
class Checkpointing:
    """Where one seed's fine-tuning checkpoints go, and how often (seconds of wall time)."""

    directory: Path
    every_seconds: float = CHECKPOINT_EVERY
    key: str = ""  #: the configuration hash the checkpoint must carry

    def exists(self) -> bool:
        return (self.directory / STATE_FILE).is_file()

    def load(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The saved ``(state, tensors)``; :class:`CheckpointError` if either is unusable."""
        import torch as th

        path = self.directory / STATE_FILE
        try:
            state = json.loads(path.read_text())
            if not isinstance(state, dict) or state.get("format") != FORMAT:
                raise ValueError(f"not a format-{FORMAT} checkpoint")
            tensors_file = self.directory / str(state["tensors"])
            data = tensors_file.read_bytes()
            if hashlib.sha256(data).hexdigest() != state["tensors_sha256"]:
                raise ValueError(f"{tensors_file.name} does not match the sha256 in {STATE_FILE}")
            tensors = th.load(tensors_file, map_location="cpu", weights_only=True)
            if not isinstance(tensors, dict):
                raise ValueError(f"{tensors_file.name} holds no state dictionaries")
        except (OSError, ValueError, KeyError, TypeError, RuntimeError) as exc:
            raise CheckpointError(f"checkpoint {str(self.directory)!r} is unreadable ({_one_line(exc)}); "
                                  "remove it to run the seed from the start") from None
        if self.key and state.get("key") != self.key:
            raise CheckpointError(f"checkpoint {str(self.directory)!r} belongs to another configuration "
                                  f"({state.get('key')!r}, not {self.key!r}); remove it to run the seed from the start")
        return state, tensors

    def save(self, state: dict[str, Any], tensors: dict[str, Any]) -> None:
        """Write a checkpoint; the previous one stays valid until the new ``state.json`` replaces it."""
        import torch as th

        self.directory.mkdir(parents=True, exist_ok=True)
        name = f"policy-{int(state['steps'])}.pt"
        with replacing(self.directory / name) as tmp:  # 0644: workers of other users read it
            th.save(tensors, tmp)
            digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
        record = {**state, "format": FORMAT, "key": self.key, "tensors": name, "tensors_sha256": digest}
        with replacing(self.directory / STATE_FILE) as tmp:
            tmp.write_text(json.dumps(record))
        for old in self.directory.glob("policy-*.pt"):
            if old.name != name:
                old.unlink(missing_ok=True)

    def remove(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def config_key(config: dict[str, Any]) -> str:
    """The hash that names one pipeline configuration's checkpoints (its seed included)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:KEY_LENGTH]


def seed_checkpointing(config: PipelineConfig, root: str | os.PathLike[str],
                       every: float = CHECKPOINT_EVERY) -> Checkpointing:
    """Where the fine-tuning checkpoints of ``config`` (one seed) go below ``root``."""
    described = config.to_dict()
    return Checkpointing(checkpoint_dir(root, config.task.env_id, config.method.value, described),
                         every_seconds=every, key=config_key(described))


def checkpoint_dir(root: str | os.PathLike[str], env_id: str, method: str, config: dict[str, Any]) -> Path:
    """``<root>/<task>-<method>-seed<seed>-<hash>``: one folder per configuration and seed."""
    return Path(root) / f"{env_id}-{method}-seed{config.get('seed')}-{config_key(config)}"


_FOLDER = re.compile(rf"(?P<task>.+)-(?P<method>[a-z]+)-seed(?P<seed>\d+)-[0-9a-f]{{{KEY_LENGTH}}}")


class CheckpointFolder(NamedTuple):
    """What a :func:`checkpoint_dir` name says: the task, the pipeline and the seed."""

    task: str
    method: str
    seed: int


def parse_checkpoint_dir(name: str) -> CheckpointFolder | None:
    """The inverse of :func:`checkpoint_dir` on a folder's name; None for a name it does not make."""
    named = _FOLDER.fullmatch(name)
    return None if named is None else CheckpointFolder(named["task"], named["method"], int(named["seed"]))


def numpy_random_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": np.asarray(keys).tolist(), "pos": int(pos), "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached)}


def set_numpy_random_state(d: dict[str, Any]) -> None:
    np.random.set_state((str(d["name"]), np.asarray(d["keys"], dtype=np.uint32), int(d["pos"]),
                         int(d["has_gauss"]), float(d["cached_gaussian"])))


def running_stats(rms: Any) -> dict[str, Any] | None:
    """SB3's ``RunningMeanStd`` as JSON (floats round-trip exactly)."""
    if rms is None:
        return None
    return {"mean": _floats(rms.mean), "var": _floats(rms.var), "count": float(rms.count)}


def _floats(a: Any) -> Any:
    return np.asarray(a, dtype=np.float64).tolist()


def set_running_stats(rms: Any, d: dict[str, Any] | None) -> None:
    if rms is None or d is None:
        return
    rms.mean = np.asarray(d["mean"], dtype=np.float64).reshape(np.shape(rms.mean))
    rms.var = np.asarray(d["var"], dtype=np.float64).reshape(np.shape(rms.var))
    rms.count = float(d["count"])


# -- a fine-tuning schedule's state (acpstudy.finetune._Schedule) --------------------------------------


def capture(schedule: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(state, tensors)`` of a fine-tuning schedule and its model, after a PPO update."""
    import time

    import torch as th

    model = schedule.model
    venv = model.get_vec_normalize_env()
    state = {
        "steps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "schedule": {name: getattr(schedule, name) for name in schedule.FIELDS},
        "curve": [dataclasses.asdict(p) for p in schedule.curve],
        "early": [dataclasses.asdict(u) for u in schedule.early],
        "resumed_at": list(schedule.resumed_at),
        "wall_seconds": schedule.wall_before + time.perf_counter() - schedule.started,
        "obs_rms": None if venv is None else running_stats(venv.obs_rms),
        "ret_rms": None if venv is None else running_stats(venv.ret_rms),
        "numpy_random": numpy_random_state(),
    }
    policy = model.policy
    tensors = {"policy": policy.state_dict(), "optimizer": policy.optimizer.state_dict(),
               "torch_random": th.get_rng_state()}
    return state, tensors


def restore(schedule: Any, state: dict[str, Any], tensors: dict[str, Any], curve_point: type,
            update_stats: type) -> None:
    """Put a schedule and its model back where :func:`capture` found them: weights, Adam state,
    counters, evaluations, ``VecNormalize`` statistics, random states."""
    import torch as th

    model = schedule.model
    where = schedule.checkpointing.directory if schedule.checkpointing is not None else "?"
    try:
        model.policy.load_state_dict(tensors["policy"], strict=True)
        model.policy.optimizer.load_state_dict(tensors["optimizer"])
        for name in schedule.FIELDS:
            setattr(schedule, name, state["schedule"][name])
        schedule.curve = [curve_point(**p) for p in state["curve"]]
        schedule.early = [update_stats(**u) for u in state["early"]]
        venv = model.get_vec_normalize_env()
        if venv is not None:
            set_running_stats(venv.obs_rms, state["obs_rms"])
            set_running_stats(venv.ret_rms, state["ret_rms"])
        steps = int(state["steps"])
        model.num_timesteps = steps
        model._n_updates = int(state["n_updates"])
        schedule.resumed_at = [*map(int, state["resumed_at"]), steps]
        schedule.wall_before = float(state["wall_seconds"])
        th.set_rng_state(tensors["torch_random"])
        set_numpy_random_state(state["numpy_random"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"checkpoint {str(where)!r} does not fit this run ({_one_line(exc)[:200]}); "
                              "remove it to run the seed from the start") from None
    log.info("resumed from the checkpoint at %d steps (%d updates): %s", steps, schedule.updates, where)
