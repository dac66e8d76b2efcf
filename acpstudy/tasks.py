"""The task registry: the paper's 15 tasks and any other Gymnasium task a user brings.

Per task it holds what the method needs: the time limit ``T``, PPO's gamma (from the zoo), the
reward bound ``r_max`` for the extended step limit, the target return ``G_tar`` and where it
comes from, the expert's algorithm and the paper's default ``n_exp`` (Table I).

``G_tar`` follows one rule: the RL Baselines3 Zoo benchmark score of PPO where the zoo lists one
for the task, else the best zoo score of the task's expert algorithm, else — where Gymnasium's
``reward_threshold`` is missing or unreachable (Pusher's 0.0: every reward is negative) — a
target measured here the way the zoo's scores were made, as the best return of the task's
expert recipe within a fixed budget (``benchmarks/measure_target.py``, recorded in
``reference/measured_targets.csv`` with its source), else Gymnasium's ``reward_threshold``.

The discrete-action tasks (CartPole, Acrobot, MountainCar, LunarLander; :mod:`acpstudy.discrete`)
follow the same rule: their G_tar is the zoo's PPO score; their default ``n_exp`` is 1,000 steps.

The expert algorithm is the zoo algorithm (PPO, SAC, TD3 or TQC) with the best benchmark score
for the task, else PPO where the zoo tunes PPO for it, else SAC with the zoo's defaults. The
Fetch tasks use TQC with HER, as the zoo does.
"""

from __future__ import annotations

import csv
import difflib
import functools
import math
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from .config import GuardConfig, PPOConfig, check_positive, check_positive_int, replace
from .errors import TaskError
from .task_defaults import GUARDS, OBS_MIN_STD, RUNNING_OBS_STATS
from .zoo import OFF_POLICY, ppo_config, task_name, zoo_entry

__all__ = [
    "DISCRETE_TASKS",
    "PAPER_TASKS",
    "TaskSpec",
    "get_task",
    "paper_table",
    "registry",
]

#: The paper's 15 tasks, in the order of its Table I.
PAPER_TASKS = (
    "Walker2d-v5",
    "Hopper-v5",
    "Ant-v5",
    "Humanoid-v5",
    "InvertedDoublePendulum-v5",
    "InvertedPendulum-v5",
    "Pusher-v5",
    "Reacher-v5",
    "HalfCheetah-v5",
    "Swimmer-v5",
    "HumanoidStandup-v5",
    "FetchPush-v4",
    "FetchPickAndPlace-v4",
    "FetchSlide-v4",
    "FetchReach-v4",
)

#: Discrete-action classic-control tasks (issue 16, beyond the paper), with the zoo's PPO
#: hyperparameters and benchmark scores. LunarLander needs the ``box2d`` package.
DISCRETE_TASKS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3")

#: Default n_exp for the tasks outside the paper's Table I: a few episodes of the expert.
_DEFAULT_N_EXP = 1000

# Reward bounds |r_t| <= r_max. Exact where Gymnasium's reward function is bounded; for the
# locomotion tasks, whose forward-velocity term is unbounded, a bound on healthy reward plus
# weighted speed that the zoo's best agents stay under (their 1000-step returns / 1000 per step).
_R_MAX: dict[str, tuple[float, str]] = {
    "Walker2d": (10.0, "healthy 1 + forward speed; zoo best 4.9k/1000 steps"),
    "Hopper": (6.0, "healthy 1 + forward speed; zoo best 3.8k/1000 steps"),
    "Ant": (10.0, "healthy 1 + forward speed - costs; zoo best 5.8k/1000 steps"),
    "Humanoid": (15.0, "healthy 5 + 1.25 x forward speed; zoo best 7.2k/1000 steps"),
    "InvertedDoublePendulum": (10.0, "alive bonus 10 minus non-negative penalties"),
    "InvertedPendulum": (1.0, "reward is exactly 1 per step alive"),
    "Pusher": (3.0, "0.5 near + 1 dist + 0.1 ctrl distances, all bounded in the arena"),
    "Reacher": (3.0, "distance (< 0.45) plus control cost (<= 2)"),
    "HalfCheetah": (15.0, "forward speed - 0.1 ctrl; zoo best 12.1k/1000 steps"),
    "Swimmer": (1.0, "forward speed; zoo best 0.37k/1000 steps"),
    "HumanoidStandup": (500.0, "height / timestep (<= 1.5 / 0.003) + 1"),
    "FetchPush": (1.0, "sparse: -1 per step off goal"),
    "FetchPickAndPlace": (1.0, "sparse: -1 per step off goal"),
    "FetchSlide": (1.0, "sparse: -1 per step off goal"),
    "FetchReach": (1.0, "sparse: -1 per step off goal"),
    "CartPole": (1.0, "reward is exactly 1 per step upright"),
    "Acrobot": (1.0, "-1 per step until the goal height, 0 there"),
    "MountainCar": (1.0, "-1 per step until the flag"),
    "LunarLander": (100.0, "landing +100 or crash -100 dominate; shaping and engine terms per step are smaller"),
}

# The zoo tunes no PPO for the Fetch tasks. Fine-tuning there uses SB3's PPO defaults with the
# zoo's gamma for Fetch (0.95, from its HER entries) and observation normalisation.
_FETCH_PPO = PPOConfig(
    gamma=0.95,
    normalize_obs=True,
    normalize_reward=True,
    source="acpstudy: SB3 PPO defaults, gamma 0.95 as the zoo's Fetch HER entries (the zoo tunes no PPO for Fetch)",
)

# Nor does it tune PPO for Pusher; use its MuJoCo defaults anchor (normalise, SB3 PPO defaults),
# which is what it applies to Ant.
_PUSHER_PPO = PPOConfig(
    normalize_obs=True,
    normalize_reward=True,
    source="acpstudy: the zoo's mujoco-defaults (normalize, SB3 PPO defaults); the zoo tunes no PPO for Pusher",
)

_TARGET_NOTES: dict[str, str] = {}  #: why a registry task has no default target (none has, today)


def _read_csv(name: str) -> list[dict[str, str]]:
    text = resources.files("acpstudy.reference").joinpath(name).read_text()
    lines = [line for line in text.splitlines() if line and not line.startswith("#")]
    return list(csv.DictReader(lines))


@functools.cache
def _zoo_scores() -> dict[tuple[str, str], tuple[float, str]]:
    """(algo, task name) -> (zoo benchmark mean reward, the zoo's env id)."""
    return {
        (row["algo"], task_name(row["env_id"])): (float(row["mean_reward"]), row["env_id"])
        for row in _read_csv("zoo_benchmark.csv")
    }


@functools.cache
def _gym_specs() -> dict[str, tuple[int, float | None]]:
    return {
        row["env_id"]: (
            int(row["max_episode_steps"]),
            float(row["reward_threshold"]) if row["reward_threshold"] else None,
        )
        for row in _read_csv("gymnasium_specs.csv")
    }


@functools.cache
def paper_table() -> dict[str, dict[str, float | None]]:
    """The paper's Table I, steps in units of one step (not thousands), keyed by task name."""
    table = {}
    for row in _read_csv("paper_table1.csv"):
        table[row["env"]] = {
            k: (float(v) * (1000 if not k.startswith("reduction") else 1) if v else None)
            for k, v in row.items()
            if k != "env"
        }
    return table


#: Where the zoo's best algorithm did not train an expert here: the next best (Ant) or PPO (docs/experts.md)
EXPERT_ALGO_OVERRIDES = {"Ant": "sac", "Swimmer": "ppo"}


def _expert_algo(name: str) -> str:
    if name in EXPERT_ALGO_OVERRIDES:
        return EXPERT_ALGO_OVERRIDES[name]
    if name.startswith("Fetch"):
        return "tqc"
    scores = {algo: _zoo_scores()[(algo, name)][0] for algo in ("ppo", *OFF_POLICY) if (algo, name) in _zoo_scores()}
    if scores:
        return max(scores, key=lambda a: scores[a])
    return "ppo" if zoo_entry("ppo", name) is not None else "sac"


@functools.cache
def _measured_targets() -> dict[str, tuple[float, str]]:
    return {row["env_id"]: (float(row["target"]), row["source"]) for row in _read_csv("measured_targets.csv")}


def _target(name: str, env_id: str, expert_algo: str) -> tuple[float | None, str]:
    for algo in ("ppo", expert_algo):
        if (algo, name) in _zoo_scores():
            score, zoo_id = _zoo_scores()[(algo, name)]
            return score, f"rl_zoo3 benchmark: {algo} on {zoo_id}"
    if env_id in _measured_targets():
        return _measured_targets()[env_id]
    threshold = _gym_specs().get(env_id, (0, None))[1]
    if threshold is not None:
        return threshold, f"gymnasium reward_threshold of {env_id}"
    return None, "none"


@dataclass(frozen=True)
class TaskSpec:
    """What the pipelines need to know about one task."""

    env_id: str
    time_limit: int  #: T, Gymnasium's max_episode_steps
    r_max: float | None  #: bound on |r_t| for the extended step limit (None: unknown)
    target_return: float | None  #: G_tar (None: the user must give one)
    target_source: str
    expert_algo: str  #: "ppo", "sac", "td3" or "tqc"
    n_exp: int  #: default expert demonstration steps (Table I for the paper's tasks)
    ppo: PPOConfig = field(default_factory=PPOConfig)  #: fine-tuning defaults (the zoo's)
    goal_conditioned: bool = False  #: dict observations (flattened for PPO; HER expert)
    r_max_note: str = ""
    target_note: str = ""
    in_paper: bool = False
    obs_min_std: float = 0.0  #: default floor of the demonstration statistics' std (0: none)
    #: AP, PIRL and ACP keep the demonstrations' observation statistics in fine-tuning (False: they update)
    freeze_obs_stats: bool = True
    #: default fine-tuning guards of AP, PIRL and ACP (NP always runs plain SB3 PPO)
    guard: GuardConfig = field(default_factory=GuardConfig)
    discrete: bool = False  #: a Discrete action space: categorical actor (acpstudy.discrete)

    def __post_init__(self) -> None:
        check_positive_int("time_limit", self.time_limit)
        check_positive_int("n_exp", self.n_exp)
        if self.r_max is not None:
            check_positive("r_max", self.r_max)
        if self.target_return is not None and not math.isfinite(self.target_return):
            raise TaskError(f"target return of {self.env_id} must be finite, got {self.target_return!r}")
        if self.expert_algo not in ("ppo", *OFF_POLICY):
            raise TaskError(f"expert algorithm must be one of ppo, {', '.join(OFF_POLICY)}; got {self.expert_algo!r}")

    @property
    def name(self) -> str:
        return task_name(self.env_id)

    @property
    def gamma(self) -> float:
        """PPO's discount factor; critic targets and ``VecNormalize`` use it too."""
        return self.ppo.gamma

    @property
    def default_tau(self) -> float | None:
        """τ = 0.1 · r_max / (1 - γ) with the zoo's γ (see :meth:`tau_for`)."""
        return self.tau_for(self.gamma)

    def tau_for(self, gamma: float) -> float | None:
        """τ = 0.1 · r_max / (1 - γ): truncation error at most 10% of the largest possible return
        under the discount ``gamma`` PPO actually uses."""
        return None if self.r_max is None else 0.1 * self.r_max / (1.0 - gamma)

    def with_overrides(self, *, target_return: float | None = None, r_max: float | None = None) -> TaskSpec:
        """This task with a user-given G_tar and/or r_max."""
        changes: dict[str, Any] = {}
        if target_return is not None:
            changes.update(target_return=float(target_return), target_source="user", target_note="")
        if r_max is not None:
            changes.update(r_max=float(r_max), r_max_note="user")
        return replace(self, **changes) if changes else self

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "time_limit": self.time_limit,
            "gamma": self.gamma,
            "r_max": self.r_max,
            "target_return": self.target_return,
            "target_source": self.target_source,
            "expert_algo": self.expert_algo,
            "n_exp": self.n_exp,
            "goal_conditioned": self.goal_conditioned,
            "actions": "discrete" if self.discrete else "box",
            "ppo_source": self.ppo.source,
            "obs_min_std": self.obs_min_std,
            **({} if self.freeze_obs_stats else {"freeze_obs_stats": False}),  # older records: always frozen
            "guard": self.guard.changes(),
        }


def _paper_spec(env_id: str) -> TaskSpec:
    name = task_name(env_id)
    algo = _expert_algo(name)
    target, source = _target(name, env_id, algo)
    r_max, r_note = _R_MAX[name]
    fetch = name.startswith("Fetch")
    n_exp = paper_table()[name]["n_exp"] or 1000.0  # the CSV lists n_exp for every task
    return TaskSpec(
        env_id=env_id,
        time_limit=_gym_specs()[env_id][0],
        r_max=r_max,
        r_max_note=r_note,
        target_return=target,
        target_source=source,
        target_note=_TARGET_NOTES.get(name, ""),
        expert_algo=algo,
        n_exp=int(round(n_exp)),
        ppo=_FETCH_PPO if fetch else ppo_config(env_id, fallback=_PUSHER_PPO if name == "Pusher" else None),
        goal_conditioned=fetch,
        in_paper=True,
        obs_min_std=OBS_MIN_STD.get(name, 0.0),
        freeze_obs_stats=name not in RUNNING_OBS_STATS,
        guard=GUARDS.get(name, GuardConfig()),
    )


def _discrete_spec(env_id: str) -> TaskSpec:
    """A discrete-action task: T from Gymnasium's registry (no environment is made, so the
    entry exists even where LunarLander's box2d is missing), G_tar by the same rule as above."""
    import gymnasium as gym

    name = task_name(env_id)
    algo = _expert_algo(name)
    target, source = _target(name, env_id, algo)
    r_max, r_note = _R_MAX[name]
    spec = gym.spec(env_id)
    assert spec.max_episode_steps is not None  # every classic-control task has one
    return TaskSpec(
        env_id=env_id,
        time_limit=int(spec.max_episode_steps),
        r_max=r_max,
        r_max_note=r_note,
        target_return=target,
        target_source=source,
        expert_algo=algo,
        n_exp=_DEFAULT_N_EXP,
        ppo=ppo_config(env_id),
        discrete=True,
    )


@functools.cache
def registry() -> dict[str, TaskSpec]:
    """The paper's 15 tasks, then the discrete-action tasks, by env id."""
    return {
        **{env_id: _paper_spec(env_id) for env_id in PAPER_TASKS},
        **{env_id: _discrete_spec(env_id) for env_id in DISCRETE_TASKS},
    }


def get_task(env_id: str, *, target_return: float | None = None, r_max: float | None = None) -> TaskSpec:
    """The spec of ``env_id``: a registry task, or any Gymnasium task with a user-given G_tar.

    Raises :class:`TaskError` for an id Gymnasium does not know (with close names suggested), and
    for a task outside the registry without ``target_return``.
    """
    if target_return is not None and not math.isfinite(target_return):
        raise TaskError(f"target_return must be a finite number, got {target_return!r}")
    if r_max is not None and not (math.isfinite(r_max) and r_max > 0):
        raise TaskError(f"r_max must be a finite number > 0, got {r_max!r}")
    if env_id in registry():
        return registry()[env_id].with_overrides(target_return=target_return, r_max=r_max)
    from .envs import gym_registry, gym_spec

    if (spec := gym_spec(env_id)) is None:  # "module:EnvId" imports module first
        candidates = list(dict.fromkeys([*registry(), *sorted(gym_registry())]))
        close = difflib.get_close_matches(env_id, candidates, n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise TaskError(f"unknown task {env_id!r}{hint}")
    if spec.max_episode_steps is None:
        raise TaskError(f"task {env_id!r} has no time limit (max_episode_steps); acpstudy needs one")
    if target_return is None:
        raise TaskError(f"task {env_id!r} is not in acpstudy's registry: give its target return (target_return=VALUE)")
    from .discrete import check_action_space, is_discrete
    from .envs import action_space_of, has_dict_observations

    check_action_space(action_space_of(env_id), env_id)

    algo = "ppo" if zoo_entry("ppo", env_id) is not None else "sac"
    return TaskSpec(
        env_id=env_id,
        time_limit=int(spec.max_episode_steps),
        r_max=r_max,
        r_max_note="user" if r_max is not None else "",
        target_return=float(target_return),
        target_source="user",
        expert_algo=algo,
        n_exp=1000,
        ppo=ppo_config(env_id),
        goal_conditioned=has_dict_observations(env_id),
        discrete=is_discrete(action_space_of(env_id)),
    )
