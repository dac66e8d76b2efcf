"""Environment factories: one place that knows how tasks are made.

Goal-conditioned tasks (the Fetch family) have dict observations. The expert (TQC with HER)
sees the dict; everything PPO touches — demonstrations, BC, rollouts, fine-tuning, evaluation —
sees it flattened by ``gymnasium.wrappers.FlattenObservation`` (keys in sorted order:
achieved_goal, desired_goal, observation), so that every policy here is an ``MlpPolicy``.

A task of the user's own is named as ``gymnasium.make`` names one: ``module:EnvId``, the module
registering ``EnvId`` when imported (``gymnasium.register``, with its own keyword arguments and time
limit); every process that makes the task (study workers too) imports it.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from gymnasium.wrappers import FlattenObservation
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from .errors import TaskError

__all__ = ["action_space_of", "gym_registry", "gym_spec", "has_dict_observations", "make_env", "make_vec_env",
           "register_robotics"]


@functools.cache
def register_robotics() -> None:
    """Register Gymnasium-Robotics' tasks (Fetch), silencing its import-time notice."""
    with (
        warnings.catch_warnings(),
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(io.StringIO()),
    ):
        warnings.simplefilter("ignore")
        try:
            import gymnasium_robotics
        except ImportError:  # optional at run time; the registry then lacks Fetch
            return
        gym.register_envs(gymnasium_robotics)


def gym_registry() -> dict[str, Any]:
    """Gymnasium's registry, Gymnasium-Robotics included."""
    register_robotics()
    return dict(gym.registry)


def gym_spec(env_id: str) -> Any:
    """Gymnasium's ``EnvSpec`` of ``env_id`` (None if unknown); ``module:EnvId`` imports ``module``
    first, as ``gymnasium.make`` does, and raises :class:`TaskError` if it cannot be imported."""
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except Exception as e:  # the user's code: any failure of its import is bad input, said in one line
            raise TaskError(f"task {env_id!r}: cannot import its module {module!r} ({type(e).__name__}: {e})") from None
    register_robotics()
    return gym.registry.get(name)  # no copy of the registry, as gym_registry() makes


def make_env(env_id: str, *, max_episode_steps: int | None = None, flatten: bool = True) -> gym.Env:
    """One environment; ``max_episode_steps`` replaces the time limit (the extended step limit)."""
    register_robotics()
    kwargs: dict[str, Any] = {}
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)
        env = gym.make(env_id, **kwargs)
    if flatten and isinstance(env.observation_space, spaces.Dict):
        env = FlattenObservation(env)
    return env


@functools.cache
def action_space_of(env_id: str) -> spaces.Space[Any]:
    env = make_env(env_id, flatten=False)
    try:
        return env.action_space
    finally:
        env.close()


@functools.cache
def has_dict_observations(env_id: str) -> bool:
    env = make_env(env_id, flatten=False)
    try:
        return isinstance(env.observation_space, spaces.Dict)
    finally:
        env.close()


def make_vec_env(
    env_id: str,
    *,
    n_envs: int,
    seed: int,
    max_episode_steps: int | None = None,
    flatten: bool = True,
) -> DummyVecEnv:
    """``n_envs`` monitored copies in a ``DummyVecEnv``, env ``i`` seeded with ``seed + i``."""

    def factory(rank: int) -> Callable[[], gym.Env]:
        def make() -> gym.Env:
            env = Monitor(make_env(env_id, max_episode_steps=max_episode_steps, flatten=flatten))
            env.action_space.seed(seed + rank)
            return env

        return make

    venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    venv.seed(seed)
    return venv
