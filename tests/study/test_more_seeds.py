"""``benchmarks/more_seeds.py``: a one-trial study recreated with more seeds keeps the seeds it
finished (real SQLite studies of NP on InvertedPendulum, a few seconds)."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest
from benchmark_scripts import load_script as _script
from optuna.trial import TrialState

from acpstudy.study import create_study, run_worker


def test_the_finished_seed_is_kept_and_only_the_new_one_runs(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    (before,) = optuna.load_study(study_name="ip-np", storage=url).trials
    assert _script("more_seeds").more_seeds(url, "ip-np", 2).endswith("trial 0 waits with 1 finished seed(s) carried")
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
    message = _script("more_seeds").more_seeds(url, "ip-np", 2)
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
        _script("more_seeds").more_seeds(url, "two", 3)
    with pytest.raises(SystemExit, match="seeds \\[0\\] do not extend the study's \\[0\\]"):
        _script("more_seeds").more_seeds(url, "one", 1)
    for name, trials in (("two", 2), ("one", 1)):
        study = optuna.load_study(study_name=name, storage=url)
        assert len(study.trials) == trials and study.user_attrs["acpstudy.spec"]["seeds"] == [0]
        assert all(t.state == TrialState.COMPLETE for t in study.trials)


def _waiting_with_seed0(url: str, name: str, spec, cache_dir: Path) -> None:
    """Study ``name`` as a stop leaves it while seed 1 runs: a FAIL attempt that finished seed 0,
    and its waiting retry carrying it (seed 0's record from a real run of the same configuration)."""
    from acpstudy.study.retry import RetryStaleTrial

    create_study(f"{name}-run", spec, storage_url=url, cache_dir=cache_dir)
    run_worker(f"{name}-run", url, n_trials=1, cache_dir=cache_dir)
    (ran,) = optuna.load_study(study_name=f"{name}-run", storage=url).trials
    study, _ = create_study(name, spec, storage_url=url, cache_dir=cache_dir)
    (default,) = study.trials
    study._storage.set_trial_state_values(default._trial_id, TrialState.RUNNING)
    for key in ("config", "provenance", "artifacts"):
        study._storage.set_trial_user_attr(default._trial_id, key, ran.user_attrs.get(key, {}))
    study._storage.set_trial_user_attr(default._trial_id, "per_seed", ran.user_attrs["per_seed"][:1])
    study._storage.set_trial_user_attr(default._trial_id, "curves", ran.user_attrs["curves"][:1])
    study._storage.set_trial_state_values(default._trial_id, TrialState.FAIL)
    RetryStaleTrial(max_retry=None)(study, study.trials[0], reason="a stop (test)", stopped=True)


def test_np_that_missed_may_keep_one_seed(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = quick_spec(method="np", budget=256, seeds=(0, 1), target=1e9)  # never reached
    _waiting_with_seed0(url, "ip-np", spec, cache_dir)
    carried = optuna.load_study(study_name="ip-np", storage=url).trials[1].user_attrs["resumed"]
    assert [s["seed"] for s in carried["per_seed"]] == [0]
    assert _script("more_seeds").more_seeds(url, "ip-np", 1).endswith("trial 0 waits with 1 finished seed(s) carried; "
                                                          "1 failed attempt(s) kept")
    study = optuna.load_study(study_name="ip-np", storage=url)
    assert study.user_attrs["acpstudy.spec"]["seeds"] == [0]
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    done = optuna.load_study(study_name="ip-np", storage=url).get_trials(states=(TrialState.COMPLETE,))
    assert len(done) == 1 and done[0].user_attrs["per_seed"] == carried["per_seed"]  # carried, not run again
    assert done[0].user_attrs["n_reached"] == 0


def test_fewer_seeds_are_refused_where_a_seed_reached(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    _waiting_with_seed0(url, "ip-np", quick_spec(method="np", budget=256, seeds=(0, 1), target=1.0), cache_dir)
    with pytest.raises(SystemExit, match=r"seed\(s\) \[0\] of 'ip-np' reached G_tar: NP's one-seed rule"):
        _script("more_seeds").more_seeds(url, "ip-np", 1)
    study = optuna.load_study(study_name="ip-np", storage=url)
    assert study.user_attrs["acpstudy.spec"]["seeds"] == [0, 1]
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.WAITING]
