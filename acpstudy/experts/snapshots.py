"""Snapshots of a training run: in memory, to step back past an overshoot; on disk, to resume.

An in-memory snapshot holds the networks and optimiser states (torch state dicts for SB3, the
immutable JAX train states for SBX), the step counters, the replay buffer's write position and
the normalisation statistics. Stepping back restores all of them but the random streams, so the
run continues from the snapshot along a new path. Transitions collected after the snapshot are
dropped from the replay buffer by moving its write position back (they are overwritten next);
HER's episode bookkeeping is reset with it. A buffer that wrapped around since the snapshot keeps
what the overshooting path wrote over its oldest entries (buffers here are larger than budgets).

A disk snapshot is a folder: ``model.zip`` (SB3's own save, optimiser states included),
``buffer.npz`` (only the filled part of the replay buffer, compressed, next observations only at
episode ends; optional on resume),
``vecnormalize.pkl`` and ``state.json`` (the search state). It is written to a temporary folder and
renamed into place, so a killed process leaves the previous snapshot intact.

A buffer too large to commit (Humanoid's: 348 float64 observations a step, about 2 KB compressed,
so 500 MB at 250k steps against a 512 MB limit per submission) travels to the next machine as
``buffer-tail.npz``: its newest transitions only (:func:`write_buffer_tail`, ``acpstudy experts
pack``), observations rounded to float32, which is all the networks ever see of them (SB3 casts
them to float32 tensors, SBX's JAX arrays are float32). A resume without ``buffer.npz`` loads the
tail and goes on updating at once; without either it refills with the policy.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ExpertError
from ..fileio import replacing, temp_dir

__all__ = ["BUFFER_FILE", "TAIL_FILE", "BufferTail", "MemorySnapshot", "load_buffer", "load_snapshot_buffer",
           "read_disk_snapshot", "save_buffer", "snapshot_buffer_kind", "write_buffer_tail",
           "write_disk_snapshot"]

BUFFER_FILE, TAIL_FILE = "buffer.npz", "buffer-tail.npz"


def _is_sbx(model: Any) -> bool:
    return type(model).__module__.startswith("sbx")


@dataclass
class MemorySnapshot:
    steps: int
    n_updates: int
    weights: dict[tuple[str, str], Any]
    buffer_pos: int | None
    buffer_full: bool | None
    obs_rms: Any
    ret_rms: Any

    @classmethod
    def take(cls, model: Any, vec_normalize: Any) -> MemorySnapshot:
        weights: dict[tuple[str, str], Any] = {}
        if _is_sbx(model):
            from flax.training.train_state import TrainState

            weights.update({("policy", k): v for k, v in vars(model.policy).items() if isinstance(v, TrainState)})
            weights.update({("model", k): v for k, v in vars(model).items() if isinstance(v, TrainState)})
        else:
            names, variables = model._get_torch_save_params()
            for name in names:
                weights[("state_dict", name)] = copy.deepcopy(_resolve(model, name).state_dict())
            for name in variables:
                weights[("tensor", name)] = _resolve(model, name).detach().clone()
        buffer = getattr(model, "replay_buffer", None)
        return cls(
            steps=int(model.num_timesteps),
            n_updates=int(getattr(model, "_n_updates", 0)),
            weights=weights,
            buffer_pos=None if buffer is None else int(buffer.pos),
            buffer_full=None if buffer is None else bool(buffer.full),
            obs_rms=copy.deepcopy(getattr(vec_normalize, "obs_rms", None)),
            ret_rms=copy.deepcopy(getattr(vec_normalize, "ret_rms", None)),
        )

    def restore(self, model: Any, vec_normalize: Any) -> None:
        for (kind, name), value in self.weights.items():
            if kind == "policy":
                setattr(model.policy, name, value)
            elif kind == "model":
                setattr(model, name, value)
            elif kind == "state_dict":
                _resolve(model, name).load_state_dict(copy.deepcopy(value))
            else:
                _resolve(model, name).data.copy_(value)
        model.num_timesteps = self.steps
        if hasattr(model, "_n_updates"):
            model._n_updates = self.n_updates
        buffer = getattr(model, "replay_buffer", None)
        if buffer is not None and self.buffer_pos is not None:
            _rewind_buffer(buffer, self.buffer_pos, bool(self.buffer_full))
        if vec_normalize is not None:
            if self.obs_rms is not None:
                vec_normalize.obs_rms = copy.deepcopy(self.obs_rms)
            if self.ret_rms is not None:
                vec_normalize.ret_rms = copy.deepcopy(self.ret_rms)


def _resolve(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _rewind_buffer(buffer: Any, pos: int, full: bool) -> None:
    current = int(buffer.pos)
    if hasattr(buffer, "ep_length"):  # HER: forget the episodes written after the snapshot
        if not buffer.full and current >= pos:
            buffer.ep_length[pos:current] = 0
            buffer.ep_start[pos:current] = 0
        buffer._current_ep_start[:] = pos
    buffer.pos, buffer.full = pos, full or bool(buffer.full and current < pos)


# -- replay buffers on disk --------------------------------------------------------------------

_BUFFER_SCALARS = ("pos", "full")


def _successors(buffer: Any, n: int) -> np.ndarray:
    """Where each filled slot's successor (the next step of the same environment) is stored: its
    index, or -1 for the newest slot, whose next step is not written yet."""
    nxt: np.ndarray = (np.arange(n) + 1) % int(buffer.buffer_size)
    nxt[(int(buffer.pos) - 1) % buffer.buffer_size if buffer.full else n - 1] = -1
    return nxt


def _observation_pairs(buffer: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(observations, next observations) of a plain buffer (key "") or per key of a dict/HER one."""
    obs, nxt = buffer.observations, getattr(buffer, "next_observations", None)  # None: memory-optimised
    if isinstance(obs, np.ndarray) and isinstance(nxt, np.ndarray):
        return {"": (obs, nxt)} if obs.shape == nxt.shape else {}
    if isinstance(obs, dict) and isinstance(nxt, dict):
        return {f"//{k}": (obs[k], nxt[k]) for k in obs if k in nxt and obs[k].shape == nxt[k].shape}
    return {}


def _compact_next(buffer: Any, n: int) -> dict[str, np.ndarray]:
    """The next observations without what the observations already hold: within an episode the
    next observation of step i is the observation of step i + 1, so only the rows where they
    differ (episode ends, the newest step) are kept. Exact; halves Ant's snapshot."""
    arrays: dict[str, np.ndarray] = {}
    if n == 0:
        return arrays
    succ = _successors(buffer, n)
    has = succ >= 0
    for key, (obs, nxt_obs) in _observation_pairs(buffer).items():
        same = np.zeros(nxt_obs[:n].shape[:2], dtype=bool)  # (steps, environments)
        if has.any():
            same[has] = (nxt_obs[:n][has] == obs[succ[has]]).reshape(int(has.sum()), obs.shape[1], -1).all(axis=2)
        arrays[f"__next_differs{key}"], arrays[f"__next_rows{key}"] = ~same, nxt_obs[:n][~same]
    return arrays


def _expand_next(buffer: Any, n: int, f: Any) -> None:
    succ = _successors(buffer, n)
    has = succ >= 0
    for key, (obs, target) in _observation_pairs(buffer).items():
        if f"__next_differs{key}" not in f.files:
            continue
        differs, rows = f[f"__next_differs{key}"], f[f"__next_rows{key}"]
        if differs.shape != target[:n].shape[:2] or rows.shape[1:] != target.shape[2:]:
            raise ExpertError(f"replay buffer does not fit the model's (next_observations{key}: {rows.shape})")
        target[:n][has] = obs[succ[has]]
        target[:n][differs] = rows


def save_buffer(buffer: Any, path: Path) -> None:
    """The filled part of an SB3 replay buffer (plain, dict or HER) as a compressed ``.npz``; the
    next observations only where they are not the following step's observations."""
    n = buffer.buffer_size if buffer.full else int(buffer.pos)
    arrays: dict[str, np.ndarray] = {"__pos": np.array(buffer.pos), "__full": np.array(buffer.full)}
    compact = _compact_next(buffer, n)
    arrays.update(compact)
    for name, value in vars(buffer).items():
        if isinstance(value, np.ndarray) and value.dtype == object:
            continue  # HER's per-step info dicts: a pickle, which a snapshot never loads; resumed as {}
        if name == "next_observations" and "__next_rows" in compact:
            continue
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == buffer.buffer_size:
            arrays[name] = value[:n]
        elif isinstance(value, dict) and value and all(isinstance(v, np.ndarray) for v in value.values()):
            for key, v in value.items():
                compacted = name == "next_observations" and f"__next_rows//{key}" in compact
                if v.shape[0] == buffer.buffer_size and not compacted:
                    arrays[f"{name}//{key}"] = v[:n]
        elif name == "_current_ep_start":
            arrays[name] = np.asarray(value)
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]


def load_buffer(buffer: Any, path: Path) -> None:
    with np.load(path, allow_pickle=False) as f:
        for name in f.files:
            if name.startswith("__"):
                continue
            try:
                data = f[name]
            except ValueError:  # an object array (HER's infos) an older snapshot pickled: left empty
                if isinstance(getattr(buffer, name, None), np.ndarray) and getattr(buffer, name).dtype == object:
                    continue
                raise
            if "//" in name:
                attr, key = name.split("//", 1)
                target = getattr(buffer, attr)[key]
            elif name == "_current_ep_start":
                buffer._current_ep_start[:] = data
                continue
            else:
                target = getattr(buffer, name)
            if target.shape[1:] != data.shape[1:] or data.shape[0] > target.shape[0]:
                raise ExpertError(f"replay buffer {str(path)!r} does not fit the model's ({name}: {data.shape})")
            target[: data.shape[0]] = data
        buffer.pos, buffer.full = int(f["__pos"]), bool(f["__full"])
        # after the observations: the next ones are made from them
        _expand_next(buffer, buffer.buffer_size if buffer.full else int(buffer.pos), f)


@dataclass(frozen=True)
class BufferTail:
    """What :func:`write_buffer_tail` kept."""

    transitions: int  #: transitions in the tail
    of: int  #: transitions in the whole buffer
    bytes: int  #: size of ``buffer-tail.npz``
    buffer_bytes: int  #: size of ``buffer.npz``


def write_buffer_tail(directory: Path, transitions: int) -> BufferTail:
    """Write the newest ``transitions`` of the snapshot's ``buffer.npz`` to ``buffer-tail.npz`` beside
    it (plain replay buffers; HER's episode bookkeeping is not cut, Fetch's buffers are small).

    The buffer is rebuilt as an SB3 ``ReplayBuffer`` (its next observations expanded by
    :func:`load_buffer`), its slots copied in the order they were written, oldest of the kept first,
    into a buffer of the tail's size, and saved by :func:`save_buffer`.
    """
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer

    src = directory / BUFFER_FILE
    if not src.is_file():
        raise ExpertError(f"{str(src)!r} is missing: no snapshot with a replay buffer to cut a tail from")
    try:
        with np.load(src, allow_pickle=False) as f:
            if any("//" in n for n in f.files) or "ep_length" in f.files:
                raise ExpertError(f"{str(src)!r} is a dict or HER buffer: commit it whole (git add -f)")
            obs, actions = f["observations"], f["actions"]
            pos, full = int(f["__pos"]), bool(f["__full"])
    except ExpertError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged file: one clear error
        raise ExpertError(f"replay buffer {str(src)!r} is unreadable ({type(exc).__name__}: {exc})") from None
    n, n_envs = obs.shape[:2]

    def buffer(size: int, obs_dtype: Any) -> Any:
        return ReplayBuffer(size, spaces.Box(-np.inf, np.inf, obs.shape[2:], obs_dtype),
                            spaces.Box(-np.inf, np.inf, actions.shape[2:], actions.dtype), n_envs=n_envs)

    whole = buffer(n, obs.dtype)
    load_buffer(whole, src)
    order = (np.arange(n) + pos) % n if full else np.arange(n)  # oldest first
    keep = order[-transitions:]
    tail = buffer(len(keep), np.float32 if obs.dtype == np.float64 else obs.dtype)
    for name, value in vars(whole).items():
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n:
            getattr(tail, name)[:] = value[keep]
    tail.pos, tail.full = len(keep), False
    with replacing(directory / TAIL_FILE, suffix=".npz") as tmp:
        save_buffer(tail, tmp)
    return BufferTail(len(keep), n, (directory / TAIL_FILE).stat().st_size, src.stat().st_size)


_BUFFER_KINDS = {"whole": BUFFER_FILE, "tail": TAIL_FILE}  # in the order a resume prefers them


def snapshot_buffer_kind(directory: Path) -> str:
    """Which replay buffer the snapshot in ``directory`` holds: "whole" (``buffer.npz``), "tail"
    (``buffer-tail.npz``, the newest transitions only) or "none"."""
    return next((kind for kind, name in _BUFFER_KINDS.items() if (directory / name).is_file()), "none")


def load_snapshot_buffer(buffer: Any, directory: Path) -> str:
    """Fill ``buffer`` from the snapshot in ``directory``; its :func:`snapshot_buffer_kind`."""
    kind = snapshot_buffer_kind(directory)
    if kind != "none":
        load_buffer(buffer, directory / _BUFFER_KINDS[kind])
    return kind


# -- the snapshot folder -----------------------------------------------------------------------


def write_disk_snapshot(directory: Path, model: Any, vec_normalize: Any, state: dict[str, Any]) -> None:
    """Write a resumable snapshot to ``directory`` atomically (the old one stays until the new is whole)."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_dir(directory.parent, prefix=f".{directory.name}.")
    try:
        model.save(tmp / "model.zip")
        buffer = getattr(model, "replay_buffer", None)
        if buffer is not None:
            save_buffer(buffer, tmp / BUFFER_FILE)
        if vec_normalize is not None:
            vec_normalize.save(str(tmp / "vecnormalize.pkl"))
        (tmp / "state.json").write_text(json.dumps(state, indent=1))
        old = directory.with_name(f".{directory.name}.old")
        if directory.exists():
            shutil.rmtree(old, ignore_errors=True)
            os.replace(directory, old)
        os.replace(tmp, directory)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_disk_snapshot(directory: Path) -> dict[str, Any] | None:
    """The search state of the snapshot in ``directory`` (None: there is none).

    A folder that exists but cannot be read is an :class:`ExpertError`: it is never silently
    trained over, since it may hold hours of training.
    """
    state_file = directory / "state.json"
    if not directory.exists():
        return None
    try:
        state = json.loads(state_file.read_text())
        if not (directory / "model.zip").is_file():
            raise FileNotFoundError("model.zip is missing")
        if not isinstance(state, dict) or "steps" not in state:
            raise ValueError("state.json holds no training state")
    except (OSError, ValueError) as exc:
        raise ExpertError(
            f"expert snapshot {str(directory)!r} is unreadable ({type(exc).__name__}: {exc}); "
            "delete it to train from scratch"
        ) from None
    return state
