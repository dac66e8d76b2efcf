"""Discrete action spaces (issue 16, item 1): categorical BC, argmax experts, the residual
categorical head, the step accounting and the registry. Real CartPole / Acrobot, real SB3."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO

from acpstudy.config import BCConfig, EvalConfig
from acpstudy.data import Trajectories
from acpstudy.discrete import action_dim, check_action_space, expert_action_probability
from acpstudy.envs import make_vec_env
from acpstudy.errors import TaskError
from acpstudy.evaluation import VectorEvaluator
from acpstudy.experts import Expert, ExpertConfig, actor_from_model, centre_return, get_expert
from acpstudy.finetune import FineTuneConfig, fine_tune
from acpstudy.normalization import Normalizer, observation_statistics, wrap_vec_normalize
from acpstudy.policies import backbone_parameters, build_policy, policy_spec
from acpstudy.pretraining import behavioural_cloning
from acpstudy.tasks import DISCRETE_TASKS, TaskSpec, get_task, registry


@pytest.fixture(scope="module")
def cp_task() -> TaskSpec:
    return get_task("CartPole-v1")


@pytest.fixture(scope="module")
def cp_expert(cp_task: TaskSpec, cache_dir: Path) -> Expert:
    """The shipped CartPole expert (benchmarks/experts; trained in ~10 s where it is missing)."""
    return get_expert(cp_task, ExpertConfig(), cache_dir=cache_dir)


def _demos(expert: Expert, task: TaskSpec, n: int, seed: int) -> Trajectories:
    from acpstudy.demonstrations import collect_demonstrations

    return collect_demonstrations(expert, task, n, seed=seed)


def _bc_policy(task: TaskSpec, demos: Trajectories, *, residual: bool, epochs: int = 40, eps: float = 0.1):
    venv = make_vec_env(task.env_id, n_envs=1, seed=0)
    cls, kwargs = policy_spec(task.ppo, pretrained=True, residual=residual, log_std=-2.0)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    config = BCConfig(epochs=epochs, label_smoothing=eps)
    report = behavioural_cloning(policy, demos, Normalizer(obs_rms=None), config, seed=0)
    return policy, report, kwargs, venv


def test_discrete_tasks_are_listed_with_their_target_source() -> None:
    from acpstudy.cli import main

    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["tasks", "--json"]) == 0
    listed = {t["env_id"]: t for t in json.loads(out.getvalue())}
    for env_id, target in (("CartPole-v1", 500.0), ("Acrobot-v1", -73.506), ("MountainCar-v0", -110.423)):
        assert listed[env_id]["actions"] == "discrete"
        assert listed[env_id]["target_return"] == pytest.approx(target)
        assert listed[env_id]["target_source"] == f"rl_zoo3 benchmark: ppo on {env_id}"
        assert listed[env_id]["expert_algo"] == "ppo"
    assert listed["InvertedPendulum-v5"]["actions"] == "box"
    assert set(DISCRETE_TASKS) <= set(registry())
    # A Discrete task outside the registry is accepted with a target, not refused.
    assert get_task("CartPole-v0", target_return=195.0).discrete


def test_argmax_actor_gives_sb3s_deterministic_actions(cp_task: TaskSpec) -> None:
    model = PPO("MlpPolicy", make_vec_env(cp_task.env_id, n_envs=2, seed=0), n_steps=64, batch_size=64,
                n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    actor = actor_from_model(model)
    obs = np.random.default_rng(0).normal(size=(256, 4)).astype(np.float32)
    want, _ = model.predict(obs, deterministic=True)
    got = actor(obs)
    assert got.dtype == np.int64 and got.shape == (256,)
    np.testing.assert_array_equal(got, want)


def test_middle_action_baseline_of_acrobot_is_the_time_limit() -> None:
    # No torque never swings Acrobot up: -1 for each of its 500 steps.
    assert centre_return(get_task("Acrobot-v1"), episodes=4) == -500.0


def test_categorical_bc_learns_the_experts_actions(cp_task: TaskSpec, cp_expert: Expert) -> None:
    demos = _demos(cp_expert, cp_task, 1000, seed=0)
    assert demos.act_dim == 1 and set(np.unique(demos.actions)) <= {0.0, 1.0}
    policy, report, _, _ = _bc_policy(cp_task, demos, residual=False, epochs=200)  # the default (~4 s)
    # ln 2 at the start; the floor is the smoothed target's entropy, 0.199 for eps 0.1 and K = 2.
    assert report.initial_loss == pytest.approx(math.log(2), abs=0.01)
    assert 0.199 < report.final_loss < 0.6 * report.initial_loss
    fresh = _demos(cp_expert, cp_task, 1000, seed=1)  # states BC never saw
    obs = th.as_tensor(fresh.observations)
    greedy, _ = policy.predict(fresh.observations, deterministic=True)
    agreement = float(np.mean(greedy == fresh.actions[:, 0]))
    assert agreement > 0.93, agreement  # 0.953 measured; a constant action agrees on about half
    # Label smoothing 0.1 over K = 2 actions: the optimum gives the expert's action 0.95, not 1.
    p = expert_action_probability(policy, obs, th.as_tensor(fresh.actions))
    assert np.median(p) == pytest.approx(0.95, abs=0.03)


def test_without_label_smoothing_bc_saturates(cp_task: TaskSpec, cp_expert: Expert) -> None:
    demos = _demos(cp_expert, cp_task, 1000, seed=0)
    policy, _, _, _ = _bc_policy(cp_task, demos, residual=False, epochs=100, eps=0.0)
    p = expert_action_probability(policy, th.as_tensor(demos.observations), th.as_tensor(demos.actions))
    assert np.median(p) > 0.99


def test_residual_categorical_head_starts_as_the_bc_policy(cp_task: TaskSpec, cp_expert: Expert) -> None:
    demos = _demos(cp_expert, cp_task, 1000, seed=0)
    policy, _, kwargs, venv = _bc_policy(cp_task, demos, residual=True)
    obs = th.as_tensor(demos.observations)
    with th.no_grad():
        bc_probs = policy.get_distribution(obs).distribution.probs.clone()
    backbone = [p.detach().clone() for p in backbone_parameters(policy)]
    assert backbone
    venv = wrap_vec_normalize(venv, cp_task.ppo, obs_rms=observation_statistics(demos.observations)
                              if cp_task.ppo.normalize_obs else None, freeze_obs=True)
    # Target 0: the step-0 evaluation reaches it, so PPO holds the BC weights untouched.
    with VectorEvaluator(cp_task.env_id, n_episodes=2, seed=0) as ev:
        ft, model = fine_tune(policy, kwargs, venv, cp_task.ppo, FineTuneConfig(target=0.0, budget=256,
                              freeze_backbone=True), ev, seed=0)
    assert ft.reached and ft.n_fine == 0
    with th.no_grad():
        ppo_probs = model.policy.get_distribution(obs).distribution.probs
    assert th.equal(ppo_probs, bc_probs)
    # A few updates with an unreachable target: the head learns, the backbone stays bit-identical.
    # (Not one: the zoo's linear learning-rate schedule is 0 at the end of the budget.)
    venv2 = wrap_vec_normalize(make_vec_env(cp_task.env_id, n_envs=cp_task.ppo.n_envs, seed=0), cp_task.ppo,
                               obs_rms=None, freeze_obs=True)
    with VectorEvaluator(cp_task.env_id, n_episodes=2, seed=0) as ev:
        _, model = fine_tune(policy, kwargs, venv2, cp_task.ppo,
                             FineTuneConfig(target=1e9, budget=4 * cp_task.ppo.rollout_size, freeze_backbone=True,
                                            eval=EvalConfig(every=10_000, episodes=2, dense_until=0)), ev, seed=0)
    for before, after in zip(backbone, backbone_parameters(model.policy)):
        assert th.equal(before, after)
    with th.no_grad():
        assert not th.equal(model.policy.get_distribution(obs).distribution.probs, bc_probs)


def _run_json(args: list[str]) -> dict:
    from acpstudy.cli import main

    out = io.StringIO()
    with redirect_stdout(out):
        assert main(args) == 0
    return json.loads(out.getvalue())


def test_ap_on_cartpole_counts_every_step(cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ACPSTUDY_CACHE", str(cache_dir))
    r = _run_json(["run", "--task", "CartPole-v1", "--method", "ap", "--seed", "0", "--budget", "512",
                   "--n-exp", "300", "--set", "bc.epochs=5", "--json"])
    assert (r["n_exp"], r["n_rol"]) == (300, 0)
    assert 0 < r["n_fro"] + r["n_fine"] <= 512  # n_fro: the guards' frozen warm-up updates
    assert r["n_tot"] == r["n_exp"] + r["n_rol"] + r["n_fro"] + r["n_fine"]


@pytest.mark.slow
def test_acp_on_cartpole_reaches_g_tar_with_n_tot_the_sum_of_its_parts(
    cache_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ACPSTUDY_CACHE", str(cache_dir))
    # guard.actor_lr_scale=1: the 0.03 default measured on InvertedDoublePendulum (issue 12) takes
    # this run 567k steps and 7 minutes here (benchmarks/results/discrete/README.md); 62k without.
    r = _run_json(["run", "--task", "CartPole-v1", "--method", "acp", "--seed", "0", "--set",
                   "guard.actor_lr_scale=1", "--json"])
    assert r["reached"] and r["target"] == 500.0 and r["final_return"] >= 500.0
    assert r["n_exp"] == 1000 and r["n_rol"] == 1000 and r["t_ext"] > 500
    assert r["n_tot"] == r["n_exp"] + r["n_rol"] + r["n_fro"] + r["n_fine"]
    assert r["critic"] is not None and math.isfinite(r["critic"]["final_loss"])


def test_action_dim_counts_a_discrete_action_as_one_number(cp_task: TaskSpec) -> None:
    venv = make_vec_env(cp_task.env_id, n_envs=1, seed=0)
    assert action_dim(venv.action_space) == 1


def test_other_action_spaces_are_refused_in_one_line() -> None:
    with pytest.raises(TaskError, match="MultiDiscrete action space; .* or a Discrete one"):
        check_action_space(spaces.MultiDiscrete([2, 3]), "Toy-v0")
