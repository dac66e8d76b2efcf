"""Trials of dead or stopped workers: failed by Optuna's heartbeat check, then re-enqueued."""

from __future__ import annotations

import logging
import warnings
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from ..objectives import RESULT_ATTRS, RESUMED_ATTR

__all__ = ["RetryStaleTrial", "carried_seeds", "fail_stale_trials"]

log = logging.getLogger(__name__)


def fail_stale_trials(study: optuna.Study) -> None:
    """Optuna's own stale-trial check (what ``optimize`` runs before each trial), done here too so
    that a waiting worker notices a dead one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


def carried_seeds(trial: FrozenTrial) -> dict[str, Any] | None:
    """What a failed trial's retry keeps of it: the seeds that finished (their results, curves,
    artifacts and compute time) with the pipeline configuration they ran, or None if no seed did.

    The objective reuses them only under the same configuration (:attr:`Objective.__call__`), so a
    retry never mixes seeds of two configurations; a seed in flight is run again.
    """
    per_seed, curves, config = (trial.user_attrs.get(k) for k in ("per_seed", "curves", "config"))
    if not per_seed or not isinstance(per_seed, list) or not isinstance(curves, list) or config is None:
        return None
    artifacts = trial.user_attrs.get("artifacts", {})
    seeds = {f"seed{s.get('seed')}/" for s in per_seed if isinstance(s, dict)}
    return {
        "from_trial": trial.number,
        "config": config,
        "per_seed": per_seed,
        "curves": curves[: len(per_seed)],
        "artifacts": {k: v for k, v in artifacts.items() if any(k.startswith(p) for p in seeds)},
        "wall_seconds": float(trial.user_attrs.get("wall_seconds", 0.0)),
    }


class RetryStaleTrial:
    """Re-enqueue a failed trial's parameters (Optuna's ``RetryHeartbeatStaleTrialCallback``),
    without what the failed run recorded, and say so in the log.

    Optuna's callback copies every user and system attribute into the retry, so a retried trial
    that then completed kept the original's ``failure`` and its artifact records. The retry keeps
    only what defines it: its parameters, ``origin`` and the retry history.
    """

    def __init__(self, *, max_retry: int | None, grace_period: int | None = None) -> None:
        self.max_retry, self.grace_period = max_retry, grace_period

    def __call__(self, study: optuna.Study, trial: FrozenTrial, *, reason: str | None = None,
                 stopped: bool = False) -> None:
        """Re-enqueue ``trial``. ``stopped``: its worker was stopped on purpose, which is recorded
        in ``stopped_trials`` and not counted against ``max_retry``, so a long run stopped and
        resumed session after session is still retried when a worker then dies."""
        history = [*trial.system_attrs.get("retry_history", []), trial.number]
        stops = [*trial.system_attrs.get("stopped_trials", []), *([trial.number] if stopped else [])]
        original = trial.system_attrs.get("failed_trial", trial.number)
        worker = trial.user_attrs.get("worker", "?")
        why = reason or f"no heartbeat for {self.grace_period} s (its worker {worker} died?)"
        deaths = len(history) - len(stops)
        if self.max_retry is not None and deaths > self.max_retry:
            log.warning("trial %d of %s failed: %s; not retried (its workers died %d times)",
                        trial.number, study.study_name, why, deaths)
            return
        user_attrs = {k: v for k, v in trial.user_attrs.items() if k not in RESULT_ATTRS}
        carried = carried_seeds(trial)
        if carried is not None:
            user_attrs[RESUMED_ATTR] = carried
        system_attrs: dict[str, Any] = {"failed_trial": original, "retry_history": history}
        if stops:
            system_attrs["stopped_trials"] = stops
        if "fixed_params" in trial.system_attrs:
            system_attrs["fixed_params"] = trial.system_attrs["fixed_params"]
        study.add_trial(optuna.create_trial(state=TrialState.WAITING, params=trial.params,
                                            distributions=trial.distributions, user_attrs=user_attrs,
                                            system_attrs=system_attrs))
        kept = "" if carried is None else f"; it keeps the {len(carried['per_seed'])} seed(s) that finished"
        count = "after a stop" if stopped else (
            f"retry {deaths} of {self.max_retry if self.max_retry is not None else 'unlimited'}")
        log.warning("trial %d of %s marked FAIL and re-enqueued (%s): %s%s", trial.number,
                    study.study_name, count, why, kept)
