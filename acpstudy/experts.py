"""Experts: train with the zoo's hyperparameters, stop at c·G_tar, cache, load; demonstrations.

The paper (Evaluation, Sec. A) trains each expert with the RL Baselines3 Zoo's recommended
algorithm and hyperparameters and stops once its evaluation return reaches ``c · G_tar``
(``c = 0.65``), so that fine-tuning has room to improve. Expert training is not counted in
``n_tot``: the expert is assumed given. Experts are cached on disk under a key of everything
that shapes them, and a file lock makes concurrent workers build each one once.

For targets at or below zero (Reacher, the Fetch tasks) ``c · G_tar`` would lie *above*
``G_tar``; there the expert target is ``c`` of the way to ``G_tar`` from the better of two trivial
policies, uniformly random actions and the constant action at the centre of the action box (zero
torques), the normalisation of the paper's Fig. 3a. Random actions alone are no floor: on
Reacher they score -42.9 and zero torques -13.1, so ``c`` of the way from random actions (-17.4)
was an "expert" worse than doing nothing, which the untrained PPO policy already passed at its
first evaluation (``benchmarks/results/reacher_diagnosis/``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock
from gymnasium import spaces
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecNormalize

from .config import check_fraction, check_positive_int
from .data import Trajectories, TrajectoryRecorder
from .envs import make_env, make_vec_env
from .errors import ConfigError, ExpertError
from .evaluation import Evaluation, VectorEvaluator
from .provenance import package_versions
from .seeding import stage_seed, torch_threads, training_threads
from .tasks import TaskSpec
from .zoo import normalize_flags, parse_expression, schedule_value, zoo_entry

__all__ = [
    "Expert",
    "ExpertConfig",
    "ExpertInfo",
    "centre_return",
    "collect_demonstrations",
    "expert_target",
    "get_expert",
    "load_expert",
    "random_return",
    "trivial_return",
    "train_expert",
]

log = logging.getLogger(__name__)


def _algorithm_classes() -> dict[str, type[BaseAlgorithm]]:
    from sb3_contrib import TQC

    return {"ppo": PPO, "sac": SAC, "td3": TD3, "tqc": TQC}


@dataclass(frozen=True)
class ExpertConfig:
    """How the expert is made: algorithm (None: the task's), seed, ``c``, budget, evaluation."""

    algo: str | None = None
    seed: int = 0
    fraction: float = 0.65  #: c in G_exp = c · G_tar
    budget: int | None = None  #: training steps at most (None: the zoo's n_timesteps)
    #: training steps between evaluations (None: PPO every update but at least 256 steps,
    #: off-policy 1000). Coarser evaluation overshoots c·G_tar: on InvertedPendulum the return
    #: jumps from ~600 to 1000 within a few thousand steps.
    eval_every: int | None = None
    eval_episodes: int = 30

    def __post_init__(self) -> None:
        if self.algo is not None and self.algo not in _algorithm_classes():
            raise ConfigError(f"expert algorithm must be one of {', '.join(_algorithm_classes())}, got {self.algo!r}")
        check_positive_int("expert.seed", self.seed, minimum=0)
        check_fraction("expert.fraction (c)", self.fraction, high=1.0)
        if self.budget is not None:
            check_positive_int("expert.budget", self.budget)
        if self.eval_every is not None:
            check_positive_int("expert.eval_every", self.eval_every)
        check_positive_int("expert.eval_episodes", self.eval_episodes)


@dataclass(frozen=True)
class ExpertInfo:
    """What is known of an expert: where it came from and what it achieved."""

    env_id: str
    algo: str
    source: str  #: "trained" or "file:<path>"
    seed: int | None = None
    target_return: float | None = None  #: G_exp it was trained to reach
    achieved_return: float | None = None  #: last evaluation's mean return
    achieved_std: float | None = None
    training_steps: int | None = None
    reached: bool | None = None
    wall_seconds: float | None = None
    hyperparams: str = ""  #: zoo source of the hyperparameters
    cache_key: str = ""
    versions: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Expert:
    """A trained SB3 model plus the observation normalisation it acts under."""

    def __init__(
        self,
        model: BaseAlgorithm,
        info: ExpertInfo,
        vec_normalize: VecNormalize | None = None,
        model_path: Path | None = None,
    ) -> None:
        self.model = model
        self.info = info
        self.vec_normalize = vec_normalize
        self.model_path = model_path  #: the model file it was loaded from or cached in, if any

    def act(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """Deterministic actions for a batch of raw observations."""
        if self.vec_normalize is not None:
            obs = self.vec_normalize.normalize_obs(obs)
        actions, _ = self.model.predict(obs, deterministic=True)  # type: ignore[arg-type]
        return actions

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.model.save(directory / "model.zip")
        if self.vec_normalize is not None:
            with (directory / "vecnormalize.pkl").open("wb") as fh:
                pickle.dump(self.vec_normalize, fh)
        (directory / "meta.json").write_text(json.dumps(self.info.to_dict(), indent=2))


# -- targets ---------------------------------------------------------------------------------


def random_return(task: TaskSpec, *, episodes: int = 30, seed: int = 0) -> float:
    """Mean return of uniformly random actions (a reference point, never counted as steps)."""
    return _trivial_policy_return(task, centre=False, episodes=episodes, seed=seed)


def centre_return(task: TaskSpec, *, episodes: int = 30, seed: int = 0) -> float:
    """Mean return of the constant action at the centre of the action box (zero torques)."""
    return _trivial_policy_return(task, centre=True, episodes=episodes, seed=seed)


def trivial_return(task: TaskSpec, *, episodes: int = 30, seed: int = 0) -> float:
    """The better of random actions and the centre action: what any expert must beat."""
    return max(random_return(task, episodes=episodes, seed=seed), centre_return(task, episodes=episodes, seed=seed))


def _trivial_policy_return(task: TaskSpec, *, centre: bool, episodes: int, seed: int) -> float:
    with VectorEvaluator(task.env_id, n_episodes=episodes, seed=seed, flatten=not task.goal_conditioned) as ev:
        rng = np.random.default_rng(seed)
        space = ev.action_space
        if not isinstance(space, spaces.Box):
            raise ConfigError(f"{task.env_id} has no continuous action space")
        middle = ((space.low + space.high) / 2).astype(np.float32)

        def act(obs: Any) -> np.ndarray:
            n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
            if centre:
                return np.broadcast_to(middle, (n, *space.shape)).copy()
            return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)

        return ev.evaluate(act).mean


def expert_target(task: TaskSpec, fraction: float, *, baseline: Callable[[], float] | None = None) -> float:
    """``G_exp = c · G_tar`` for positive targets, else ``G_0 + c · (G_tar - G_0)``.

    ``G_0`` is :func:`trivial_return` unless ``baseline`` gives it.
    """
    if task.target_return is None:
        raise ConfigError(f"{task.env_id} has no target return ({task.target_note or 'none known'})")
    if task.target_return > 0:
        return fraction * task.target_return
    g_0 = (baseline or (lambda: trivial_return(task)))()
    if g_0 >= task.target_return:
        raise ConfigError(
            f"a trivial policy (random or zero actions) already reaches G_tar={task.target_return} "
            f"on {task.env_id} (got {g_0:.3g})"
        )
    return g_0 + fraction * (task.target_return - g_0)


# -- hyperparameters -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Recipe:
    algo: str
    policy: str
    kwargs: dict[str, Any]
    norm_obs: bool
    norm_reward: bool
    n_envs: int
    budget: int
    source: str

    def fingerprint(self) -> str:
        blob = json.dumps(
            [
                self.algo,
                self.policy,
                _jsonable(self.kwargs),
                self.norm_obs,
                self.norm_reward,
                self.n_envs,
                self.budget,
                self.source,
            ],
            sort_keys=True,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    return getattr(value, "__name__", None) or repr(value)


def _recipe(task: TaskSpec, algo: str, budget: int | None) -> _Recipe:
    if algo == "ppo":
        ppo = task.ppo
        kwargs = {**ppo.ppo_kwargs(), "policy_kwargs": ppo.policy_kwargs()}
        return _Recipe(
            "ppo",
            "MlpPolicy",
            kwargs,
            ppo.normalize_obs,
            ppo.normalize_reward,
            ppo.n_envs,
            budget or 1_000_000,
            ppo.source,
        )
    entry = zoo_entry(algo, task.env_id, fallback_default=True)
    if entry is None:  # pragma: no cover - every zoo file has a default entry
        raise ExpertError(f"the zoo has no {algo} hyperparameters for {task.env_id}")
    v = dict(entry.values)
    if v.pop("env_wrapper", None) or v.pop("frame_stack", None):
        raise ExpertError(f"{entry.source} uses env wrappers, which acpstudy does not reproduce")
    zoo_budget = int(float(v.pop("n_timesteps", 1e6)))
    policy = str(v.pop("policy", "MlpPolicy"))
    norm_obs, norm_reward = normalize_flags(v.pop("normalize", False))
    n_envs = int(v.pop("n_envs", 1))
    kwargs = {}
    noise_type, noise_std = v.pop("noise_type", None), v.pop("noise_std", None)
    if noise_type is not None:
        if noise_type != "normal":
            raise ExpertError(f"{entry.source}: noise_type {noise_type!r} is not supported (only 'normal')")
        n_act = spaces.flatdim(make_env(task.env_id, flatten=False).action_space)
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n_act), float(noise_std) * np.ones(n_act))
    if "replay_buffer_class" in v:
        name = v.pop("replay_buffer_class")
        if name != "HerReplayBuffer":
            raise ExpertError(f"{entry.source}: replay buffer {name!r} is not supported")
        from stable_baselines3 import HerReplayBuffer

        kwargs["replay_buffer_class"] = HerReplayBuffer
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if key in v:
            kwargs[key] = parse_expression(v.pop(key)) if isinstance(v[key], str) else dict(v.pop(key))
    if "learning_rate" in v:
        lr, kind = schedule_value("learning_rate", v.pop("learning_rate"))
        kwargs["learning_rate"] = lr if kind == "constant" else (lambda p, lr=lr: p * lr)
    kwargs.update(v)  # the rest (batch_size, gamma, tau, learning_starts, ...) go to SB3 as they are
    if task.goal_conditioned and policy == "MlpPolicy":
        policy = "MultiInputPolicy"
    return _Recipe(algo, policy, kwargs, norm_obs, norm_reward, n_envs, budget or zoo_budget, entry.source)


# -- training --------------------------------------------------------------------------------


class _StopAtTarget(BaseCallback):
    """Evaluates every ``every`` steps; stops training once the mean return reaches the target."""

    def __init__(self, evaluate: Callable[[], Evaluation], target: float, every: int, progress: Any) -> None:
        super().__init__()
        self._evaluate, self.target, self.every, self.progress = evaluate, target, every, progress
        self.next_eval = every
        self.last: Evaluation | None = None
        self.reached = False

    def _on_step(self) -> bool:
        if self.progress is not None:
            self.progress.update(self.num_timesteps - self.progress.n)
        if self.num_timesteps < self.next_eval:
            return True
        self.next_eval += self.every
        self.last = self._evaluate()
        if self.progress is not None:
            self.progress.set_postfix(ret=f"{self.last.mean:.4g}", target=f"{self.target:.4g}")
        self.reached = self.last.mean >= self.target
        return not self.reached


@torch_threads()
def train_expert(
    task: TaskSpec, config: ExpertConfig = ExpertConfig(), *, progress: bool = False, target: float | None = None
) -> Expert:
    """Train an expert of ``task`` until its 30-episode mean return reaches ``target``.

    ``target`` defaults to :func:`expert_target`. An expert that exhausts its budget first is
    returned with ``info.reached = False`` (and a warning): still usable, but weaker.
    """
    algo = config.algo or task.expert_algo
    recipe = _recipe(task, algo, config.budget)
    seed = stage_seed(config.seed, "expert")
    goal = task.goal_conditioned
    if target is None:
        target = expert_target(task, config.fraction, baseline=lambda: trivial_return(task, seed=seed))
    venv: Any = make_vec_env(task.env_id, n_envs=recipe.n_envs, seed=seed, flatten=not goal)
    vec_normalize = None
    if recipe.norm_obs or recipe.norm_reward:
        vec_normalize = venv = VecNormalize(
            venv,
            norm_obs=recipe.norm_obs,
            norm_reward=recipe.norm_reward,
            gamma=float(recipe.kwargs.get("gamma", 0.99)),
        )
    cls = _algorithm_classes()[algo]
    try:
        model = cls(recipe.policy, venv, seed=seed, verbose=0, device="cpu", **recipe.kwargs)
    except TypeError as exc:
        raise ExpertError(f"{recipe.source}: SB3 {cls.__name__} rejects these hyperparameters: {exc}") from None
    evaluator = VectorEvaluator(
        task.env_id, n_episodes=config.eval_episodes, seed=stage_seed(config.seed, "expert-eval"), flatten=not goal
    )
    tmp = Expert(model, ExpertInfo(task.env_id, algo, "trained"), vec_normalize)
    bar = _progress_bar(progress, recipe.budget, f"expert {algo} {task.env_id}")
    every = config.eval_every or (max(task.ppo.rollout_size, 256) if algo == "ppo" else 1000)
    callback = _StopAtTarget(lambda: evaluator.evaluate(tmp.act), target, every, bar)
    start = time.perf_counter()
    try:
        model.learn(total_timesteps=recipe.budget, callback=callback)
        if callback.last is None or not callback.reached:
            callback.last = evaluator.evaluate(tmp.act)
            callback.reached = callback.last.mean >= target
    finally:
        evaluator.close()
        if bar is not None:
            bar.close()
    if not callback.reached:
        log.warning(
            "expert for %s reached %.4g < target %.4g within %d steps",
            task.env_id,
            callback.last.mean,
            target,
            recipe.budget,
        )
    info = ExpertInfo(
        env_id=task.env_id,
        algo=algo,
        source="trained",
        seed=config.seed,
        target_return=target,
        achieved_return=callback.last.mean,
        achieved_std=callback.last.std,
        training_steps=int(model.num_timesteps),
        reached=callback.reached,
        wall_seconds=time.perf_counter() - start,
        hyperparams=recipe.source,
        versions=dict(package_versions()),
    )
    if vec_normalize is not None:
        vec_normalize.training = False
    return Expert(model, info, vec_normalize)


def _progress_bar(enabled: bool, total: int, desc: str) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", dynamic_ncols=True, leave=False)


# -- cache -----------------------------------------------------------------------------------


def _cache_key(task: TaskSpec, config: ExpertConfig) -> str:
    algo = config.algo or task.expert_algo
    recipe = _recipe(task, algo, config.budget)
    parts = [
        task.env_id,
        str(task.target_return),
        str(config.fraction),
        str(config.eval_every),
        str(config.eval_episodes),
        recipe.fingerprint(),
        package_versions()["stable-baselines3"],
        f"torch-threads{training_threads()}",  # the thread count changes the trained weights
    ]
    if task.target_return is not None and task.target_return <= 0:
        parts.append("baseline-trivial")  # G_0 = max(random, centre action); was random alone
    digest = hashlib.sha256("|".join(parts).encode()).hexdigest()[:10]
    return f"{task.env_id}/{algo}-c{config.fraction:g}-seed{config.seed}-{digest}"


def get_expert(
    task: TaskSpec, config: ExpertConfig = ExpertConfig(), *, cache_dir: str | os.PathLike[str], progress: bool = False
) -> Expert:
    """The cached expert for ``(task, config)``, trained first if the cache lacks it.

    Concurrent callers (threads or processes, any number of workers on one machine or a shared
    file system) build it once: the first takes the lock and trains, the rest wait and load.
    The expert is written to a temporary folder and renamed into place, so a crash mid-training
    leaves nothing half written.
    """
    key = _cache_key(task, config)
    final = Path(cache_dir) / "experts" / key
    final.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(final) + ".lock"):
        if (final / "meta.json").is_file():
            return _load_cached(final, task)
        log.info("training expert %s", key)
        expert = train_expert(task, config, progress=progress)
        expert = Expert(
            expert.model,
            ExpertInfo(**{**expert.info.to_dict(), "cache_key": key}),
            expert.vec_normalize,
            model_path=final / "model.zip",
        )
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}."))
        try:
            expert.save(tmp)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return expert


def _load_cached(directory: Path, task: TaskSpec) -> Expert:
    info = ExpertInfo(**json.loads((directory / "meta.json").read_text()))
    return load_expert(directory / "model.zip", task, info=info)


def load_expert(path: str | os.PathLike[str], task: TaskSpec, *, info: ExpertInfo | None = None) -> Expert:
    """Load an SB3 model file (PPO, SAC, TD3, TQC, A2C, DDPG) as the expert of ``task``.

    A ``vecnormalize.pkl`` beside the file is used for its observation normalisation. Raises
    :class:`ExpertError` if the file is unreadable or was trained for another task (its
    metadata names another task, or its observation or action space does not fit).
    """
    path = Path(path)
    if not path.is_file():
        raise ExpertError(f"expert file {str(path)!r} does not exist")
    meta_file = path.parent / "meta.json"
    if info is None and meta_file.is_file():
        try:
            meta = json.loads(meta_file.read_text())
        except json.JSONDecodeError:
            meta = {}
        if meta.get("env_id") and meta["env_id"] != task.env_id:
            raise ExpertError(f"expert file {str(path)!r} was trained on {meta['env_id']}, not {task.env_id}")
    try:
        from stable_baselines3.common.save_util import load_from_zip_file

        data, _, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
    except (zipfile.BadZipFile, ValueError, KeyError, OSError) as exc:
        raise ExpertError(f"cannot read expert file {str(path)!r} as an SB3 model: {exc}") from None
    if not data or "observation_space" not in data:
        raise ExpertError(f"expert file {str(path)!r} is not an SB3 model (no observation space stored)")
    env = make_env(task.env_id, flatten=False)
    _check_space("observation", data["observation_space"], env.observation_space, path, task)
    _check_space("action", data["action_space"], env.action_space, path, task)
    env.close()
    model = _load_model(path, data)
    vec_normalize = None
    vn_file = path.parent / "vecnormalize.pkl"
    if vn_file.is_file():
        with vn_file.open("rb") as fh:
            vec_normalize = pickle.load(fh)  # noqa: S301 - the user's own file, as SB3's VecNormalize.load
        vec_normalize.training = False
    if info is None:
        algo = type(model).__name__.lower()
        info = ExpertInfo(env_id=task.env_id, algo=algo, source=f"file:{path}", versions=dict(package_versions()))
    return Expert(model, info, vec_normalize, model_path=path)


def _check_space(kind: str, stored: spaces.Space, expected: spaces.Space, path: Path, task: TaskSpec) -> None:
    def shape(space: spaces.Space) -> Any:
        if isinstance(space, spaces.Dict):
            return {k: s.shape for k, s in space.spaces.items()}
        return space.shape

    flat_ok = isinstance(expected, spaces.Dict) and shape(stored) == (spaces.flatdim(expected),)
    if shape(stored) != shape(expected) and not flat_ok:
        raise ExpertError(
            f"expert file {str(path)!r} does not fit {task.env_id}: its {kind} space is "
            f"{shape(stored)}, the task's is {shape(expected)}"
        )


def _load_model(path: Path, data: dict[str, Any]) -> BaseAlgorithm:
    from sb3_contrib import TQC
    from stable_baselines3 import A2C, DDPG

    policy = str(data.get("policy_class", ""))
    order: list[type[BaseAlgorithm]] = [PPO, A2C, SAC, TD3, DDPG, TQC]
    preferred: tuple[tuple[str, type[BaseAlgorithm]], ...] = (("tqc", TQC), ("sac", SAC), ("td3", TD3))
    for name, algo_cls in preferred:
        if name in policy.lower():
            order.insert(0, algo_cls)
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


# -- demonstrations --------------------------------------------------------------------------


def collect_demonstrations(expert: Expert, task: TaskSpec, n_steps: int, *, seed: int) -> Trajectories:
    """``D_exp``: exactly ``n_steps`` steps of the expert acting deterministically.

    Episodes run back to back; the last one is cut by the step budget and marked truncated.
    Observations are stored flattened (goal-conditioned tasks) and unnormalised.
    """
    check_positive_int("n_exp", n_steps)
    env = make_env(task.env_id, flatten=False)
    obs_space = env.observation_space
    rec = TrajectoryRecorder()
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    while len(rec) < n_steps:
        batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
        action = expert.act(batch)[0]
        next_obs, reward, terminated, truncated, _ = env.step(action)
        flat = spaces.flatten(obs_space, obs) if isinstance(obs_space, spaces.Dict) else obs
        rec.add(np.asarray(flat), action, float(reward), terminated, truncated)
        obs = env.reset()[0] if (terminated or truncated) else next_obs
    env.close()
    return rec.build(
        env_id=task.env_id,
        source=f"expert {expert.info.algo} ({expert.info.cache_key or expert.info.source})",
        metadata={"expert": expert.info.to_dict(), "seed": seed},
    )
