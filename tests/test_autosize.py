"""n_exp = auto and n_rol = auto: round-by-round collection is the fixed-size data, and the rule
stops where the fits stop improving, records every round and counts every step."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th

from acpstudy.auto_config import AutoConfig
from acpstudy.autosize import _grow
from acpstudy.config import BCConfig, EvalConfig
from acpstudy.data import Trajectories
from acpstudy.demonstrations import collect_demonstrations
from acpstudy.envs import make_vec_env
from acpstudy.errors import ConfigError
from acpstudy.experts import Expert
from acpstudy.formatting import format_result
from acpstudy.normalization import Normalizer, wrap_vec_normalize
from acpstudy.params import make_config, parse_assignment
from acpstudy.pipelines import PipelineConfig, run_pipeline
from acpstudy.policies import build_policy, policy_spec
from acpstudy.pretraining import rollout_policy
from acpstudy.seeding import stage_seeds
from acpstudy.streams import DemonstrationStream, RolloutStream
from acpstudy.tasks import TaskSpec

FAST = dict(budget=64, bc=BCConfig(epochs=20), eval=EvalConfig(every=64, episodes=3))


def _same(a: Trajectories, b: Trajectories) -> bool:
    fields = ("observations", "actions", "rewards", "terminated", "truncated", "timesteps")
    same = all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields)
    fa, fb = a.final_observations, b.final_observations
    return same and ((fa is None and fb is None) or (fa is not None and fb is not None and np.array_equal(fa, fb)))


def test_a_demonstration_stream_in_rounds_is_the_fixed_collection(ip_task: TaskSpec, ip_expert: Expert) -> None:
    with DemonstrationStream(ip_expert, ip_task, seed=4) as stream:
        for n in (100, 250, 250, 1300):  # a repeated size takes no step
            stream.extend(n)
            assert len(stream) == n
            assert _same(stream.snapshot(), collect_demonstrations(ip_expert, ip_task, n, seed=4))


def test_a_rollout_stream_keeps_its_own_action_samples(ip_task: TaskSpec) -> None:
    venv = wrap_vec_normalize(make_vec_env(ip_task.env_id, n_envs=1, seed=0), ip_task.ppo)
    cls, kwargs = policy_spec(ip_task.ppo, pretrained=True, residual=True, log_std=-0.5)
    policy = build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=0)
    norm = Normalizer(obs_rms=None)
    whole = rollout_policy(policy, ip_task, norm, 900, max_episode_steps=1200, seed=7)
    with RolloutStream(policy, ip_task, norm, max_episode_steps=1200, seed=7) as stream:
        for n in (200, 500, 900):
            stream.extend(n)
            th.rand(1000)  # a critic fit in between draws from torch's global generator
        assert _same(stream.snapshot(), whole)
    # the stochastic actions really are samples: another seed gives other steps
    assert not np.array_equal(rollout_policy(policy, ip_task, norm, 900, max_episode_steps=1200, seed=8).actions,
                              whole.actions)


def test_round_sizes_and_validation() -> None:
    assert AutoConfig(rol_start=250, rol_max=5000).sizes("rol") == [250, 500, 1000, 2000, 4000, 5000]
    assert AutoConfig(exp_start=100, exp_max=100).sizes("exp") == [100]
    assert AutoConfig(exp_max=5000).sizes("exp", time_limit=1000) == [1000, 2000, 4000, 5000]  # start: T
    assert AutoConfig(growth=1.5, exp_start=2, exp_max=5).sizes("exp") == [2, 3, 4, 5]
    for bad, match in (({"growth": 1.0}, "auto.growth"), ({"rol_start": 500, "rol_max": 100}, "auto.rol_max"),
                       ({"tolerance": -0.1}, "auto.tolerance"), ({"patience": 0}, "auto.patience")):
        with pytest.raises(ConfigError, match=match):
            AutoConfig(**bad)  # type: ignore[arg-type]


def _fake(n: int) -> Trajectories:
    ends = np.zeros(n, bool)
    ends[-1] = True
    return Trajectories(observations=np.zeros((n, 1), np.float32), actions=np.zeros((n, 1), np.float32),
                        rewards=np.zeros(n), terminated=ends, truncated=np.zeros(n, bool),
                        timesteps=np.arange(n), env_id="", source="test")


@pytest.mark.parametrize(
    ("losses", "patience", "stopped", "chosen"),
    [
        # loss of the fit on n steps; rounds judged from the third size (two fits needed)
        ({100: 8.0, 200: 4.0, 400: 3.9}, 1, "converged", 800),
        ({100: 8.0, 200: 4.0, 400: 3.9, 800: 3.8}, 2, "converged", 1600),
        ({100: 8.0, 200: 4.0, 400: 3.9, 800: 1.0}, 2, "max", 1600),  # improves again: stale count resets
        ({100: 8.0, 200: 4.0, 400: 2.0, 800: 1.0}, 1, "max", 1600),
    ],
)
def test_the_rule_stops_where_more_data_stops_helping(losses, patience, stopped, chosen) -> None:
    cfg = AutoConfig(exp_start=100, exp_max=1600, tolerance=0.1, patience=patience)
    data, rounds, why, fits = _grow(cfg.sizes("exp"), _fake, lambda d: len(d),
                                    lambda m, d, start: (losses[m], len(d) - start), cfg)
    assert (why, len(data)) == (stopped, chosen)
    assert rounds[0].scored == 0 and rounds[0].improvement is None  # round 2: one fit only
    judged = [r for r in rounds if r.improvement is not None]
    assert all(r.scored == r.steps // 2 for r in judged)  # the round's new steps, unseen by both fits
    assert fits == len(rounds)


def test_rounds_without_targets_are_not_judged_and_given_data_can_run_out() -> None:
    cfg = AutoConfig(rol_start=100, rol_max=1600, tolerance=0.5)
    # no target before 400 steps: the fits there are None and nothing is compared with them
    data, rounds, why, fits = _grow(cfg.sizes("rol"), _fake, lambda d: len(d) if len(d) >= 400 else None,
                                    lambda m, d, start: (1.0, 1), cfg)
    assert why == "converged" and len(data) == 1600 and fits == 2
    assert [r.improvement is None for r in rounds] == [True, True, True, False]
    data, rounds, why, _ = _grow(cfg.sizes("rol"), lambda n: _fake(min(n, 300)), lambda d: len(d),
                                 lambda m, d, start: (1.0 / m, 1), cfg)
    assert why == "exhausted" and len(data) == 300


def test_auto_parameters_parse_and_bad_values_are_one_line_errors() -> None:
    assert parse_assignment("n_rol=auto") == ("n_rol", "auto")
    assert parse_assignment("n_exp=AUTO") == ("n_exp", "auto")
    assert parse_assignment("auto.tolerance=0.2") == ("auto.tolerance", 0.2)
    with pytest.raises(ConfigError, match="n_rol must be an integer"):
        parse_assignment("n_rol=some")
    with pytest.raises(ConfigError, match="auto.growth"):
        make_config(_ip(), "acp", params={"auto.growth": 0.5})


def _ip() -> TaskSpec:
    from acpstudy.tasks import get_task

    return get_task("InvertedPendulum-v5")


def test_an_auto_run_is_the_fixed_run_of_the_sizes_it_chose(ip_task: TaskSpec, ip_expert: Expert,
                                                          cache_dir: Path) -> None:
    auto_cfg = AutoConfig(exp_start=100, exp_max=400, rol_start=250, rol_max=1000, skip_if_reached=False)
    config = PipelineConfig(task=ip_task, method="acp", seed=3, n_exp="auto", n_rol="auto", auto=auto_cfg, **FAST)
    r = run_pipeline(config, cache_dir=cache_dir, expert=ip_expert)
    assert r.auto is not None and set(r.auto) == {"n_exp", "n_rol"}
    assert r.n_exp == r.auto["n_exp"]["chosen"] and r.n_rol == r.auto["n_rol"]["chosen"] > 0
    assert r.n_exp in auto_cfg.sizes("exp") and r.n_rol in auto_cfg.sizes("rol")
    assert r.auto["n_exp"]["start"] == 100 and r.auto["n_rol"]["start"] == 250
    assert r.n_tot == r.n_exp + r.n_rol + r.n_fro + r.n_fine
    for report in r.auto.values():
        assert report["stopped"] in ("converged", "max") and report["rounds"][-1]["steps"] == report["chosen"]
    assert r.config["n_exp"] == r.config["n_rol"] == "auto" and r.config["auto"]["rol_max"] == 1000

    text = format_result(r)
    for kind in ("n_exp", "n_rol"):
        assert f"{kind} = auto: {getattr(r, kind):,} steps ({r.auto[kind]['stopped']} after" in text

    fixed = run_pipeline(PipelineConfig(task=ip_task, method="acp", seed=3, n_exp=r.n_exp, n_rol=r.n_rol, **FAST),
                         cache_dir=cache_dir, expert=ip_expert)
    assert fixed.auto is None and fixed.config["auto"] is None
    assert fixed.bc is not None and r.bc is not None and fixed.bc.final_loss == r.bc.final_loss
    assert fixed.critic is not None and r.critic is not None
    assert fixed.critic.validation_loss == r.critic.validation_loss
    assert [p.mean for p in fixed.curve] == [p.mean for p in r.curve] and fixed.n_tot == r.n_tot


def test_no_rollout_when_the_bc_policy_already_reaches_the_target(ip_task: TaskSpec, ip_expert: Expert,
                                                                 cache_dir: Path) -> None:
    # A target the BC policy reaches at once (any return >= 0): auto makes no rollout at all.
    from acpstudy.tasks import get_task

    easy = get_task(ip_task.env_id, target_return=1.0)
    r = run_pipeline(PipelineConfig(task=easy, method="acp", seed=0, n_exp=300, n_rol="auto", **FAST),
                     cache_dir=cache_dir, expert=ip_expert)
    assert r.reached and r.n_rol == 0 and r.n_fine == 0 and r.critic is None
    assert r.auto is not None and r.auto["n_rol"]["stopped"] == "reached"
    assert "n_rol = auto: no rollout (the BC policy reached G_tar" in format_result(r)
    assert r.eval_steps == 2 * r.curve[0].eval_steps  # the check is the step-0 evaluation, made once more
    assert stage_seeds(0)["evaluation"] == r.seeds["evaluation"]


def test_the_cli_takes_auto_and_rejects_other_words(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "acpstudy", "run", "--task", "InvertedPendulum-v5", "--method", "acp",
           "--n-rol", "lots"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].endswith("expected a positive integer or auto, got 'lots'")
    out = subprocess.run([sys.executable, "-m", "acpstudy", "params"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "auto.tolerance" in out.stdout and "or auto" in out.stdout
    json.dumps(AutoConfig().__dict__)  # the config is plain data (recorded in every result)
