"""How an expert is trained: the zoo's algorithm and hyperparameters, on SB3 or SBX.

PPO experts train on Stable-Baselines3 (the PPO of the zoo, :func:`acpstudy.zoo.ppo_config`).
The zoo's off-policy experts (SAC, TD3, TQC, with HER for the Fetch tasks) train on SBX, the JAX
implementations of the same algorithms by the SB3 authors, where it is installed: on this
machine SBX trains them 1.4-2.3x faster than sb3-contrib / SB3 (TQC x2.32 on Hopper-v5, side by
side on a quiet machine; ``benchmarks/results/expert_speed.json``). ``backend="sb3"`` keeps
sb3-contrib / SB3.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from ..errors import ExpertError
from ..tasks import TaskSpec
from ..zoo import OFF_POLICY, check_reproducible, kwargs_value, normalize_flags, schedule_value, zoo_entry

__all__ = ["ALGORITHMS", "BACKENDS", "Recipe", "algorithm_class", "default_backend", "recipe"]

ALGORITHMS = ("ppo", *OFF_POLICY)
BACKENDS = ("sb3", "sbx")


def _limit_xla_threads() -> None:
    # One thread per worker process, as torch (DESIGN.md): XLA's CPU client spreads work over all
    # cores otherwise. Must be set before jax is first imported. The Eigen flag alone left one busy
    # `tf_XLAEigen` thread per core beside the main one (seen on Humanoid's expert: 9 min of CPU on
    # each against 25 min on the main thread); XLA sizes that pool from $NPROC where it is set.
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false").strip()
    os.environ.setdefault("NPROC", "1")


def sbx_available() -> bool:
    try:
        _limit_xla_threads()
        import sbx  # noqa: F401
    except ImportError:
        return False
    return True


def default_backend(algo: str) -> str:
    """SBX for the off-policy algorithms where it is installed, SB3 otherwise (and for PPO)."""
    return "sbx" if algo in OFF_POLICY and sbx_available() else "sb3"


def algorithm_class(algo: str, backend: str) -> type:
    if algo not in ALGORITHMS:
        raise ExpertError(f"expert algorithm must be one of {', '.join(ALGORITHMS)}, got {algo!r}")
    if backend == "sbx":
        if algo == "ppo":
            raise ExpertError("PPO experts train on SB3 (backend 'sb3'); SBX is for the off-policy ones")
        if not sbx_available():
            raise ExpertError("backend 'sbx' needs the sbx-rl package (pip install sbx-rl)")
        import sbx

        return {"sac": sbx.SAC, "td3": sbx.TD3, "tqc": sbx.TQC}[algo]
    if backend != "sb3":
        raise ExpertError(f"expert backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    from sb3_contrib import TQC
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3, "tqc": TQC}[algo]


@dataclass(frozen=True)
class Recipe:
    """Everything that shapes a trained expert but its seed and stopping rule."""

    algo: str
    backend: str
    policy: str
    kwargs: dict[str, Any]
    norm_obs: bool
    norm_reward: bool
    n_envs: int
    budget: int
    source: str

    @property
    def off_policy(self) -> bool:
        return self.algo in OFF_POLICY

    def fingerprint(self) -> str:
        blob = json.dumps(
            [self.algo, self.backend, self.policy, _jsonable(self.kwargs), self.norm_obs, self.norm_reward,
             self.n_envs, self.budget, self.source],
            sort_keys=True,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def build_kwargs(self, task: TaskSpec) -> dict[str, Any]:
        """The keyword arguments for the algorithm class, with live objects (noise, buffers) made."""
        kwargs = dict(self.kwargs)
        noise = kwargs.pop("action_noise_std", None)
        if noise is not None:
            from stable_baselines3.common.noise import NormalActionNoise

            from ..envs import action_space_of

            n_act = spaces.flatdim(action_space_of(task.env_id))
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n_act), float(noise) * np.ones(n_act))
        if kwargs.pop("her", False):
            from stable_baselines3 import HerReplayBuffer

            kwargs["replay_buffer_class"] = HerReplayBuffer
        lr = kwargs.pop("learning_rate_linear", None)
        if lr is not None:
            from rl_zoo3.utils import linear_schedule

            kwargs["learning_rate"] = linear_schedule(lr)
        pk = dict(kwargs.get("policy_kwargs") or {})
        if "activation_fn" in pk:
            pk["activation_fn"] = _activation(pk["activation_fn"], self.backend)
            kwargs["policy_kwargs"] = pk
        return kwargs


def _activation(name: str, backend: str) -> Any:
    if backend == "sbx":
        import flax.linen as nn

        return {"relu": nn.relu, "tanh": nn.tanh, "elu": nn.elu, "leaky_relu": nn.leaky_relu}[name]
    from ..config import ACTIVATIONS

    return ACTIVATIONS[name]


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    initial = getattr(value, "initial_value", None)
    if isinstance(initial, float):
        # rl_zoo3's linear schedule, rendered as acpstudy's own was before it replaced it: the
        # schedule is the same, so the fingerprints of shipped experts (CartPole's lin_0.001) are
        return f"_LinearSchedule(initial={initial!r})"
    return getattr(value, "__name__", None) or repr(value)


#: Where the zoo's recipe cannot train on a CPU, the one change made to it, and why. The zoo's
#: TQC+HER for FetchPush, FetchPickAndPlace and FetchSlide (3x512 networks, batch 2048) trains at
#: 1.2 steps/s here (SBX, one thread, load 6 on 2 cores: 9 days per 1e6 steps), this lighter variant
#: 20x faster (benchmarks/results/fetch_recipe_speed.json); the expert only has to land in the window.
LIGHTER: dict[str, tuple[int, list[int], str]] = {
    f"{name}-v4": (256, [256, 256], "net_arch [256, 256] and batch 256 instead of the zoo's 3x512 and 2048 "
                   "(too slow on a CPU)")
    for name in ("FetchPush", "FetchPickAndPlace", "FetchSlide")
}


def recipe(task: TaskSpec, algo: str, *, backend: str | None = None, budget: int | None = None) -> Recipe:
    """The zoo's recipe for an expert of ``task`` with ``algo``; ``budget`` overrides its n_timesteps."""
    backend = backend or default_backend(algo)
    algorithm_class(algo, backend)  # validates the pair
    if algo == "ppo":
        ppo = task.ppo
        pk = {**ppo.policy_kwargs(), "activation_fn": ppo.activation}  # a name: built by build_kwargs
        ppo_kwargs = {**ppo.ppo_kwargs(), "policy_kwargs": pk}
        return Recipe("ppo", "sb3", "MlpPolicy" if not task.goal_conditioned else "MultiInputPolicy", ppo_kwargs,
                      ppo.normalize_obs, ppo.normalize_reward, ppo.n_envs, budget or 1_000_000, ppo.source)
    entry = zoo_entry(algo, task.env_id, fallback_default=True)
    if entry is None:  # pragma: no cover - every zoo file has a default entry
        raise ExpertError(f"the zoo has no {algo} hyperparameters for {task.env_id}")
    check_reproducible(entry)
    v = {k: x for k, x in entry.values.items() if k not in ("env_wrapper", "frame_stack")}
    zoo_budget = int(float(v.pop("n_timesteps", 1e6)))
    policy = str(v.pop("policy", "MlpPolicy"))
    norm_obs, norm_reward = normalize_flags(v.pop("normalize", False))
    n_envs = int(v.pop("n_envs", 1))
    kwargs: dict[str, Any] = {}
    noise_type, noise_std = v.pop("noise_type", None), v.pop("noise_std", None)
    if noise_type is not None:
        if noise_type != "normal":
            raise ExpertError(f"{entry.source}: noise_type {noise_type!r} is not supported (only 'normal')")
        kwargs["action_noise_std"] = float(noise_std)
    if "replay_buffer_class" in v:
        name = v.pop("replay_buffer_class")
        if name != "HerReplayBuffer":
            raise ExpertError(f"{entry.source}: replay buffer {name!r} is not supported")
        kwargs["her"] = True
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if key in v:
            kwargs[key] = kwargs_value(v.pop(key))
    if "activation_fn" in kwargs.get("policy_kwargs", {}):
        from ..config import ACTIVATIONS

        cls = kwargs["policy_kwargs"]["activation_fn"]
        kwargs["policy_kwargs"]["activation_fn"] = next(n for n, c in ACTIVATIONS.items() if c is cls)
    if "learning_rate" in v:
        lr, kind = schedule_value("learning_rate", v.pop("learning_rate"))
        kwargs["learning_rate" if kind == "constant" else "learning_rate_linear"] = lr
    if v.get("use_sde"):
        raise ExpertError(f"{entry.source} uses gSDE, which acpstudy's expert actors do not support")
    kwargs.update(v)  # the rest (batch_size, gamma, tau, learning_starts, ...) go to the algorithm as they are
    if task.goal_conditioned and policy == "MlpPolicy":
        policy = "MultiInputPolicy"
    source = entry.source
    if algo == "tqc" and task.env_id in LIGHTER:
        batch, net_arch, why = LIGHTER[task.env_id]
        kwargs["batch_size"] = batch
        kwargs["policy_kwargs"] = {**kwargs.get("policy_kwargs", {}), "net_arch": list(net_arch)}
        source = f"{source}, with {why}"
    return Recipe(algo, backend, policy, kwargs, norm_obs, norm_reward, n_envs, budget or zoo_budget, source)
