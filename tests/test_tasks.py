from __future__ import annotations

import pytest

from acpstudy.envs import make_env
from acpstudy.errors import TaskError
from acpstudy.tasks import DISCRETE_TASKS, PAPER_TASKS, get_task, paper_table, registry


def test_the_registry_holds_the_papers_15_tasks() -> None:
    assert len(PAPER_TASKS) == 15 and set(registry()) == set(PAPER_TASKS) | set(DISCRETE_TASKS)
    fetch = [t for t in registry().values() if t.goal_conditioned]
    assert sorted(t.name for t in fetch) == ["FetchPickAndPlace", "FetchPush", "FetchReach", "FetchSlide"]
    assert all(t.env_id.endswith("-v4") for t in fetch)


@pytest.mark.parametrize(
    ("env_id", "target", "source"),
    [
        ("Hopper-v5", 2410.435, "rl_zoo3 benchmark: ppo on Hopper-v3"),  # the zoo lists PPO
        ("Humanoid-v5", 7239.320, "rl_zoo3 benchmark: tqc on Humanoid-v3"),  # no PPO: the expert's algorithm
        ("FetchReach-v4", -1.659, "rl_zoo3 benchmark: tqc on FetchReach-v1"),
        ("InvertedPendulum-v5", 950.0, "gymnasium reward_threshold of InvertedPendulum-v5"),  # no zoo score
        ("Reacher-v5", -3.75, "gymnasium reward_threshold of Reacher-v5"),
        # neither a zoo score nor a threshold: measured here, within the paper's NP n_tot (405k)
        ("HumanoidStandup-v5", 144000.0, "measured: best 30-episode mean of the zoo PPO expert recipe (SB3) within "
         "405k steps, the paper's NP n_tot (benchmarks/results/targets/HumanoidStandup-v5.json)"),
        # Gymnasium's 0.0 is unreachable: measured here the same way (benchmarks/measure_target.py --algo ppo)
        ("Pusher-v5", -32.9, "measured: best 30-episode mean of PPO with the zoo's MuJoCo defaults (SB3) within "
         "124.1k steps, the paper's AP n_tot (its NP did not reach; benchmarks/results/targets/Pusher-v5-ppo.json)"),
    ],
)
def test_target_return_rule(env_id: str, target: float | None, source: str) -> None:
    task = get_task(env_id)
    assert task.target_return == target and task.target_source == source


@pytest.mark.parametrize(
    ("env_id", "algo"),
    [
        ("Hopper-v5", "tqc"),
        ("Walker2d-v5", "td3"),
        ("Ant-v5", "sac"),  # overridden: TD3 did not train here, nor PPO (EXPERT_ALGO_OVERRIDES)
        ("Swimmer-v5", "ppo"),  # overridden: TD3 (gamma 0.9999) did not learn here
        ("InvertedPendulum-v5", "ppo"),
        ("Reacher-v5", "ppo"),
        ("Pusher-v5", "sac"),
        ("FetchPush-v4", "tqc"),
    ],
)
def test_expert_algorithm_is_the_zoos_best_unless_overridden(env_id: str, algo: str) -> None:
    assert get_task(env_id).expert_algo == algo


def test_task_parameters_come_from_the_zoo_and_the_paper() -> None:
    ip, idp = get_task("InvertedPendulum-v5"), get_task("InvertedDoublePendulum-v5")
    assert (ip.time_limit, ip.gamma, ip.r_max, ip.n_exp) == (1000, 0.999, 1.0, 100)
    assert (idp.gamma, idp.n_exp) == (0.98, 10_400)
    assert get_task("Reacher-v5").time_limit == 50 and get_task("Reacher-v5").gamma == 0.9
    assert ip.ppo.n_steps == 32 and ip.ppo.normalize_obs and ip.ppo.normalize_reward
    assert paper_table()["InvertedPendulum"]["acp_tot"] == pytest.approx(3100.0)


def test_user_overrides_and_other_gymnasium_tasks() -> None:
    assert get_task("Hopper-v5", target_return=3000.0).target_source == "user"
    pendulum = get_task("Pendulum-v1", target_return=-200.0, r_max=16.3)
    assert pendulum.time_limit == 200 and pendulum.target_return == -200.0 and pendulum.r_max == 16.3
    with pytest.raises(TaskError, match="give its target return"):
        get_task("Pendulum-v1")
    # Discrete tasks are accepted since issue 16 (tests/test_discrete.py).
    assert get_task("CartPole-v1", target_return=400.0).target_source == "user"


def test_a_task_registered_by_the_users_own_module(user_task: str) -> None:
    """Named as ``gymnasium.make`` names one, ``module:EnvId``: importing the module registers it, with
    its own keyword arguments and time limit."""
    task = get_task(user_task, target_return=-200.0)
    assert task.env_id == user_task and task.time_limit == 123 and task.target_source == "user"
    env = make_env(user_task)
    assert env.unwrapped.g == 2.5 and env.spec.max_episode_steps == 123
    module = user_task.split(":")[0]
    with pytest.raises(TaskError, match=f"unknown task '{module}:Nope-v0'"):
        get_task(f"{module}:Nope-v0", target_return=1.0)
    missing = r"'no_such_module_here:X-v0': cannot import its module 'no_such_module_here' \(ModuleNotFoundError"
    with pytest.raises(TaskError, match=missing):
        get_task("no_such_module_here:X-v0", target_return=1.0)


def test_unknown_task_suggests_close_names() -> None:
    with pytest.raises(TaskError, match=r"unknown task 'Hoper-v5'; did you mean Hopper-v5"):
        get_task("Hoper-v5")
