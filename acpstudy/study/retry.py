"""Trials of dead or stopped workers: failed by Optuna's heartbeat check, then re-enqueued."""

from __future__ import annotations

import logging
import warnings

import optuna
from optuna.trial import FrozenTrial, TrialState

from ..objectives import RESULT_ATTRS

__all__ = ["RetryStaleTrial", "fail_stale_trials"]

log = logging.getLogger(__name__)


def fail_stale_trials(study: optuna.Study) -> None:
    """Optuna's own stale-trial check (what ``optimize`` runs before each trial), done here too so
    that a waiting worker notices a dead one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


class RetryStaleTrial:
    """Re-enqueue a failed trial's parameters (Optuna's ``RetryHeartbeatStaleTrialCallback``),
    without what the failed run recorded, and say so in the log.

    Optuna's callback copies every user and system attribute into the retry, so a retried trial
    that then completed kept the original's ``failure`` and its artifact records. The retry keeps
    only what defines it: its parameters, ``origin`` and the retry history.
    """

    def __init__(self, *, max_retry: int | None, grace_period: int | None = None) -> None:
        self.max_retry, self.grace_period = max_retry, grace_period

    def __call__(self, study: optuna.Study, trial: FrozenTrial, *, reason: str | None = None) -> None:
        history = [*trial.system_attrs.get("retry_history", []), trial.number]
        original = trial.system_attrs.get("failed_trial", trial.number)
        worker = trial.user_attrs.get("worker", "?")
        why = reason or f"no heartbeat for {self.grace_period} s (its worker {worker} died?)"
        if self.max_retry is not None and len(history) > self.max_retry:
            log.warning("trial %d of %s failed: %s; not retried (retried %d times already)",
                        trial.number, study.study_name, why, self.max_retry)
            return
        user_attrs = {k: v for k, v in trial.user_attrs.items() if k not in RESULT_ATTRS}
        system_attrs = {"failed_trial": original, "retry_history": history}
        if "fixed_params" in trial.system_attrs:
            system_attrs["fixed_params"] = trial.system_attrs["fixed_params"]
        study.add_trial(optuna.create_trial(state=TrialState.WAITING, params=trial.params,
                                            distributions=trial.distributions, user_attrs=user_attrs,
                                            system_attrs=system_attrs))
        log.warning("trial %d of %s marked FAIL and re-enqueued (retry %d of %s): %s", trial.number, study.study_name,
                    len(history), self.max_retry if self.max_retry is not None else "unlimited", why)
