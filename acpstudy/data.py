"""Typed datasets of environment steps, discounted returns and the extended step limit.

``D_exp`` (expert demonstrations) and ``D_rol`` (rollouts of the BC policy) are both
:class:`Trajectories`: steps ``(s_t, a_t, r_{t+1})`` of consecutive episodes, with the reason
each episode ended kept apart — ``terminated`` (a terminal state) and ``truncated`` (a time limit,
or the step budget cutting the last episode).
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError, DataError
from .fileio import replacing

__all__ = ["Trajectories", "discounted_returns", "extended_step_limit", "load_trajectories"]

_FORMAT = "acpstudy.trajectories/1"


def extended_step_limit(time_limit: int, gamma: float, tau: float, r_max: float) -> int:
    """The paper's extended step limit (Eq. ``eq:extended_step_limit``).

    ``T_ext = ceil(T + ln(tau * (1 - gamma) / r_max) / ln(gamma))``: rolling out to ``T_ext`` and
    keeping only ``t < T`` bounds the truncation error of every kept return by ``tau``, since the
    tail beyond ``T_ext`` is at most ``r_max * gamma^(T_ext - T) / (1 - gamma)``. Valid only for
    ``0 < tau <= r_max / (1 - gamma)``.
    """
    if time_limit < 1:
        raise ConfigError(f"time limit T must be >= 1, got {time_limit}")
    if not 0.0 < gamma < 1.0:
        raise ConfigError(f"the extended step limit needs 0 < gamma < 1, got gamma={gamma}")
    if not (math.isfinite(r_max) and r_max > 0):
        raise ConfigError(f"r_max must be a finite number > 0, got {r_max}")
    bound = r_max / (1.0 - gamma)
    if not (math.isfinite(tau) and 0.0 < tau <= bound * (1 + 1e-12)):
        raise ConfigError(f"tau must lie in (0, r_max/(1-gamma)] = (0, {bound:.6g}], got {tau}")
    extra = math.log(min(tau * (1.0 - gamma) / r_max, 1.0)) / math.log(gamma)
    # Guard against 1e-12 float noise turning an exact integer into the next one up.
    return int(math.ceil(time_limit + extra - 1e-9))


def discounted_returns(rewards: np.ndarray, episode_ends: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = sum_{k=t}^{T-1} gamma^(k-t) r_{k+1}`` for every step, restarting at each episode end.

    ``rewards[i]`` is the reward after step ``i``; ``episode_ends[i]`` is True at the last step of
    an episode (terminated or truncated alike: nothing is bootstrapped, as in the paper's Eq. 1).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    ends = np.asarray(episode_ends, dtype=bool)
    if rewards.shape != ends.shape or rewards.ndim != 1:
        raise DataError(f"rewards {rewards.shape} and episode_ends {ends.shape} must be 1-D of equal length")
    if not 0.0 <= gamma <= 1.0:
        raise ConfigError(f"gamma must lie in [0, 1], got {gamma}")
    out = np.empty_like(rewards)
    running = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        if ends[i]:
            running = 0.0
        running = rewards[i] + gamma * running
        out[i] = running
    return out


def _episode_ends(terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
    ended: np.ndarray = np.logical_or(terminated, truncated)
    return ended


@dataclass(frozen=True)
class Trajectories:
    """Consecutive episodes of one task, step by step.

    The arrays share their first axis ``n`` (steps). Episodes lie back to back; each ends at a
    step where ``terminated`` or ``truncated`` is True, and the last step always ends one.
    """

    observations: np.ndarray  #: (n, obs_dim) float32, raw (unnormalised, dicts flattened)
    actions: np.ndarray  #: (n, act_dim) float32, the action executed
    rewards: np.ndarray  #: (n,) float64, r_{t+1}
    terminated: np.ndarray  #: (n,) bool, True at the last step of an episode ending in a terminal state
    truncated: np.ndarray  #: (n,) bool, True at the last step of an episode cut by a time or step limit
    timesteps: np.ndarray  #: (n,) int64, t of each step within its episode (0, 1, ...)
    env_id: str
    source: str  #: e.g. "expert tqc (cache key ...)", "bc-rollout", "file:/path"
    metadata: dict[str, Any] = field(default_factory=dict, compare=False)
    #: (n_episodes, obs_dim) float32, the observation after each episode's last step (None: not
    #: recorded). BC and the critic never use it; datasets in the community format (Minari) need it.
    final_observations: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        obs, act = self.observations, self.actions
        n = len(self.rewards)
        if obs.ndim != 2 or act.ndim != 2:
            raise DataError(f"observations and actions must be 2-D (steps, dim); got {obs.shape} and {act.shape}")
        for name in ("observations", "actions", "rewards", "terminated", "truncated", "timesteps"):
            arr = getattr(self, name)
            if len(arr) != n:
                raise DataError(f"{name} has {len(arr)} steps, rewards has {n}")
        if self.rewards.ndim != 1 or self.terminated.dtype != bool or self.truncated.dtype != bool:
            raise DataError("rewards must be 1-D and terminated/truncated boolean")
        if n == 0:
            raise DataError("a dataset needs at least one step")
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(act)) and np.all(np.isfinite(self.rewards))):
            raise DataError("observations, actions and rewards must be finite")
        ends = _episode_ends(self.terminated, self.truncated)
        if not ends[-1]:
            raise DataError("the last step must end an episode (terminated or truncated)")
        expected = np.zeros(n, dtype=np.int64)
        for i in range(1, n):
            expected[i] = 0 if ends[i - 1] else expected[i - 1] + 1
        if not np.array_equal(self.timesteps, expected):
            raise DataError("timesteps must count 0, 1, ... within each episode and restart after an episode end")
        fin = self.final_observations
        if fin is not None and (fin.ndim != 2 or fin.shape != (int(ends.sum()), obs.shape[1])):
            raise DataError(f"final_observations must be (episodes, obs_dim) = ({int(ends.sum())}, {obs.shape[1]}), "
                            f"got {fin.shape}")

    # -- shape -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def episode_ends(self) -> np.ndarray:
        return _episode_ends(self.terminated, self.truncated)

    @property
    def n_episodes(self) -> int:
        return int(self.episode_ends.sum())

    @property
    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of each episode."""
        ends = np.flatnonzero(self.episode_ends)
        starts = np.concatenate([[0], ends[:-1] + 1])
        return np.array([self.rewards[s : e + 1].sum() for s, e in zip(starts, ends)])

    @property
    def episode_lengths(self) -> np.ndarray:
        ends = np.flatnonzero(self.episode_ends)
        return np.diff(np.concatenate([[-1], ends]))

    def discounted_returns(
        self, gamma: float, *, reward_scale: float = 1.0, reward_clip: float | None = None
    ) -> np.ndarray:
        """Monte-Carlo return of every step, on rewards ``clip(r * reward_scale, ±reward_clip)``."""
        r = self.rewards * reward_scale
        if reward_clip is not None:
            r = np.clip(r, -reward_clip, reward_clip)
        return discounted_returns(r, self.episode_ends, gamma)

    def head(self, n_steps: int) -> Trajectories:
        """The first ``n_steps`` steps; an episode cut there is marked truncated."""
        if not 0 < n_steps <= len(self):
            raise DataError(f"cannot take {n_steps} steps of a dataset of {len(self)}")
        if n_steps == len(self):
            return self
        truncated = self.truncated[:n_steps].copy()
        cut_inside = not (self.terminated[n_steps - 1] or truncated[n_steps - 1])
        truncated[-1] = truncated[-1] or not self.terminated[n_steps - 1]
        final = None
        if self.final_observations is not None:
            kept = int(self.episode_ends[:n_steps].sum())
            final = self.final_observations[:kept]
            if cut_inside:  # the cut episode ends where the next step begins
                final = np.concatenate([final, self.observations[n_steps : n_steps + 1]])
        return Trajectories(
            observations=self.observations[:n_steps],
            actions=self.actions[:n_steps],
            rewards=self.rewards[:n_steps],
            terminated=self.terminated[:n_steps],
            truncated=truncated,
            timesteps=self.timesteps[:n_steps],
            env_id=self.env_id,
            source=self.source,
            metadata=self.metadata,
            final_observations=final,
        )

    # -- files -------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a compressed ``.npz`` atomically (a crash leaves no half-written file)."""
        path = Path(path)
        header = {"format": _FORMAT, "env_id": self.env_id, "source": self.source, "metadata": self.metadata}
        extra = {} if self.final_observations is None else {"final_observations": self.final_observations}
        with replacing(path, suffix=".npz") as tmp:
            np.savez_compressed(
                tmp,
                observations=self.observations,
                actions=self.actions,
                rewards=self.rewards,
                terminated=self.terminated,
                truncated=self.truncated,
                timesteps=self.timesteps,
                header=np.array(json.dumps(header)),
                **extra,  # type: ignore[arg-type]
            )
        return path


def load_trajectories(path: str | os.PathLike[str]) -> Trajectories:
    """Read a file written by :meth:`Trajectories.save` (or any ``.npz`` with the same arrays).

    ``timesteps`` may be left out; it is recomputed from the episode ends. Raises
    :class:`DataError` for a missing file, missing arrays or inconsistent shapes.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"demonstrations file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read demonstrations file {str(path)!r}: {exc}") from None
    missing = [k for k in ("observations", "actions", "rewards", "terminated", "truncated") if k not in arrays]
    if missing:
        raise DataError(f"demonstrations file {str(path)!r} lacks arrays: {', '.join(missing)}")
    header: dict[str, Any] = {}
    if "header" in arrays:
        try:
            header = json.loads(str(arrays["header"]))
        except json.JSONDecodeError:
            raise DataError(f"demonstrations file {str(path)!r} has a corrupt header") from None
    obs = np.asarray(arrays["observations"], dtype=np.float32)
    act = np.asarray(arrays["actions"], dtype=np.float32)
    if obs.ndim == 1:
        obs = obs[:, None]
    if act.ndim == 1:
        act = act[:, None]
    terminated = np.asarray(arrays["terminated"]).astype(bool)
    truncated = np.asarray(arrays["truncated"]).astype(bool)
    if "timesteps" in arrays:
        timesteps = np.asarray(arrays["timesteps"], dtype=np.int64)
    else:
        ends = np.logical_or(terminated, truncated)
        timesteps = np.zeros(len(ends), dtype=np.int64)
        for i in range(1, len(ends)):
            timesteps[i] = 0 if ends[i - 1] else timesteps[i - 1] + 1
    return Trajectories(
        observations=obs,
        actions=act,
        rewards=np.asarray(arrays["rewards"], dtype=np.float64),
        terminated=terminated,
        truncated=truncated,
        timesteps=timesteps,
        env_id=str(header.get("env_id", "")),
        source=f"file:{path}" + (f" ({header['source']})" if header.get("source") else ""),
        metadata=dict(header.get("metadata", {})),
        final_observations=np.asarray(arrays["final_observations"], dtype=np.float32)
        if "final_observations" in arrays else None,
    )


class TrajectoryRecorder:
    """Collects steps episode by episode and builds a :class:`Trajectories`."""

    def __init__(self) -> None:
        self._obs: list[np.ndarray] = []
        self._act: list[np.ndarray] = []
        self._rew: list[float] = []
        self._term: list[bool] = []
        self._trunc: list[bool] = []
        self._t: list[int] = []
        self._final: list[np.ndarray] = []
        self._last_next: np.ndarray | None = None
        self._next_t = 0

    def __len__(self) -> int:
        return len(self._rew)

    @property
    def in_episode(self) -> bool:
        """True while the last recorded step has not ended its episode."""
        return self._next_t > 0

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, terminated: bool, truncated: bool,
            next_obs: np.ndarray | None = None) -> None:
        """One step; ``next_obs`` (the observation after it) is kept where an episode ends.

        Final observations are recorded only if every step passes ``next_obs``.
        """
        if next_obs is None:
            self._final = []
            self._last_next = None
        elif self._last_next is not None or not self._rew:
            self._last_next = np.asarray(next_obs, dtype=np.float32).reshape(-1)
            if terminated or truncated:
                self._final.append(self._last_next)
        self._obs.append(np.asarray(obs, dtype=np.float32).reshape(-1))
        self._act.append(np.asarray(action, dtype=np.float32).reshape(-1))
        self._rew.append(float(reward))
        self._term.append(bool(terminated))
        self._trunc.append(bool(truncated))
        self._t.append(self._next_t)
        self._next_t = 0 if (terminated or truncated) else self._next_t + 1

    def cut(self) -> None:
        """End the current episode at the last step (the step budget ran out): mark it truncated."""
        if self._rew and self.in_episode:
            self._trunc[-1] = True
            self._next_t = 0
            if self._last_next is not None:
                self._final.append(self._last_next)

    def snapshot(self, *, env_id: str, source: str, metadata: dict[str, Any] | None = None) -> Trajectories:
        """What :meth:`build` returns now, the running episode cut, while recording goes on."""
        twin = copy.copy(self)
        for name in ("_obs", "_act", "_rew", "_term", "_trunc", "_t", "_final"):
            setattr(twin, name, list(getattr(self, name)))
        return twin.build(env_id=env_id, source=source, metadata=metadata)

    def build(self, *, env_id: str, source: str, metadata: dict[str, Any] | None = None) -> Trajectories:
        self.cut()
        return Trajectories(
            observations=np.stack(self._obs),
            actions=np.stack(self._act),
            rewards=np.asarray(self._rew, dtype=np.float64),
            terminated=np.asarray(self._term, dtype=bool),
            truncated=np.asarray(self._trunc, dtype=bool),
            timesteps=np.asarray(self._t, dtype=np.int64),
            env_id=env_id,
            source=source,
            metadata=dict(metadata or {}),
            final_observations=np.stack(self._final) if self._last_next is not None else None,
        )
