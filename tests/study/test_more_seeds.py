"""``benchmarks/more_seeds.py``: a one-trial study recreated with more seeds keeps the seeds it
finished (real SQLite studies of NP on InvertedPendulum, a few seconds)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from acpstudy.study import create_study, run_worker

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "more_seeds.py"


def _script():  # benchmarks/ is not a package
    spec = importlib.util.spec_from_file_location("more_seeds", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_finished_seed_is_kept_and_only_the_new_one_runs(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    (before,) = optuna.load_study(study_name="ip-np", storage=url).trials
    assert _script().more_seeds(url, "ip-np", 2).endswith("trial 0 waits with 1 finished seed(s) carried")
    study = optuna.load_study(study_name="ip-np", storage=url)
    assert study.user_attrs["acpstudy.spec"]["seeds"] == [0, 1]
    (waiting,) = study.trials
    assert waiting.state == TrialState.WAITING
    assert waiting.user_attrs["resumed"]["per_seed"] == before.user_attrs["per_seed"]
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    (after,) = optuna.load_study(study_name="ip-np", storage=url).trials
    assert after.state == TrialState.COMPLETE and [s["seed"] for s in after.user_attrs["per_seed"]] == [0, 1]
    # carried, not run again: a second run of seed 0 would differ in its wall_seconds
    assert after.user_attrs["per_seed"][0] == before.user_attrs["per_seed"][0]
    assert after.params == before.params


def test_failed_attempts_are_kept_with_their_times(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    """A trial retried after its worker stopped leaves a FAIL trial beside the COMPLETE one; it
    comes back unchanged after the waiting trial (study_cost.py counts the compute it lost)."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    study = optuna.load_study(study_name="ip-np", storage=url)
    (done,) = study.trials
    study.add_trial(optuna.trial.create_trial(
        state=TrialState.FAIL, params=done.params, distributions=done.distributions,
        user_attrs={"worker": "vm:1:0", "wall_seconds": 12.5}, system_attrs={"retry_history": [0]}))
    (failed,) = study.get_trials(states=(TrialState.FAIL,))
    message = _script().more_seeds(url, "ip-np", 2)
    assert message.endswith("1 finished seed(s) carried; 1 failed attempt(s) kept")
    new = optuna.load_study(study_name="ip-np", storage=url).trials
    assert [t.state for t in new] == [TrialState.WAITING, TrialState.FAIL]
    kept = new[1]
    assert kept.user_attrs == failed.user_attrs and kept.system_attrs == failed.system_attrs
    assert (kept.datetime_start, kept.datetime_complete) == (failed.datetime_start, failed.datetime_complete)
    assert kept.params == failed.params


def test_a_study_not_of_that_shape_is_refused_and_left_as_it_was(tmp_path: Path, quick_spec,
                                                                  cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    for name, trials in (("two", 2), ("one", 1)):
        create_study(name, quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
        run_worker(name, url, n_trials=trials, cache_dir=cache_dir)
    with pytest.raises(SystemExit, match=r"has 2 trial\(s\) \(COMPLETE, COMPLETE\), not one COMPLETE trial and"):
        _script().more_seeds(url, "two", 3)
    with pytest.raises(SystemExit, match="seeds \\[0\\] do not extend the study's \\[0\\]"):
        _script().more_seeds(url, "one", 1)
    for name, trials in (("two", 2), ("one", 1)):
        study = optuna.load_study(study_name=name, storage=url)
        assert len(study.trials) == trials and study.user_attrs["acpstudy.spec"]["seeds"] == [0]
        assert all(t.state == TrialState.COMPLETE for t in study.trials)
