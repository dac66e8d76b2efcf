"""The four pipelines end to end on InvertedPendulum-v5, with tiny budgets, and the pitfalls."""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from acpstudy.config import EvalConfig, replace
from acpstudy.data import Trajectories
from acpstudy.demonstrations import collect_demonstrations
from acpstudy.errors import ConfigError, DataError, TaskError
from acpstudy.experts import Expert, ExpertConfig
from acpstudy.objectives.objective import seed_result
from acpstudy.pipelines import Method, PipelineConfig, run_pipeline
from acpstudy.policies import ResidualActorCriticPolicy, policy_spec
from acpstudy.seeding import stage_seed, stage_seeds
from acpstudy.tasks import TaskSpec, get_task

TINY = dict(budget=96, n_exp=300, n_rol=200, eval=EvalConfig(every=64, episodes=3))


@pytest.mark.parametrize("method", ["np", "ap", "pirl", "acp"])
def test_step_accounting(method: str, ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path) -> None:
    config = PipelineConfig(task=ip_task, method=method, seed=1, **TINY)
    r = run_pipeline(config, cache_dir=cache_dir, expert=ip_expert)
    assert r.n_tot == r.n_exp + r.n_rol + r.n_fro + r.n_fine
    assert r.n_exp == (300 if method != "np" else 0)
    assert r.n_rol == (200 if method == "acp" else 0)  # rollouts stop at exactly n_rol steps
    assert r.n_fro + r.n_fine <= 96 or not r.reached
    assert (r.n_fro == 0) if method != "pirl" else True
    assert r.eval_steps == sum(p.eval_steps for p in r.curve) > 0
    d = json.loads(r.to_json())
    assert d["n_tot"] == r.n_tot and d["method"] == method and d["config"]["method"] == method
    assert d["provenance"]["versions"]["stable-baselines3"] and d["provenance"]["git_revision"]
    assert set(d["seeds"]) >= {"run", "demonstrations", "bc", "rollouts", "critic", "finetune", "evaluation", "expert"}
    assert set(d["config"]["guard"]) >= {"target_kl", "lr_warmup", "actor_lr_scale", "actor_frozen_updates",
                                         "normalize_advantage", "log_std_trainable"}
    assert ("critic_heldout_ev" in d) and ((d["critic_targets"] is not None) == (method == "acp"))
    if method == "acp":  # the seed's record (objectives.seed_result) takes the episodes from here
        episodes, kept = d["critic_targets"]["episodes"], d["critic_targets"]["kept"]
        assert episodes <= kept and (episodes == 0) == (kept == 0)
        assert seed_result(r, 96).critic_episodes == d["critic_targets"]["episodes"]
    assert r.n_fine + r.n_fro == 0 or d["early_updates"][0]["steps"] == 32  # one PPO rollout: 32 steps


def test_acp_fine_tunes_from_the_pretraining_statistics(
    ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path, tmp_path: Path
) -> None:
    # A target no policy reaches and one PPO rollout: the saved VecNormalize shows what fine-tuning used.
    config = PipelineConfig(
        task=ip_task.with_overrides(target_return=1e9), method="acp", seed=2, **{**TINY, "budget": 32}
    )
    r = run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, output_dir=tmp_path)
    with (tmp_path / "vecnormalize.pkl").open("rb") as fh:
        vn = pickle.load(fh)
    demos = collect_demonstrations(ip_expert, ip_task, 300, seed=stage_seed(2, "demonstrations"))
    # pitfall 1: observation statistics are the demonstrations' and stayed frozen through PPO
    np.testing.assert_allclose(vn.obs_rms.mean, demos.observations.mean(axis=0), rtol=1e-6, atol=1e-9)
    # (SB3's RunningMeanStd starts from a prior of weight 1e-4 with variance 1: 1e-4/300 off at most)
    np.testing.assert_allclose(vn.obs_rms.var, demos.observations.var(axis=0), rtol=1e-5, atol=1e-6)
    # pitfall 2: the return statistic started from the rollouts' (steps t < T) and then saw PPO's 32
    kept = r.n_rol  # every rollout step of InvertedPendulum here is at t < T (episodes end early)
    assert vn.ret_rms.count == pytest.approx(1e-4 + kept + 32)
    # pitfall 4 (gamma): VecNormalize uses PPO's gamma from the zoo, not SB3's default 0.99
    assert vn.gamma == 0.999 == ip_task.gamma
    assert (tmp_path / "model.zip").is_file() and (tmp_path / "demonstrations.npz").is_file()
    assert json.loads((tmp_path / "result.json").read_text())["n_tot"] == r.n_tot


def test_np_keeps_the_zoo_network_and_pretraining_uses_relu(ip_task: TaskSpec) -> None:
    cls, kw = policy_spec(ip_task.ppo, pretrained=False, residual=True, log_std=-2.0)
    assert cls is ActorCriticPolicy and kw["activation_fn"] is nn.Tanh and kw["log_std_init"] == 0.0
    cls, kw = policy_spec(ip_task.ppo, pretrained=True, residual=True, log_std=-2.0)
    assert cls is ResidualActorCriticPolicy and kw["activation_fn"] is nn.ReLU and kw["log_std_init"] == -2.0
    assert kw["head_arch"] == (64,)
    cls, _ = policy_spec(ip_task.ppo, pretrained=True, residual=False, log_std=-2.0)
    assert cls is ActorCriticPolicy


def test_experts_have_their_own_seeds() -> None:
    # pitfall 5: an expert and an NP run of the same seed must not share a random stream
    assert stage_seed(0, "expert") != stage_seed(0, "finetune")
    assert len(set(stage_seeds(0).values())) == len(stage_seeds(0))
    assert stage_seeds(0) != stage_seeds(1)


def test_user_demonstrations_replace_the_expert(ip_task: TaskSpec, ip_demos: Trajectories, cache_dir: Path) -> None:
    config = PipelineConfig(task=ip_task, method="ap", seed=0, **{**TINY, "n_exp": 500})
    r = run_pipeline(config, cache_dir=cache_dir, demonstrations=ip_demos)
    assert r.n_exp == 500 and r.expert == {"source": ip_demos.source}

    other = get_task("InvertedDoublePendulum-v5")
    with pytest.raises(DataError, match="recorded on InvertedPendulum-v5"):
        run_pipeline(PipelineConfig(task=other, method="ap", **TINY), cache_dir=cache_dir, demonstrations=ip_demos)


def test_the_std_floor_reaches_fine_tuning(ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path,
                                           tmp_path: Path) -> None:
    config = PipelineConfig(task=ip_task.with_overrides(target_return=1e9), method="ap", seed=2, obs_min_std=0.5,
                            **{**TINY, "budget": 32})
    run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, output_dir=tmp_path)
    with (tmp_path / "vecnormalize.pkl").open("rb") as fh:
        vn = pickle.load(fh)
    demos = collect_demonstrations(ip_expert, ip_task, 300, seed=stage_seed(2, "demonstrations"))
    np.testing.assert_allclose(vn.obs_rms.var, np.maximum(demos.observations.var(axis=0), 0.25), rtol=1e-5, atol=1e-6)
    assert (demos.observations.var(axis=0) < 0.25).any()  # the floor did lift a dimension


def test_updating_statistics_keep_the_given_weight_into_fine_tuning(ip_task: TaskSpec, ip_expert: Expert,
                                                                     cache_dir: Path, tmp_path: Path) -> None:
    """The statistics update by the task's default (as HumanoidStandup's do), from the given weight."""
    running = dataclasses.replace(ip_task.with_overrides(target_return=1e9), freeze_obs_stats=False)
    config = PipelineConfig(task=running, method="ap", seed=2, obs_stats_weight=10**6, **{**TINY, "budget": 32})
    result = run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, output_dir=tmp_path)
    with (tmp_path / "vecnormalize.pkl").open("rb") as fh:
        vn = pickle.load(fh)
    assert 10**6 < vn.obs_rms.count <= 10**6 + 64  # the weight, plus the steps fine-tuning took
    assert result.config["obs_stats_weight"] == 10**6 and result.config["freeze_obs_stats"] is False
    assert "obs_stats_weight" not in PipelineConfig(task=ip_task, method="ap").to_dict()  # old records still match


def test_humanoid_standup_fine_tunes_with_running_statistics_by_default() -> None:
    from acpstudy.params import make_config, read_param

    standup, hopper = get_task("HumanoidStandup-v5"), get_task("Hopper-v5")
    assert not standup.freeze_obs_stats and hopper.freeze_obs_stats
    assert PipelineConfig(task=standup, method="acp").to_dict()["freeze_obs_stats"] is False
    assert PipelineConfig(task=standup, method="acp", freeze_obs_stats=True).to_dict()["freeze_obs_stats"] is True
    assert PipelineConfig(task=hopper, method="acp").to_dict()["freeze_obs_stats"] is True
    assert read_param(make_config(standup, "ap"), "freeze_obs_stats") is False
    assert PipelineConfig(task=standup, method="ap", obs_stats_weight=1000).obs_stats_weight == 1000
    with pytest.raises(ConfigError, match="it needs freeze_obs_stats=false"):
        PipelineConfig(task=standup, method="ap", freeze_obs_stats=True, obs_stats_weight=1000)
    for task in (standup, hopper):  # NP normalises with its own running statistics, none from demonstrations
        with pytest.raises(ConfigError, match="NP has none"):
            PipelineConfig(task=task, method="np", obs_stats_weight=1000)
    # the task record names the setting only where it is not the default, so older records still match
    assert standup.to_dict()["freeze_obs_stats"] is False and "freeze_obs_stats" not in hopper.to_dict()
    # the residual backbone's own statistics: recorded only where they can differ from PPO's
    assert PipelineConfig(task=standup, method="acp").to_dict()["backbone_fixed_stats"] is True
    unfixed = make_config(standup, "acp", params={"backbone_fixed_stats": False})
    assert read_param(unfixed, "backbone_fixed_stats") is False
    for config in (PipelineConfig(task=hopper, method="acp"), PipelineConfig(task=standup, method="ap"),
                   PipelineConfig(task=standup, method="acp", residual=False),
                   PipelineConfig(task=standup, method="acp", freeze_obs_stats=True)):
        assert "backbone_fixed_stats" not in config.to_dict()


@pytest.mark.parametrize("fixed", [True, False])
def test_acps_backbone_keeps_the_demonstration_statistics_where_ppos_run(
    fixed: bool, ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path, tmp_path: Path
) -> None:
    from stable_baselines3.common.save_util import load_from_zip_file

    running = dataclasses.replace(ip_task.with_overrides(target_return=1e9), freeze_obs_stats=False)
    config = PipelineConfig(task=running, method="acp", seed=2, backbone_fixed_stats=fixed, **{**TINY, "budget": 64})
    result = run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, output_dir=tmp_path)
    assert result.config["backbone_fixed_stats"] is fixed
    policy = load_from_zip_file(tmp_path / "model.zip")[1]["policy"]
    scale, shift = policy["mlp_extractor.backbone_scale"], policy["mlp_extractor.backbone_shift"]
    identity = bool((scale == 1).all() and (shift == 0).all())
    assert identity is not fixed  # the saved model carries what its backbone sees


def test_the_whole_actor_keeps_the_demonstration_statistics_where_asked(
    ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path, tmp_path: Path
) -> None:
    from stable_baselines3.common.save_util import load_from_zip_file

    from acpstudy.params import make_config, read_param

    running = dataclasses.replace(ip_task.with_overrides(target_return=1e9), freeze_obs_stats=False)
    assert read_param(make_config(running, "acp", params={"actor_fixed_stats": True}), "actor_fixed_stats") is True
    config = PipelineConfig(task=running, method="acp", seed=2, actor_fixed_stats=True, **{**TINY, "budget": 64})
    result = run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, output_dir=tmp_path)
    # recorded; the backbone's own setting is moot then (it sees the actor's input) and not recorded
    assert result.config["actor_fixed_stats"] is True and "backbone_fixed_stats" not in result.config
    policy = load_from_zip_file(tmp_path / "model.zip")[1]["policy"]
    assert not bool((policy["pi_features_extractor.shift"] == 0).all())  # the actor's input renormalised
    assert bool((policy["vf_features_extractor.shift"] == 0).all())  # the critic's PPO's
    assert bool((policy["mlp_extractor.backbone_shift"] == 0).all())  # not renormalised twice
    # recorded only where it changes something, so that every earlier configuration keeps its record
    frozen = dataclasses.replace(running, freeze_obs_stats=True)
    for kept in (PipelineConfig(task=running, method="ap"),
                 PipelineConfig(task=frozen, method="ap", actor_fixed_stats=True)):
        assert "actor_fixed_stats" not in kept.to_dict()
    with pytest.raises(ConfigError, match="actor_fixed_stats keeps the demonstration statistics for the actor: NP"):
        PipelineConfig(task=running, method="np", actor_fixed_stats=True)


def test_config_validation() -> None:
    task = get_task("InvertedPendulum-v5")
    with pytest.raises(ConfigError, match="obs_min_std must be a finite number >= 0"):
        PipelineConfig(task=task, method="ap", obs_min_std=-0.1)
    with pytest.raises(ConfigError, match="it needs freeze_obs_stats=false"):
        PipelineConfig(task=task, method="ap", obs_stats_weight=1000)
    with pytest.raises(ConfigError, match="obs_stats_weight must be an integer >= 1"):
        PipelineConfig(task=task, method="ap", freeze_obs_stats=False, obs_stats_weight=0)
    with pytest.raises(ConfigError, match="n_rol"):
        PipelineConfig(task=task, method="acp", n_rol=-1)
    with pytest.raises(ConfigError, match="tau must lie in"):
        PipelineConfig(task=task, method="acp", tau=2000.0)
    # tau only matters with the extended step limit
    PipelineConfig(task=task, method="acp", tau=2000.0, extended_step_limit=False)
    with pytest.raises(ConfigError, match="method"):
        PipelineConfig(task=task, method="bc")
    with pytest.raises(TaskError, match="no default target"):
        PipelineConfig(task=dataclasses.replace(task, target_return=None), method="np")
    assert PipelineConfig(task=task, method=Method.ACP).t_ext == 3302
    assert PipelineConfig(task=task, method=Method.ACP, extended_step_limit=False).t_ext == 1000
    with pytest.raises(ConfigError, match="rollout_mode must be one of steps, episodes"):
        PipelineConfig(task=task, method="acp", rollout_mode="all")


def test_guards_are_named_parameters_recorded_in_the_config() -> None:
    from acpstudy.config import GuardConfig
    from acpstudy.params import make_config, parse_assignment

    task = get_task("InvertedPendulum-v5")
    assert parse_assignment("guard.target_kl=none") == ("guard.target_kl", None)
    with pytest.raises(ConfigError, match=r"guard.actor_lr_scale must lie in \(0.0, 10.0\], got 0.0"):
        make_config(task, "ap", params={"guard.actor_lr_scale": "0"})
    with pytest.raises(ConfigError, match="guard.lr_warmup must be an integer"):
        parse_assignment("guard.lr_warmup=1.5")
    config = make_config(task, "acp", params={"guard.target_kl": "0.02", "guard.actor_frozen_updates": 3})
    assert config.guard_config.target_kl == 0.02 and config.guard_config.actor_frozen_updates == 3
    assert config.to_dict()["guard"]["target_kl"] == 0.02
    # NP is PPO from scratch: no guard unless one is asked for
    assert make_config(task, "np").guard_config == GuardConfig.off()
    assert make_config(task, "ap").guard_config == GuardConfig()
    assert make_config(task, "np", params={"guard.target_kl": 0.05}).guard_config.target_kl == 0.05


def test_a_task_s_measured_guard_is_the_pretrained_methods_default() -> None:
    from acpstudy.config import GuardConfig
    from acpstudy.params import make_config

    idp = get_task("InvertedDoublePendulum-v5")
    assert idp.guard == GuardConfig(actor_lr_scale=0.03, lr_warmup=10) and GuardConfig() == GuardConfig.off()
    for method in ("ap", "pirl", "acp"):
        assert make_config(idp, method).to_dict()["guard"]["actor_lr_scale"] == 0.03
    assert make_config(idp, "np").guard_config == GuardConfig.off()
    # a --set changes one guard and keeps the task's others
    both = make_config(idp, "acp", params={"guard.target_kl": 0.01}).guard_config
    assert (both.target_kl, both.actor_lr_scale) == (0.01, 0.03)
    assert make_config(idp, "acp", params={"guard.actor_lr_scale": 1, "guard.lr_warmup": 0}).guard_config == \
        GuardConfig.off()
    assert make_config(get_task("Reacher-v5"), "acp").guard_config == GuardConfig(actor_frozen_updates=5)
    assert make_config(get_task("InvertedPendulum-v5"), "acp").guard_config == GuardConfig.off()
    assert make_config(get_task("Walker2d-v5"), "ap").guard_config == GuardConfig(actor_lr_scale=0.03)


def test_tau_follows_the_gamma_ppo_uses() -> None:
    task = get_task("InvertedPendulum-v5")
    default = PipelineConfig(task=task, method="acp")
    assert default.tolerance == pytest.approx(0.1 * 1.0 / (1 - 0.999))
    searched = PipelineConfig(task=task, method="acp", ppo=replace(task.ppo, gamma=0.99))
    assert searched.tolerance == pytest.approx(0.1 * 1.0 / (1 - 0.99))  # not the zoo's 0.999
    # and with it the extended step limit and the tail a cut rollout state needs
    assert searched.t_ext == 1000 + 230 and searched.min_tail == 230


def test_expert_config_is_part_of_the_result(ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path) -> None:
    config = PipelineConfig(task=ip_task, method="ap", expert=ExpertConfig(seed=0), **TINY)
    r = run_pipeline(config, cache_dir=cache_dir)  # the cached expert of the session
    assert r.expert is not None and r.expert["cache_key"] == ip_expert.info.cache_key
    assert r.expert["achieved_return"] >= r.expert["target_return"]


def test_a_screen_passes_screen_at_of_the_way_from_the_trivial_return_to_g_tar(ip_task: TaskSpec) -> None:
    from acpstudy.experts.targets import screen_threshold, trivial_return

    assert screen_threshold(ip_task, EvalConfig()) == -np.inf  # no screen: every evaluation in full
    r0 = trivial_return(ip_task)
    assert 0 < r0 < ip_task.target_return
    assert screen_threshold(ip_task, EvalConfig(screen=5, screen_at=0.8)) == pytest.approx(
        r0 + 0.8 * (ip_task.target_return - r0))
    # a target at or below the trivial return leaves nothing to screen against
    assert screen_threshold(ip_task.with_overrides(target_return=r0), EvalConfig(screen=5)) == -np.inf
    # while the screen is off the recorded configuration is the one earlier records hold
    assert "screen" not in PipelineConfig(task=ip_task, method=Method.ACP).to_dict()["eval"]
    # far evaluations: eval.far_at of the same way, never far while off
    from acpstudy.experts.targets import far_threshold

    assert far_threshold(ip_task, EvalConfig()) == -np.inf
    assert far_threshold(ip_task, EvalConfig(every=1000, far_every=5000, far_at=0.4)) == pytest.approx(
        r0 + 0.4 * (ip_task.target_return - r0))
    assert "far_every" not in PipelineConfig(task=ip_task, method=Method.ACP).to_dict()["eval"]


def test_pusher_s_floor_keeps_the_object_off_the_clip_in_fresh_episodes() -> None:
    """Table I's one Pusher episode holds the object still: without the task's floor its
    coordinates, std 0 there, sit at the clip on every step of every other episode."""
    from acpstudy.experts import load_expert
    from acpstudy.normalization import Normalizer, observation_statistics

    task = get_task("Pusher-v5")
    expert = load_expert(Path(__file__).parents[1] / "benchmarks/experts/Pusher-v5/policy.npz", task)
    demos = collect_demonstrations(expert, task, 100, seed=0)
    fresh = collect_demonstrations(expert, task, 500, seed=1).observations
    obj = slice(17, 19)  # the object's x, y
    assert np.all(demos.observations[:, obj].std(0) < 1e-6)
    unfloored = Normalizer(obs_rms=observation_statistics(demos.observations)).observations(fresh)
    assert np.mean(np.abs(unfloored[:, obj]) >= 10) > 0.75
    assert PipelineConfig(task=task, method="ap").min_std == task.obs_min_std == 0.1
    floored = Normalizer(obs_rms=observation_statistics(demos.observations, min_std=task.obs_min_std))
    assert np.max(np.abs(floored.observations(fresh)[:, obj])) < 10
