"""Re-enqueued trials on a real SQLite file: a stopped worker's trial always comes back."""

from __future__ import annotations

from pathlib import Path

import optuna
from optuna.trial import TrialState

from acpstudy.study.retry import RetryStaleTrial
from acpstudy.study.worker import _requeue_interrupted


def _retried_three_times(
    tmp_path: Path, *, stopped: list[int] | None = None
) -> tuple[optuna.Study, optuna.storages.RDBStorage, optuna.Trial]:
    """A study whose one trial is the third retry of trial 0 (max_retry's default is 3) and has
    finished seed 0, RUNNING as a worker left it; ``stopped``: the earlier trials whose workers
    were stopped on purpose (the others' died)."""
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'retry.db'}")
    study = optuna.create_study(study_name="s", storage=storage)
    trial = study.ask()
    trial.suggest_float("ppo.learning_rate", 1e-5, 1e-3, log=True)
    storage.set_trial_system_attr(trial._trial_id, "failed_trial", 0)
    storage.set_trial_system_attr(trial._trial_id, "retry_history", [0, 1, 2])
    if stopped:
        storage.set_trial_system_attr(trial._trial_id, "stopped_trials", stopped)
    trial.set_user_attr("config", {"seed": 0})
    trial.set_user_attr("per_seed", [{"seed": 0, "value": 301_000}])
    trial.set_user_attr("curves", [{"steps": [0], "returns": [1.0]}])
    return study, storage, trial


def test_a_stopped_trial_is_re_enqueued_however_often_it_was_stopped(tmp_path: Path) -> None:
    study, storage, trial = _retried_three_times(tmp_path, stopped=[0, 1, 2])
    _requeue_interrupted(study, storage, [trial.number], "SIGTERM")
    trials = optuna.load_study(study_name="s", storage=storage).get_trials(deepcopy=False)
    assert trials[0].state == TrialState.FAIL and "interrupted by SIGTERM" in trials[0].user_attrs["failure"]
    waiting = [t for t in trials if t.state == TrialState.WAITING]
    assert len(waiting) == 1 and waiting[0].params == trials[0].params
    assert waiting[0].system_attrs["retry_history"] == [0, 1, 2, trial.number]
    assert waiting[0].system_attrs["stopped_trials"] == [0, 1, 2, trial.number]
    assert [s["seed"] for s in waiting[0].user_attrs["resumed"]["per_seed"]] == [0]  # seed 0 is kept


def test_a_trial_whose_workers_keep_dying_stops_at_max_retry(tmp_path: Path) -> None:
    study, storage, trial = _retried_three_times(tmp_path)
    storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)  # as the heartbeat check fails it
    RetryStaleTrial(max_retry=3, grace_period=60)(study, study.trials[0])
    assert [t.state for t in study.get_trials(deepcopy=False)] == [TrialState.FAIL]


def test_stops_do_not_count_against_max_retry(tmp_path: Path) -> None:
    """Stopped in three sessions, then its worker dies: still retried (the limit is for deaths)."""
    study, storage, trial = _retried_three_times(tmp_path, stopped=[0, 1, 2])
    storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)  # as the heartbeat check fails it
    RetryStaleTrial(max_retry=3, grace_period=60)(study, study.trials[0])
    trials = study.get_trials(deepcopy=False)
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.WAITING]
    assert trials[1].system_attrs["retry_history"] == [0, 1, 2, trial.number]
    assert trials[1].system_attrs["stopped_trials"] == [0, 1, 2]  # the death is not a stop
