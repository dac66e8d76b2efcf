"""Demonstrations in the community format: Minari datasets in and out.

``--demos minari:DATASET_ID`` reads a dataset from the local Minari data path
(``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets``) as ``D_exp``; nothing is downloaded.
Its observation and action spaces must fit the task's (dict observations are flattened in the
space's key order, as PPO sees them), and a dataset recorded on another task is refused.
``acpstudy demos export`` writes acpstudy demonstrations as a Minari dataset, so that
demonstrations recorded elsewhere — by people, controllers or other agents — and ours drive the
same studies.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from .data import Trajectories
from .errors import DataError
from .tasks import TaskSpec

__all__ = ["MINARI_PREFIX", "export_minari", "is_minari", "load_minari"]

MINARI_PREFIX = "minari:"


def is_minari(source: str | os.PathLike[str]) -> bool:
    return str(source).startswith(MINARI_PREFIX)


def _minari() -> Any:
    try:
        import minari
    except ImportError:  # pragma: no cover - a dependency
        raise DataError("Minari datasets need the minari package with h5py (pip install 'minari[hdf5]')") from None
    return minari


def _name(env_id: str) -> str:
    return re.sub(r"-v\d+$", "", env_id)


def load_minari(dataset_id: str, task: TaskSpec) -> Trajectories:
    """The local Minari dataset ``dataset_id`` as demonstrations of ``task``."""
    minari = _minari()
    dataset_id = dataset_id.removeprefix(MINARI_PREFIX)
    try:
        dataset = minari.load_dataset(dataset_id, download=False)
    except FileNotFoundError:
        from minari.storage.datasets_root_dir import get_dataset_path

        raise DataError(f"Minari dataset {dataset_id!r} is not in the local Minari data path "
                        f"({get_dataset_path()}); acpstudy downloads nothing") from None
    except Exception as exc:  # noqa: BLE001 - a damaged dataset: one line
        raise DataError(f"cannot read Minari dataset {dataset_id!r}: {type(exc).__name__}: {exc}") from None
    env_spec = dataset.spec.env_spec
    if env_spec is not None and _name(env_spec.id) != task.name:
        raise DataError(f"Minari dataset {dataset_id!r} was recorded on {env_spec.id}, not {task.env_id}")
    from .envs import make_env

    env = make_env(task.env_id, flatten=False)
    want_obs, want_act = env.observation_space, env.action_space
    env.close()
    got_obs, got_act = dataset.observation_space, dataset.action_space
    same_keys = not (isinstance(got_obs, spaces.Dict) and isinstance(want_obs, spaces.Dict)) or \
        set(got_obs.spaces) == set(want_obs.spaces)
    if spaces.flatdim(got_obs) != spaces.flatdim(want_obs) or not same_keys:
        raise DataError(f"Minari dataset {dataset_id!r} has observations of {spaces.flatdim(got_obs)} numbers; "
                        f"{task.env_id} has {spaces.flatdim(want_obs)}")
    if not _same_actions(got_act, want_act):
        raise DataError(f"Minari dataset {dataset_id!r} has actions {got_act}; {task.env_id} needs {want_act}")
    obs, act, rew, term, trunc, final = [], [], [], [], [], []
    for ep in dataset.iterate_episodes():
        o = _flat(ep.observations, got_obs)
        n = len(ep.actions)
        if n == 0:
            continue
        obs.append(o[:n])
        final.append(o[n])
        act.append(np.asarray(ep.actions, dtype=np.float32).reshape(n, -1))
        rew.append(np.asarray(ep.rewards, dtype=np.float64))
        te, tr = np.asarray(ep.terminations, bool).copy(), np.asarray(ep.truncations, bool).copy()
        if not (te[-1] or tr[-1]):  # an episode the recorder stopped: cut, as our budgets cut
            tr[-1] = True
        term.append(te)
        trunc.append(tr & ~te)
    if not obs:
        raise DataError(f"Minari dataset {dataset_id!r} holds no steps")
    ends = np.concatenate([t | u for t, u in zip(term, trunc)])
    timesteps = np.zeros(len(ends), dtype=np.int64)
    for i in range(1, len(ends)):
        timesteps[i] = 0 if ends[i - 1] else timesteps[i - 1] + 1
    return Trajectories(
        observations=np.concatenate(obs).astype(np.float32),
        actions=np.concatenate(act),
        rewards=np.concatenate(rew),
        terminated=np.concatenate(term),
        truncated=np.concatenate(trunc),
        timesteps=timesteps,
        env_id=task.env_id,
        source=f"minari:{dataset_id}",
        metadata={"minari": {"dataset_id": dataset_id, "episodes": int(dataset.total_episodes),
                             "algorithm": getattr(dataset.spec, "algorithm_name", None)}},
        final_observations=np.stack(final).astype(np.float32),
    )


def _same_actions(got: spaces.Space[Any], want: spaces.Space[Any]) -> bool:
    """Box actions of the task's shape, or Discrete ones of its size and start."""
    if isinstance(want, spaces.Discrete):
        return isinstance(got, spaces.Discrete) and (int(got.n), int(got.start)) == (int(want.n), int(want.start))
    return isinstance(got, spaces.Box) and got.shape == want.shape


def _minari_actions(actions: np.ndarray, space: spaces.Space[Any]) -> np.ndarray:
    """Our actions ((n, act_dim) float32; a Discrete action as its index in one column) as the
    action space stores them: integers of shape (n,) for Discrete."""
    if isinstance(space, spaces.Discrete):
        indices: np.ndarray = np.rint(actions.reshape(-1)).astype(np.int64)
        return indices
    return actions


def _flat(observations: Any, space: spaces.Space[Any]) -> np.ndarray:
    if isinstance(space, spaces.Dict):  # Minari stores dict observations as dicts of arrays
        n = len(next(iter(observations.values())))
        rows = [np.asarray(spaces.flatten(space, {k: observations[k][i] for k in space.spaces})) for i in range(n)]
        return np.stack(rows)
    arr = np.asarray(observations, dtype=np.float32)
    return arr.reshape(arr.shape[0], -1)


def export_minari(demos: Trajectories, dataset_id: str, task: TaskSpec, *, author: str | None = None,
                  description: str | None = None) -> Path:
    """Write ``demos`` as the local Minari dataset ``dataset_id``; returns its folder.

    Observations are written as PPO sees them (flattened for dict-observation tasks), with a Box
    observation space to match. Refuses to overwrite an existing dataset.
    """
    minari = _minari()
    dataset_id = dataset_id.removeprefix(MINARI_PREFIX)
    if demos.final_observations is None:
        raise DataError("these demonstrations have no final observations (recorded by an older acpstudy); "
                        "collect them again to export them")
    if demos.env_id and demos.env_id != task.env_id:
        raise DataError(f"the demonstrations were recorded on {demos.env_id}, not {task.env_id}")
    if dataset_id in minari.list_local_datasets():
        raise DataError(f"a local Minari dataset {dataset_id!r} exists already; choose another id")
    from minari.data_collector.episode_buffer import EpisodeBuffer

    from .envs import make_env

    env = make_env(task.env_id, flatten=True)
    obs_space = spaces.Box(-np.inf, np.inf, shape=(demos.obs_dim,), dtype=np.float32)
    ends = np.flatnonzero(demos.episode_ends)
    starts = np.concatenate([[0], ends[:-1] + 1])
    buffers = []
    for k, (s, e) in enumerate(zip(starts, ends)):
        o = np.concatenate([demos.observations[s : e + 1], demos.final_observations[k : k + 1]])
        buffers.append(EpisodeBuffer(id=k, observations=o, actions=_minari_actions(demos.actions[s : e + 1],
                                                                                   env.action_space),
                                     rewards=demos.rewards[s : e + 1], terminations=demos.terminated[s : e + 1],
                                     truncations=demos.truncated[s : e + 1], infos={}))
    try:
        dataset = minari.create_dataset_from_buffers(
            dataset_id=dataset_id, buffer=buffers, env=env.spec, algorithm_name=demos.source,
            author=author or "acpstudy", observation_space=obs_space, action_space=env.action_space,
            description=description or f"acpstudy demonstrations of {task.env_id}: {demos.source}",
        )
    except ValueError as exc:
        raise DataError(f"cannot write Minari dataset {dataset_id!r}: {exc}") from None
    finally:
        env.close()
    return Path(dataset.spec.data_path).parent
