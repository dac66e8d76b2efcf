from __future__ import annotations

import logging
from pathlib import Path

import optuna
import pytest

from acpstudy.errors import ConfigError
from acpstudy.experts import Expert
from acpstudy.finetune import CurvePoint
from acpstudy.objectives import (
    VALUE_RULE,
    Dimension,
    Objective,
    penalised_n_tot,
    reached_within_budget,
    resolve_tau,
    search_space,
    trial_step,
)
from acpstudy.objectives.objective import Shortfall, seed_result, seed_value, value_rule
from acpstudy.pipelines import PipelineResult
from acpstudy.records import SeedResult
from acpstudy.tasks import TaskSpec

#: Everything fixed but the PPO learning rate: a trial of AP takes a few seconds (evaluations on the
#: regular grid only).
QUICK = {"n_exp": 300, "bc.epochs": 20, "eval.every": 256, "eval.episodes": 5, "eval.dense_until": 0}


def test_spaces_are_registered_per_method(ip_task: TaskSpec) -> None:
    names = lambda m: {d.name for d in search_space(m, ip_task).dimensions}  # noqa: E731
    assert "n_rol" not in names("ap") and "tau" not in names("acp-no-ext") and "tau" in names("acp")
    assert "pirl_threshold" in names("pirl") and names("np") == {d for d in names("np") if d.startswith("ppo.")}
    assert {"ppo.learning_rate", "ppo.n_steps", "ppo.batch_size", "ppo.n_epochs", "ppo.gamma", "ppo.gae_lambda",
            "ppo.clip_range", "ppo.ent_coef", "ppo.vf_coef", "ppo.max_grad_norm"} <= names("np")
    assert {"bc.learning_rate", "bc.epochs", "bc.batch_size", "critic.learning_rate", "critic.epochs", "n_rol",
            "n_exp", "tau"} <= names("acp")
    # the fine-tuning guards: the same dimensions for every pretrained method, none for NP
    guards = {"guard.target_kl", "guard.lr_warmup", "guard.actor_lr_scale", "guard.actor_frozen_updates",
              "guard.normalize_advantage", "guard.log_std_trainable"}
    assert all(guards <= names(m) for m in ("ap", "pirl", "acp", "acp-no-ext", "acp-no-res"))
    assert not guards & names("np")


def test_fixing_and_bounds(ip_task: TaskSpec) -> None:
    space = search_space("acp", ip_task, fixed={"n_rol": "2000", "ppo.gamma": 0.99},
                         ranges={"ppo.learning_rate": (1e-4, 2e-4)})
    names = {d.name for d in space.dimensions}
    assert "n_rol" not in names and "ppo.gamma" not in names and space.fixed == {"n_rol": 2000, "ppo.gamma": 0.99}
    lr = next(d for d in space.dimensions if d.name == "ppo.learning_rate")
    assert (lr.low, lr.high) == (1e-4, 2e-4)
    with pytest.raises(ConfigError, match=r"inverted or empty bounds \[0.001, 1e-05\]"):
        search_space("acp", ip_task, ranges={"ppo.learning_rate": (1e-3, 1e-5)})
    with pytest.raises(ConfigError, match="log-scale bounds must be > 0"):
        search_space("acp", ip_task, ranges={"ppo.learning_rate": (0.0, 1e-3)})
    with pytest.raises(ConfigError, match="unknown parameter 'ppo.lr'"):
        search_space("acp", ip_task, fixed={"ppo.lr": 1})
    with pytest.raises(ConfigError, match="not a searched dimension"):
        search_space("np", ip_task, ranges={"n_rol": (1, 10)})


def test_searching_a_few_dimensions_leaves_the_rest_at_their_defaults(ip_task: TaskSpec) -> None:
    space = search_space("acp", ip_task, only=("ppo.learning_rate", "n_rol"), ranges={"n_rol": (200, 400)})
    assert [d.name for d in space.dimensions] == ["ppo.learning_rate", "n_rol"]
    assert next(d for d in space.dimensions if d.name == "n_rol").high == 400
    trial = optuna.create_study().ask()
    assert set(space.sample(trial)) == {"ppo.learning_rate", "n_rol"}  # n_exp etc.: the defaults
    with pytest.raises(ConfigError, match="only=n_rol: not a searched dimension of np"):
        search_space("np", ip_task, only=("ppo.learning_rate", "n_rol"))


def test_reparametrised_sampling_records_true_values(ip_task: TaskSpec) -> None:
    space = search_space("acp", ip_task)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    values = resolve_tau(space.sample(trial), ip_task, space)
    assert trial.params["one_minus_ppo.gamma"] == pytest.approx(1 - values["ppo.gamma"])
    assert values["ppo.n_steps"] == 2 ** trial.params["log2_ppo.n_steps"]
    assert values["tau"] == pytest.approx(values["tau_fraction"] * 1.0 / (1 - values["ppo.gamma"]))
    assert 0.9 <= values["ppo.gamma"] <= 0.9999


def test_dimensions_round_trip() -> None:
    d = Dimension("ppo.gamma", "one_minus_log", 0.9, 0.999)
    assert Dimension.from_dict(d.to_dict()) == d
    with pytest.raises(ConfigError):
        Dimension("ppo.gamma", "one_minus_log", 0.9, 1.5)


def test_trial_steps_keep_seeds_apart() -> None:
    assert trial_step(0, 5000, 10_000) == 5000 and trial_step(1, 0, 10_000) == 10_001


def _objective(task: TaskSpec, expert: Expert, cache: Path, **fixed: object) -> Objective:
    space = search_space("ap", task, fixed={**QUICK, **fixed}, ranges={"ppo.learning_rate": (1e-4, 3e-4)})
    space = type(space)(tuple(d for d in space.dimensions if d.name == "ppo.learning_rate"), space.fixed)
    return Objective(task=task, method="ap", seeds=(0, 1), budget=512, space=space, cache_dir=cache, expert=expert)


def test_a_seed_that_misses_the_target_counts_the_budget(ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path) -> None:
    impossible = ip_task.with_overrides(target_return=1e9)
    objective = _objective(impossible, ip_expert, cache_dir)
    study = optuna.create_study()
    study.optimize(objective, n_trials=1)
    t = study.trials[0]
    assert t.state == optuna.trial.TrialState.COMPLETE
    assert t.value == 300 + 0 + 512  # n_exp + n_rol + budget, for each seed
    assert t.user_attrs["reached"] is False and t.user_attrs["n_reached"] == 0
    per_seed = t.user_attrs["per_seed"]
    assert [s["seed"] for s in per_seed] == [0, 1]
    assert all(s["n_tot"] == s["n_exp"] + s["n_rol"] + s["n_fro"] + s["n_fine"] for s in per_seed)
    assert t.user_attrs["params"]["n_exp"] == 300 and "ppo.learning_rate" in t.user_attrs["params"]
    assert t.user_attrs["provenance"]["git_revision"] and t.user_attrs["provenance"]["versions"]["optuna"]
    assert len(t.user_attrs["curves"]) == 2 and t.user_attrs["curves"][0]["steps"][0] == 0
    # one report per evaluation, seeds apart
    assert min(t.intermediate_values) == 0 and max(t.intermediate_values) == trial_step(1, 512, 512)


def test_a_trial_under_the_shortfall_rule_adds_each_miss_s_shortfall(ip_task: TaskSpec, ip_expert: Expert,
                                                                     cache_dir: Path) -> None:
    """A real AP trial: G_tar 2,000 lies out of reach (at most 1,000 steps of reward 1)."""
    far = ip_task.with_overrides(target_return=2000.0)
    objective = _objective(far, ip_expert, cache_dir)
    objective.shortfall = Shortfall(target=2000.0, r0=10.0)
    study = optuna.create_study()
    study.optimize(objective, n_trials=1)
    t = study.trials[0]
    assert t.state == optuna.trial.TrialState.COMPLETE and t.user_attrs["n_reached"] == 0
    shares = [512 * (2000.0 - max(c["mean"])) / 1990.0 for c in t.user_attrs["curves"]]  # means stored to 4 places
    assert [s["value"] for s in t.user_attrs["per_seed"]] == pytest.approx([300 + 512 + x for x in shares], abs=1)
    assert t.value == pytest.approx(300 + 512 + sum(shares) / 2, abs=1) and t.value > 300 + 512 + 200
    assert "G_tar 2000, R_0 10" in t.user_attrs["value_rule"]


def test_pruned_is_not_failed_and_failures_say_why(ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path) -> None:
    class AlwaysPrune(optuna.pruners.BasePruner):
        def prune(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> bool:
            return trial.last_step is not None and trial.last_step >= 256

    impossible = ip_task.with_overrides(target_return=1e9)
    study = optuna.create_study(pruner=AlwaysPrune())
    study.optimize(_objective(impossible, ip_expert, cache_dir), n_trials=1)
    t = study.trials[0]
    assert t.state == optuna.trial.TrialState.PRUNED and t.user_attrs["per_seed"] == []
    assert sorted(t.intermediate_values) == [0, 256] and t.intermediate_values[256] > 1e9 - 1001  # the shortfall

    broken = _objective(ip_task, ip_expert, cache_dir, **{"ppo.gae_lambda": 0.95})
    broken.seeds = (0,)
    broken.budget = 0  # an invalid budget: the pipeline config rejects it inside the trial
    study.optimize(broken, n_trials=1, catch=(Exception,))
    t = study.trials[1]
    assert t.state == optuna.trial.TrialState.FAIL
    assert t.user_attrs["failure"].startswith("ConfigError: budget must be an integer >= 1")


def _result(n_fine: int, reached: bool, n_exp: int = 100, n_rol: int = 0) -> PipelineResult:
    return PipelineResult(env_id="InvertedPendulum-v5", method="ap", seed=0, n_exp=n_exp, n_rol=n_rol, n_fro=0,
                          n_fine=n_fine, reached=reached, target=950.0, final_return=0.0, pretrained_return=None,
                          eval_steps=0, curve=(), wall_seconds={}, seeds={}, config={}, provenance={})


def test_penalty_rule_uses_the_budget() -> None:
    assert penalised_n_tot(_result(4000, False, n_rol=900), 10_000) == 11_000
    assert penalised_n_tot(_result(4000, True, n_rol=900), 10_000) == 5000


def test_a_hit_past_the_budget_is_a_miss_and_the_value_is_monotone_in_steps() -> None:
    """PPO's last rollout overshoots the budget: a hit at 10,240 fine-tuning steps of a 10,000
    budget counted 10,340 and ranked below a miss (10,100)."""
    budget = 10_000
    late = _result(10_240, True)
    assert not reached_within_budget(late, budget) and penalised_n_tot(late, budget) == 10_100
    assert reached_within_budget(_result(budget, True), budget)  # exactly at the budget: a hit
    record = seed_result(late, budget)
    assert record.reached is False and record.reached_after_budget is True and record.value == 10_100
    assert record.n_fine == 10_240  # what was measured stays recorded
    assert SeedResult.from_dict(record.to_dict()) == record  # as Optuna stores it, and back
    # more steps never score better, and no hit scores worse than a miss
    outcomes = [(n, hit) for n in range(0, 12_001, 40) for hit in (True, False)]
    values = [penalised_n_tot(_result(n, hit), budget) for n, hit in outcomes]
    miss = penalised_n_tot(_result(0, False), budget)
    assert all(v <= miss for v in values)
    hits = [penalised_n_tot(_result(n, True), budget) for n in range(0, 12_001, 40)]
    assert hits == sorted(hits)
    # the report of an overshooting evaluation stays within its seed's steps
    assert trial_step(0, 10_240, budget) == budget < trial_step(1, 0, budget)


def _curve(*means: float) -> tuple[CurvePoint, ...]:
    return tuple(CurvePoint(steps=1000 * i, mean=m, std=0.0) for i, m in enumerate(means))


def test_the_shortfall_rule_ranks_misses_by_how_close_they_came_and_leaves_hits_alone() -> None:
    """Under the budget rule every miss of a trial counts the same, so a search on a task that no
    configuration reaches learns nothing; the shortfall rule ranks misses by their best return."""
    import dataclasses

    budget, rule = 10_000, Shortfall(target=950.0, r0=50.0)
    miss = lambda *means: dataclasses.replace(_result(budget, False), curve=_curve(*means))  # noqa: E731
    # best return 860 (a tenth of the way short) beats best 500 (half way), whatever came after it
    close, far = seed_value(miss(100.0, 860.0, 300.0), budget, rule), seed_value(miss(500.0, 400.0), budget, rule)
    assert close == 100 + budget + 1000 and far == 100 + budget + 5000 and close < far
    assert seed_value(miss(0.0), budget, rule) == seed_value(miss(), budget, rule) == 100 + 2 * budget  # capped
    # hits count n_tot as before; every miss still counts at least every hit
    hits = [seed_value(_result(n, True), budget, rule) for n in range(0, budget + 1, 500)]
    assert hits == [penalised_n_tot(_result(n, True), budget) for n in range(0, budget + 1, 500)]
    assert max(hits) <= min(close, far, penalised_n_tot(miss(949.0), budget))
    # PPO's last rollout past the budget reached G_tar: a miss, with no shortfall to add
    late = dataclasses.replace(_result(budget + 240, True), curve=_curve(100.0, 960.0))
    assert seed_value(late, budget, rule) == penalised_n_tot(late, budget)
    assert seed_value(miss(860.0), budget) == penalised_n_tot(miss(860.0), budget)  # the budget rule: unchanged
    record = seed_result(miss(860.0), budget, rule)
    assert record.value == close and record.reached is False
    assert "R_0 50" in value_rule(rule) and value_rule(None) == VALUE_RULE


def test_the_seed_record_keeps_the_critics_held_out_fit() -> None:
    """Issue 15 asks, per task, how well ACP's critic fitted: the record of an ACP seed keeps it."""
    import dataclasses

    from acpstudy.pretraining import FitReport

    fit = FitReport(initial_loss=4.0, final_loss=1.0, gradient_steps=10, samples=900, wall_seconds=0.1,
                    validation_explained_variance=0.56789)
    record = seed_result(dataclasses.replace(_result(400, True, n_rol=900), method="acp", critic=fit), 10_000)
    assert record.critic_heldout_ev == 0.5679
    assert SeedResult.from_dict(record.to_dict()) == record
    assert seed_result(_result(400, True), 10_000).critic_heldout_ev is None  # AP: no critic pretrained
    # how many rollout states were targets: 0 says the critic stayed untrained (every return cut
    # short by more than tau, Swimmer's n_rol = 1000 < T_ext - T), which a blank EV alone does not
    targets = {"kept": 0, "episodes": 0, "after_time_limit": 0, "short_tail": 1000}
    untrained = dataclasses.replace(_result(400, True, n_rol=1000), method="acp", critic_targets=targets)
    kept = seed_result(untrained, 10_000)
    assert kept.critic_targets == 0 and kept.critic_heldout_ev is None
    assert SeedResult.from_dict(kept.to_dict()) == kept and kept.to_dict()["critic_targets"] == 0
    ap = seed_result(_result(400, True), 10_000)
    assert ap.critic_targets is None and "critic_targets" not in ap.to_dict()  # old records read as before
    # and the episodes the targets came from: with one, the held-out set is its own last part in time
    one = dataclasses.replace(untrained, critic_targets={**targets, "kept": 600, "episodes": 1}, critic=fit)
    single = seed_result(one, 10_000)
    assert (single.critic_targets, single.critic_episodes) == (600, 1)
    assert SeedResult.from_dict(single.to_dict()) == single and single.to_dict()["critic_episodes"] == 1
    assert ap.critic_episodes is None and "critic_episodes" not in ap.to_dict()


def test_a_retried_trial_keeps_the_seeds_its_failed_run_finished(ip_task: TaskSpec, ip_expert: Expert,
                                                                 cache_dir: Path) -> None:
    from acpstudy.study.retry import RetryStaleTrial

    ran: list[int] = []

    class StopsOnce(Objective):
        """A worker stopped during seed 1 of its first trial (as a session's end stops one)."""

        def _run_seed(self, trial: optuna.Trial, config, index: int):  # type: ignore[no-untyped-def]
            ran.append(config.seed)
            if trial.number == 0 and index == 1:
                raise RuntimeError("the worker was stopped")
            return super()._run_seed(trial, config, index)

    base = _objective(ip_task, ip_expert, cache_dir)
    objective = StopsOnce(**{f: getattr(base, f) for f in base.__dataclass_fields__})
    objective.seeds = (0, 1, 2)
    study = optuna.create_study()
    study.optimize(objective, n_trials=1, catch=(RuntimeError,))
    failed = study.trials[0]
    assert failed.state == optuna.trial.TrialState.FAIL and [s["seed"] for s in failed.user_attrs["per_seed"]] == [0]
    RetryStaleTrial(max_retry=3)(study, failed, reason="stopped")
    ran.clear()
    study.optimize(objective, n_trials=1)
    retry = study.trials[1]
    assert retry.state == optuna.trial.TrialState.COMPLETE and ran == [1, 2]  # seed 0 is not run again
    assert retry.user_attrs["per_seed"][0] == failed.user_attrs["per_seed"][0]
    assert [s["seed"] for s in retry.user_attrs["per_seed"]] == [0, 1, 2] and len(retry.user_attrs["curves"]) == 3
    assert retry.value == pytest.approx(sum(s["value"] for s in retry.user_attrs["per_seed"]) / 3)
    assert retry.user_attrs["wall_seconds"] >= failed.user_attrs["wall_seconds"]
    # a retry whose configuration differs from the failed run's (another n_exp) runs every seed
    RetryStaleTrial(max_retry=3)(study, failed, reason="stopped")
    ran.clear()
    objective.space = _objective(ip_task, ip_expert, cache_dir, n_exp=200).space
    study.optimize(objective, n_trials=1)
    assert study.trials[2].state == optuna.trial.TrialState.COMPLETE and ran == [0, 1, 2]


def test_a_worker_logs_where_the_seed_in_flight_stands(ip_task: TaskSpec, ip_expert: Expert, cache_dir: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    from acpstudy.objectives import objective as objective_module

    monkeypatch.setattr(objective_module, "PROGRESS_EVERY", 0.0)  # a line at every evaluation
    objective = _objective(ip_task.with_overrides(target_return=1e9), ip_expert, cache_dir)
    with caplog.at_level(logging.INFO, logger="acpstudy.progress"):
        optuna.create_study().optimize(objective, n_trials=1)
    lines = [r.getMessage() for r in caplog.records if r.name == "acpstudy.progress"]
    assert any(line.startswith("trial 0 seed 1: 512 steps of 512, return ") and line.endswith("(G_tar 1e+09)")
               for line in lines), lines
