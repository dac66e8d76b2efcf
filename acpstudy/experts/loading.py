"""Loading experts: an acpstudy actor (``policy.npz``) or a user's SB3 / sb3-contrib / SBX model."""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

from gymnasium import spaces

from ..envs import make_env
from ..errors import ExpertError
from ..provenance import package_versions
from ..tasks import TaskSpec
from .actor import ActorNet, actor_from_model
from .record import ACTOR_FILE, META_FILE, Expert, ExpertInfo

__all__ = ["load_expert"]


def load_expert(path: str | os.PathLike[str], task: TaskSpec, *, info: ExpertInfo | None = None) -> Expert:
    """Load an expert: an acpstudy folder or ``policy.npz``, or an SB3 / sb3-contrib / SBX model file.

    Raises :class:`ExpertError` if the file is unreadable or was trained for another task (its
    record names another task, or its observation or action space does not fit).
    """
    path = Path(path)
    if path.is_dir():
        path = path / ACTOR_FILE if (path / ACTOR_FILE).is_file() else path / "model.zip"
    if not path.is_file():
        raise ExpertError(f"expert file {str(path)!r} does not exist")
    meta_file = path.parent / META_FILE
    meta: dict[str, Any] = {}
    if meta_file.is_file():
        try:
            meta = json.loads(meta_file.read_text())
        except json.JSONDecodeError:
            meta = {}
    if meta.get("env_id") and meta["env_id"] != task.env_id:
        raise ExpertError(f"expert file {str(path)!r} was trained on {meta['env_id']}, not {task.env_id}")
    members = _zip_members(path)
    env = make_env(task.env_id, flatten=False)
    try:
        if "header.npy" in members:
            actor = ActorNet.load(path)
            _check_actor(actor, env, path, task)
            if info is None:
                info = ExpertInfo.from_dict({**meta, "source": f"file:{path}"}) if meta.get("algo") else \
                    ExpertInfo(env_id=task.env_id, algo="unknown", source=f"file:{path}")
            return Expert(actor, info, model_path=path)
        return _load_model_file(path, task, env, info)
    finally:
        env.close()


def _zip_members(path: Path) -> set[str]:
    try:
        with zipfile.ZipFile(path) as z:
            return set(z.namelist())
    except (zipfile.BadZipFile, OSError) as exc:
        raise ExpertError(f"cannot read expert file {str(path)!r} as an SB3 model or acpstudy actor: {exc}") from None


def _check_actor(actor: ActorNet, env: Any, path: Path, task: TaskSpec) -> None:
    want_obs = spaces.flatdim(env.observation_space)
    want_act = spaces.flatdim(env.action_space)
    if actor.obs_dim != want_obs or actor.low.size != want_act:
        raise ExpertError(
            f"expert file {str(path)!r} does not fit {task.env_id}: it maps {actor.obs_dim} observation numbers to "
            f"{actor.low.size} actions, the task has {want_obs} and {want_act}"
        )


def _load_model_file(path: Path, task: TaskSpec, env: Any, info: ExpertInfo | None) -> Expert:
    try:
        from stable_baselines3.common.save_util import load_from_zip_file

        data, _, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
    except (zipfile.BadZipFile, ValueError, KeyError, OSError, pickle.UnpicklingError) as exc:
        raise ExpertError(f"cannot read expert file {str(path)!r} as an SB3 model: {exc}") from None
    if not data or "observation_space" not in data:
        raise ExpertError(f"expert file {str(path)!r} is not an SB3 model (no observation space stored)")
    _check_space("observation", data["observation_space"], env.observation_space, path, task)
    _check_space("action", data["action_space"], env.action_space, path, task)
    model = _load_model(path, data)
    vec_normalize = None
    vn_file = path.parent / "vecnormalize.pkl"
    if vn_file.is_file():
        try:
            with vn_file.open("rb") as fh:
                vec_normalize = pickle.load(fh)  # noqa: S301 - the user's own file, as SB3's VecNormalize.load
        except Exception as exc:  # noqa: BLE001 - any damage: one clear error
            raise ExpertError(f"cannot read {str(vn_file)!r}: {type(exc).__name__}: {exc}") from None
    actor = actor_from_model(model, vec_normalize)
    if info is None:
        algo = type(model).__name__.lower()
        backend = "sbx" if type(model).__module__.startswith("sbx") else "sb3"
        info = ExpertInfo(env_id=task.env_id, algo=algo, source=f"file:{path}", backend=backend,
                          versions=dict(package_versions()))
    return Expert(actor, info, model=model, model_path=path)


def _check_space(kind: str, stored: spaces.Space[Any], expected: spaces.Space[Any], path: Path, task: TaskSpec) -> None:
    def shape(space: spaces.Space[Any]) -> Any:
        if isinstance(space, spaces.Dict):
            return {k: s.shape for k, s in space.spaces.items()}
        return space.shape

    flat_ok = isinstance(expected, spaces.Dict) and shape(stored) == (spaces.flatdim(expected),)
    if shape(stored) != shape(expected) and not flat_ok:
        raise ExpertError(
            f"expert file {str(path)!r} does not fit {task.env_id}: its {kind} space is "
            f"{shape(stored)}, the task's is {shape(expected)}"
        )


def _load_model(path: Path, data: dict[str, Any]) -> Any:
    from sb3_contrib import TQC
    from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

    policy = str(data.get("policy_class", ""))
    order: list[Any] = [PPO, A2C, SAC, TD3, DDPG, TQC]
    if "sbx." in policy:
        from .recipe import sbx_available

        if not sbx_available():
            raise ExpertError(f"expert file {str(path)!r} is an SBX model; install sbx-rl to load it")
        import sbx

        order = [sbx.TQC, sbx.SAC, sbx.TD3]
    preferred = (("tqc", 0), ("sac", 1), ("td3", 2))
    for name, _ in preferred:
        for cls in list(order):
            if name in policy.lower() and cls.__name__.lower() == name:
                order.remove(cls)
                order.insert(0, cls)
    # An expert only acts: no replay buffer is needed, and HER's cannot even be built without the
    # environment ("You must pass an environment when using `HerReplayBuffer`"). Keys the file
    # does not hold (PPO's) are ignored by SB3.
    predict_only: dict[str, Any] = {"replay_buffer_class": None, "replay_buffer_kwargs": {}, "buffer_size": 1}
    errors = []
    for cls in order:
        try:
            return cls.load(path, device="cpu", custom_objects=predict_only)
        except Exception as exc:  # noqa: BLE001 - try the next algorithm class
            errors.append(f"{cls.__name__}: {exc}")
    raise ExpertError(f"cannot load expert file {str(path)!r} with any SB3 algorithm ({errors[0]})")
