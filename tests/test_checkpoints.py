"""Mid-seed checkpoints of fine-tuning on real SB3 PPO (InvertedPendulum-v5): a stopped seed
resumes where it was, restored exactly; bad checkpoints are one line and are kept."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import optuna
import pytest
import torch as th

from acpstudy.checkpoints import STATE_FILE, CheckpointError, CheckpointFolder, Checkpointing, parse_checkpoint_dir
from acpstudy.experts import Expert
from acpstudy.finetune import FineTunePPO
from acpstudy.params import make_config
from acpstudy.pipelines import Method, PipelineConfig, run_pipeline, seed_checkpointing
from acpstudy.tasks import TaskSpec

BUDGET = 1024


class Stop(KeyboardInterrupt):
    """What a worker sees when its session ends (SIGTERM is raised as KeyboardInterrupt)."""


def _config(task: TaskSpec, seed: int = 0, **params: object) -> PipelineConfig:
    impossible = task.with_overrides(target_return=1e9)  # runs to the budget: every update is exercised
    return make_config(impossible, Method.NP, seed=seed, params={
        "budget": BUDGET, "eval.every": 256, "eval.episodes": 2, "eval.dense_until": 0, **params})


def _stop_at(steps: int):  # type: ignore[no-untyped-def]
    def reporter(at: int, _mean: float) -> None:
        if at >= steps:
            raise Stop(f"stopped at {at}")

    return reporter


def _stopped_run(config: PipelineConfig, root: Path, cache_dir: Path, at: int = 512) -> Checkpointing:
    with pytest.raises(Stop):
        run_pipeline(config, cache_dir=cache_dir, reporter=_stop_at(at), checkpoints=root, checkpoint_every=0)
    c = seed_checkpointing(config, root)
    assert c.exists()
    return c


def test_a_stopped_seed_resumes_where_its_checkpoint_was(ip_task: TaskSpec, tmp_path: Path, cache_dir: Path) -> None:
    config = _config(ip_task)
    c = _stopped_run(config, tmp_path, cache_dir)
    state, _ = c.load()
    saved = int(state["steps"])
    assert 0 < saved < 512 and [p["steps"] for p in state["curve"]] == [0, 256]  # the last update before the stop
    assert all(f.stat().st_mode & 0o044 for f in c.directory.iterdir())  # readable like any new file, not 0600
    result = run_pipeline(config, cache_dir=cache_dir, checkpoints=tmp_path, checkpoint_every=0)
    steps = [p.steps for p in result.curve]
    assert steps == sorted(set(steps)) and steps[:2] == [0, 256] and steps[-1] >= BUDGET  # continued, no repeats
    assert result.resumed_at == (saved,) and result.n_fine >= BUDGET
    assert not c.directory.exists()  # a finished seed leaves no checkpoint


def test_weights_adam_state_and_counters_are_restored_exactly(ip_task: TaskSpec, tmp_path: Path, cache_dir: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    # normalised observations and rewards: VecNormalize's running statistics move during fine-tuning
    config = _config(ip_task, **{"ppo.normalize_obs": True, "ppo.normalize_reward": True})
    c = _stopped_run(config, tmp_path, cache_dir)
    state, tensors = c.load()
    seen: dict[str, object] = {}

    def learn(self: FineTunePPO, total_timesteps: int, **kwargs: object) -> FineTunePPO:
        seen.update(policy=self.policy.state_dict(), optimizer=self.policy.optimizer.state_dict(),
                    total=total_timesteps, steps=self.num_timesteps, updates=self._n_updates,
                    reset=kwargs.get("reset_num_timesteps"),
                    rng=th.get_rng_state(), obs_rms=self.get_vec_normalize_env().obs_rms,  # type: ignore[union-attr]
                    ret_rms=self.get_vec_normalize_env().ret_rms)  # type: ignore[union-attr]
        raise Stop("inspected")

    monkeypatch.setattr(FineTunePPO, "learn", learn)
    with pytest.raises(Stop):
        run_pipeline(config, cache_dir=cache_dir, checkpoints=tmp_path, checkpoint_every=0)
    policy = seen["policy"]
    assert isinstance(policy, dict) and policy.keys() == tensors["policy"].keys()
    assert all(th.equal(policy[k], tensors["policy"][k]) for k in policy)
    adam, saved_adam = seen["optimizer"], tensors["optimizer"]
    assert isinstance(adam, dict) and adam["param_groups"] == saved_adam["param_groups"]
    assert all(th.equal(adam["state"][i]["exp_avg_sq"], saved_adam["state"][i]["exp_avg_sq"]) for i in adam["state"])
    assert th.equal(seen["rng"], tensors["torch_random"])  # type: ignore[arg-type]
    assert seen["steps"] == state["steps"] and seen["updates"] == state["n_updates"] > 0
    assert seen["total"] == BUDGET - state["steps"] and seen["reset"] is False  # the rest of the budget, not all of it
    obs, ret = seen["obs_rms"], seen["ret_rms"]
    assert obs.count == state["obs_rms"]["count"] > 400 and obs.mean.tolist() == state["obs_rms"]["mean"]  # type: ignore[attr-defined]
    assert obs.var.tolist() == state["obs_rms"]["var"] and ret.var.tolist() == state["ret_rms"]["var"]  # type: ignore[attr-defined]


def test_another_configuration_has_its_own_checkpoints(ip_task: TaskSpec, tmp_path: Path) -> None:
    a, b = _config(ip_task, seed=0), _config(ip_task, seed=1)
    c = _config(ip_task, seed=0, **{"ppo.learning_rate": 1e-4})
    folders = {seed_checkpointing(x, tmp_path).directory for x in (a, b, c)}
    same = seed_checkpointing(_config(ip_task), tmp_path).directory
    assert len(folders) == 3 and seed_checkpointing(a, tmp_path).directory == same


def test_a_folder_name_says_its_task_pipeline_and_seed(ip_task: TaskSpec, tmp_path: Path) -> None:
    """What benchmarks/study_cost.py reads to put a checkpoint's time in its study's row."""
    odd = dataclasses.replace(ip_task, env_id="my-seed3-task-v0")  # a user's id with the separators in it
    for task, method, seed in ((ip_task, Method.NP, 1002), (odd, Method.ACP, 7)):
        config = make_config(task, method, seed=seed, params={"budget": BUDGET})
        name = seed_checkpointing(config, tmp_path).directory.name
        assert parse_checkpoint_dir(name) == CheckpointFolder(task.env_id, method.value, seed)
    for name in ("InvertedPendulum-v5-np-seed0", "InvertedPendulum-v5-np-seed0-0123456789abcdef.tmp", "notes"):
        assert parse_checkpoint_dir(name) is None


def test_a_damaged_checkpoint_is_one_line_and_kept(ip_task: TaskSpec, tmp_path: Path, cache_dir: Path) -> None:
    config = _config(ip_task)
    c = _stopped_run(config, tmp_path, cache_dir)
    state_file = c.directory / STATE_FILE
    good = state_file.read_text()
    for damage, message in (("{not json", "is unreadable"), (None, "does not match the sha256")):
        if damage is None:  # the weights file damaged, the state file intact
            state_file.write_text(good)
            weights = c.directory / json.loads(good)["tensors"]
            weights.write_bytes(weights.read_bytes()[:-10])
        else:
            state_file.write_text(damage)
        before = {p.name: p.read_bytes() for p in c.directory.iterdir()}
        with pytest.raises(CheckpointError, match=message) as err:
            run_pipeline(config, cache_dir=cache_dir, checkpoints=tmp_path, checkpoint_every=0)
        assert "\n" not in str(err.value) and "remove it to run the seed from the start" in str(err.value)
        assert {p.name: p.read_bytes() for p in c.directory.iterdir()} == before  # kept as it was


def test_a_retried_trial_resumes_its_seed_in_flight(ip_task: TaskSpec, ip_expert: Expert, tmp_path: Path,
                                                    cache_dir: Path) -> None:
    """The two halves together: seed 0 finished and kept, seed 1 resumed from its checkpoint."""
    from acpstudy.objectives import Objective, search_space
    from acpstudy.study.retry import RetryStaleTrial

    task = ip_task.with_overrides(target_return=1e9)
    fixed = {"budget": BUDGET, "eval.every": 256, "eval.episodes": 2, "eval.dense_until": 0}
    space = search_space("np", task, fixed=fixed, ranges={"ppo.learning_rate": (1e-4, 3e-4)})
    space = type(space)(tuple(d for d in space.dimensions if d.name == "ppo.learning_rate"), space.fixed)

    class StopsInSeedOne(Objective):
        stop = True

        def _run_seed(self, trial, config, index):  # type: ignore[no-untyped-def]
            if index == 1 and self.stop:
                self.stop = False
                with pytest.raises(Stop):
                    run_pipeline(config, cache_dir=cache_dir, reporter=_stop_at(512), checkpoints=self.checkpoints,
                                 checkpoint_every=0)
                raise RuntimeError("the worker was stopped")
            return super()._run_seed(trial, config, index)

    objective = StopsInSeedOne(task=task, method="np", seeds=(0, 1), budget=BUDGET, space=space, cache_dir=cache_dir,
                               checkpoints=tmp_path / "ckpt", checkpoint_every=0)
    study = optuna.create_study()
    study.optimize(objective, n_trials=1, catch=(RuntimeError,))
    RetryStaleTrial(max_retry=3)(study, study.trials[0], reason="stopped")
    study.optimize(objective, n_trials=1)
    retry = study.trials[1]
    assert retry.state == optuna.trial.TrialState.COMPLETE
    seed0, seed1 = retry.user_attrs["per_seed"]
    assert seed0 == study.trials[0].user_attrs["per_seed"][0] and "resumed_at" not in seed0
    assert len(seed1["resumed_at"]) == 1 and 0 < seed1["resumed_at"][0] < 512
    assert not any((tmp_path / "ckpt").iterdir())  # both seeds finished: no checkpoint left


def test_a_resumed_actor_keeps_seeing_the_demonstration_statistics(
    ip_task: TaskSpec, ip_expert: Expert, tmp_path: Path, cache_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """actor_fixed_stats under running statistics: the resumed actor's renormalisation is the one
    the checkpointed update set, not the identity a freshly built policy has."""
    impossible = ip_task.with_overrides(target_return=1e9)
    config = make_config(impossible, Method.AP, params={
        "budget": BUDGET, "eval.every": 256, "eval.episodes": 2, "eval.dense_until": 0, "n_exp": 300,
        "freeze_obs_stats": False, "actor_fixed_stats": True})
    with pytest.raises(Stop):
        run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, reporter=_stop_at(512), checkpoints=tmp_path,
                     checkpoint_every=0)
    _, tensors = seed_checkpointing(config, tmp_path).load()
    saved = {k: v for k, v in tensors["policy"].items() if k.startswith("pi_features_extractor.")}
    assert not th.equal(saved["pi_features_extractor.shift"], th.zeros(4))
    seen: dict[str, th.Tensor] = {}

    def learn(self: FineTunePPO, total_timesteps: int, **kwargs: object) -> FineTunePPO:
        seen.update({k: v.clone() for k, v in self.policy.state_dict().items() if k in saved})
        raise Stop("inspected")

    monkeypatch.setattr(FineTunePPO, "learn", learn)
    with pytest.raises(Stop):
        run_pipeline(config, cache_dir=cache_dir, expert=ip_expert, checkpoints=tmp_path, checkpoint_every=0)
    assert seen.keys() == saved.keys() and all(th.equal(seen[k], saved[k]) for k in saved)
