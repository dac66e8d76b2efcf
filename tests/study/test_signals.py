"""A worker's stop signals, on this process's own signal handlers. ``signal.raise_signal`` sends
each to the calling (main) thread, so that its handler has run when the call returns (``os.kill``
to the process lets the kernel pick any thread that does not block it)."""

from __future__ import annotations

import signal

import pytest

from acpstudy.signals import stop_once


def test_a_second_stop_signal_does_not_interrupt_the_first_ones_clean_up() -> None:
    """The first SIGTERM stops; one more (SIGTERM or ctrl-C) while the worker re-enqueues its
    trial is ignored, and the handlers come back afterwards."""
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    cleaned = False
    with stop_once():
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGTERM)  # would raise KeyboardInterrupt inside Optuna's tell
        signal.raise_signal(signal.SIGINT)
        cleaned = True
    assert cleaned
    # as they were: default_int_handler for SIGINT, or SIG_IGN in a process a non-interactive
    # shell started in the background (`make test &`), which inherits SIGINT ignored
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_a_stop_inside_optunas_tell_lands_after_it(tmp_path, quick_spec, cache_dir, monkeypatch) -> None:
    """A SIGTERM after the objective returned, while Optuna tells the storage the trial's value:
    raised there, Optuna's clean-up fails with UnboundLocalError and leaves the trial RUNNING. The
    worker holds it back until the trial is told: the trial is COMPLETE, and the worker stops."""
    import optuna
    from optuna.study import _optimize
    from optuna.trial import TrialState

    from acpstudy.study import create_study, run_worker

    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    tell = _optimize._tell_with_warning

    def tell_with_a_stop(**kwargs):  # type: ignore[no-untyped-def]
        signal.raise_signal(signal.SIGTERM)
        return tell(**kwargs)

    monkeypatch.setattr(_optimize, "_tell_with_warning", tell_with_a_stop)
    report = run_worker("ip-np", url, n_trials=3, cache_dir=cache_dir)
    assert report.interrupted and report.trials == 1  # the trial it ran to an end, then the stop
    (trial,) = optuna.load_study(study_name="ip-np", storage=url).trials
    assert trial.state == TrialState.COMPLETE


def test_a_stop_while_optuna_pops_a_trial_reenqueues_it(tmp_path, quick_spec, cache_dir, monkeypatch) -> None:
    """A SIGTERM just after Optuna popped the waiting trial (RUNNING in the storage), before the
    objective knows its number: held until then, the trial is failed and waits again."""
    import optuna
    from optuna.trial import TrialState

    from acpstudy.study import create_study, run_worker
    from acpstudy.study.worker import INTERRUPTED

    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    pop = optuna.Study._pop_waiting_trial_id

    def pop_with_a_stop(self):  # type: ignore[no-untyped-def]
        trial_id = pop(self)
        signal.raise_signal(signal.SIGTERM)
        return trial_id

    monkeypatch.setattr(optuna.Study, "_pop_waiting_trial_id", pop_with_a_stop)
    report = run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    assert report.interrupted and report.trials == 0
    stopped, retry = optuna.load_study(study_name="ip-np", storage=url).trials
    assert (stopped.state, stopped.user_attrs["failure"]) == (TrialState.FAIL, INTERRUPTED)
    assert retry.state == TrialState.WAITING and retry.params == stopped.params
