"""Study definitions from settings (the config file's keys), without the CLI. Fast: no storage."""

from __future__ import annotations

from pathlib import Path

import pytest

from acpstudy.errors import ConfigError
from acpstudy.study.definition import SWEEPS, merge_settings, read_config, study_name, study_spec


def test_flags_win_over_the_file_and_mappings_merge_name_by_name(tmp_path: Path) -> None:
    path = tmp_path / "study.yaml"
    path.write_text("task: InvertedPendulum-v5\nmethod: ap\nseeds: 2\nfix: {n_exp: 300, bc.epochs: 20}\n"
                    "range: {ppo.learning_rate: [1.0e-4, 3.0e-4]}\n")
    settings = merge_settings(read_config(path), {"method": None, "seeds": 4, "fix": {"bc.epochs": 30}})
    spec = study_spec(settings)
    assert spec.method == "ap" and spec.seeds == (0, 1, 2, 3)
    assert spec.space.fixed == {"n_exp": 300, "bc.epochs": 30}
    lr = next(d for d in spec.space.dimensions if d.name == "ppo.learning_rate")
    assert (lr.low, lr.high) == (1e-4, 3e-4)
    assert study_name(settings) == "InvertedPendulum-v5-ap"


def test_a_sweep_preset_grids_one_parameter() -> None:
    spec = study_spec({"task": "InvertedPendulum-v5"}, over="n_exp")
    assert spec.method == SWEEPS["n_exp"].method and spec.sampler == "grid" and spec.budget == 1
    assert [d.name for d in spec.space.dimensions] == ["n_exp"] and spec.purpose == "sweep"
    assert study_name({"task": "InvertedPendulum-v5"}, over="n_exp") == "InvertedPendulum-v5-sweep-n_exp"


def test_bad_settings_are_config_errors(tmp_path: Path) -> None:
    (tmp_path / "bad.yaml").write_text("task: InvertedPendulum-v5\nworkers: 2\n")
    with pytest.raises(ConfigError, match="unknown keys workers"):
        read_config(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="name no task"):
        study_spec({})


def test_every_expert_setting_makes_the_study_s_expert() -> None:
    """``--set expert.algo=ppo`` (any ExpertConfig field, not only seed and budget) decides the
    expert the study builds or takes from the bank, as it does for ``acpstudy run``; before, the
    study trained the task's own algorithm while its trials recorded expert.algo=ppo."""
    from acpstudy.experts import ExpertConfig

    fix = {"expert.algo": "ppo", "expert.fraction": 0.6, "expert.window": 0.2, "expert.seed": 3, "n_exp": 300}
    spec = study_spec({"task": "Walker2d-v5", "method": "ap", "fix": fix})
    assert spec.expert_config == ExpertConfig(algo="ppo", fraction=0.6, window=0.2, seed=3)
    assert spec.space.fixed == fix  # and the trials record them
    with pytest.raises(ConfigError, match="expert"):
        study_spec({"task": "Walker2d-v5", "fix": {"expert.algo": "dqn"}})
