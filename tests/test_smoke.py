"""Every task of the paper: its expert recipe trains on its backend, and ACP runs end to end on it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from acpstudy.config import EvalConfig
from acpstudy.envs import make_vec_env
from acpstudy.errors import ExpertError
from acpstudy.experts import Expert, ExpertConfig, ExpertInfo, actor_from_model, train_expert
from acpstudy.experts.recipe import algorithm_class, recipe
from acpstudy.pipelines import PipelineConfig, run_pipeline
from acpstudy.tasks import PAPER_TASKS, get_task


def _task(env_id: str):
    # HumanoidStandup and Pusher get their measured targets from the registry; a stand-in keeps
    # this test independent of them.
    task = get_task(env_id)
    return task if task.target_return is not None else get_task(env_id, target_return=1e5)


def _briefly_trained_expert(task) -> Expert:
    """The task's expert recipe (algorithm, backend, zoo hyperparameters) trained for 150 steps."""
    r = recipe(task, task.expert_algo)
    venv = make_vec_env(task.env_id, n_envs=r.n_envs, seed=0, flatten=not task.goal_conditioned)
    kwargs = r.build_kwargs(task)
    if r.off_policy:  # learn within the 150 steps (Fetch: after its first 50-step episodes)
        kwargs.update(learning_starts=100, buffer_size=1000)
    model = algorithm_class(r.algo, r.backend)(r.policy, venv, seed=0, device="cpu", **kwargs)
    model.learn(150)
    return Expert(actor_from_model(model), ExpertInfo(env_id=task.env_id, algo=r.algo, source="test",
                                                      backend=r.backend))


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_id", [pytest.param(t, marks=pytest.mark.integration) if t == "Hopper-v5" else t for t in PAPER_TASKS]
)
def test_each_paper_task_runs_acp_end_to_end(env_id: str, tmp_path: Path) -> None:
    task = _task(env_id)
    expert = _briefly_trained_expert(task)
    assert expert.info.backend == ("sb3" if task.expert_algo == "ppo" else "sbx")
    ppo = dataclasses.replace(task.ppo, n_steps=64 // task.ppo.n_envs)
    # whole rollout episodes: 64 fixed steps leave no critic targets where T_ext - T > 64
    config = PipelineConfig(task=task, method="acp", n_exp=64, n_rol=64, budget=64, ppo=ppo,
                            eval=EvalConfig(every=64, episodes=2), rollout_mode="episodes")
    r = run_pipeline(config, cache_dir=tmp_path, expert=expert)
    assert r.n_exp == 64 and r.n_rol >= 64
    # the budget covers n_fro + n_fine: Reacher's default guard freezes the actor for 5 updates
    assert r.n_fro + r.n_fine == 64 or (r.reached and r.n_fro + r.n_fine == 0)
    assert r.n_tot == r.n_exp + r.n_rol + r.n_fro + r.n_fine
    assert r.expert is not None and r.expert["algo"] == task.expert_algo
    assert r.t_ext is not None and r.t_ext >= task.time_limit
    assert r.bc is not None and r.critic is not None


@pytest.mark.slow
def test_a_weak_expert_is_never_handed_over() -> None:
    # 150 training steps of Hopper's TQC score far below the window: one error, not an expert
    with pytest.raises(ExpertError, match=r"no tqc expert of Hopper-v5 landed in the window \[\d+, \d+\]"):
        train_expert(get_task("Hopper-v5"), ExpertConfig(budget=150, eval_every=150, eval_episodes=2))
