"""benchmarks/screen_estimate.py on a real SQLite storage: a screened study of AP on InvertedPendulum."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import optuna
import pytest
from benchmark_scripts import load_script

from acpstudy.study import create_study, run_worker

screen_estimate = load_script("screen_estimate")


def test_the_estimate_counts_the_inner_full_evaluations_and_what_the_test_would_skip(
        tmp_path: Path, quick_spec, cache_dir: Path, capsys) -> None:
    url = f"sqlite:///{tmp_path / 'studies.db'}"
    spec = quick_spec(seeds=(0,), budget=512, **{"eval.every": 64, "eval.episodes": 6, "eval.screen": 3,
                                                 "eval.screen_at": 0.01})
    create_study("InvertedPendulum-v5-ap", spec, storage_url=url, cache_dir=cache_dir)
    run_worker("InvertedPendulum-v5-ap", url, n_trials=1, cache_dir=cache_dir)
    (trial,) = optuna.load_study(study_name="InvertedPendulum-v5-ap", storage=url).trials
    (curve,) = trial.user_attrs["curves"]
    target = trial.user_attrs["config"]["task"]["target_return"]
    last = len(curve["steps"]) - 1
    inner = [i for i in range(1, last + 1) if i not in set(curve["screened"])
             and not (i == last and curve["mean"][i] < target)]
    row = screen_estimate.estimate(url)["InvertedPendulum-v5"]
    assert (row["seeds"], row["k"], row["n"]) == (1, 3, 6)
    assert row["full"] + row["reach_points"] == len(inner)
    assert row["reach_points"] == sum(curve["mean"][i] >= target for i in inner)
    assert 0 <= row["skip_3"] <= row["skip_2"] <= row["full"]  # a larger z skips less

    # the draws: G_tar 10 standard errors above the mean is always out of reach, at the mean never
    rng = np.random.default_rng(1)
    assert screen_estimate.skip_probability(0.0, 1.0, 5, 3.0, 10.0, rng) == 1.0
    assert screen_estimate.skip_probability(0.0, 1.0, 5, 3.0, 0.0, rng) < 0.05

    out = tmp_path / "estimate.md"
    screen_estimate.main(["--storage", url, "--out", str(out)])
    assert "| InvertedPendulum-v5 | 1 | 3 of 6 | " in out.read_text()


def test_a_storage_without_a_screened_trial_is_one_line(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    out = tmp_path / "estimate.md"
    with pytest.raises(SystemExit, match="^screen_estimate: no studies at"):
        screen_estimate.main(["--storage", f"sqlite:///{tmp_path / 'missing.db'}", "--out", str(out)])
    url = f"sqlite:///{tmp_path / 'plain.db'}"
    create_study("InvertedPendulum-v5-ap", quick_spec(budget=128), storage_url=url, cache_dir=cache_dir)
    with pytest.raises(SystemExit, match="^screen_estimate: no COMPLETE trial with a screen"):
        screen_estimate.main(["--storage", url, "--out", str(out)])
    assert not out.exists() and not (tmp_path / "missing.db").exists()
