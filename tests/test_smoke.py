"""Every task of the paper: build it, start its expert, run one pipeline with a tiny budget."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from acpstudy.config import EvalConfig
from acpstudy.experts import ExpertConfig
from acpstudy.pipelines import PipelineConfig, run_pipeline
from acpstudy.tasks import PAPER_TASKS, get_task


@pytest.mark.slow
@pytest.mark.parametrize("env_id", PAPER_TASKS)
def test_each_paper_task_runs_acp_end_to_end(env_id: str, tmp_path: Path) -> None:
    # HumanoidStandup has no default target (no zoo score, no Gymnasium threshold).
    task = get_task(env_id, target_return=1e5 if env_id == "HumanoidStandup-v5" else None)
    ppo = dataclasses.replace(task.ppo, n_steps=64 // task.ppo.n_envs)
    config = PipelineConfig(
        task=task,
        method="acp",
        n_exp=64,
        n_rol=64,
        budget=64,
        ppo=ppo,
        eval=EvalConfig(every=64, episodes=2),
        # 150 expert steps: Fetch's TQC+HER starts learning after 100 (the zoo's 512x512x3 nets)
        expert=ExpertConfig(budget=150, eval_episodes=2),
    )
    r = run_pipeline(config, cache_dir=tmp_path)
    assert r.n_exp == 64 and r.n_rol >= 64
    assert r.n_fine == 64 or (r.reached and r.n_fine == 0)
    assert r.n_tot == r.n_exp + r.n_rol + r.n_fro + r.n_fine
    assert r.expert is not None and r.expert["algo"] == task.expert_algo
    assert r.t_ext is not None and r.t_ext >= task.time_limit
    assert r.bc is not None and r.critic is not None
