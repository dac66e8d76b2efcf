"""Local worker processes: the ``acpstudy worker`` command line, and ``study run``'s N of them."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from optuna.trial import TrialState

from ..checkpoints import CHECKPOINT_EVERY
from ..signals import sigterm_as_interrupt, stop_signals_ignored
from ..storage import StorageOptions
from ..storage.queries import trial_counts
from .service import load_study
from .worker import MAX_FAILURES

__all__ = ["run_workers", "worker_command"]

#: The progress of ``study run``: shown by the CLI at its default verbosity, with or without a terminal.
progress_log = logging.getLogger("acpstudy.progress")


def worker_command(
    study_name: str,
    storage_url: str | None,
    *,
    n_trials: int | None,
    cache_dir: Path | None,
    artifacts: str | None,
    worker_index: int,
    options: StorageOptions,
    max_failures: int | None = MAX_FAILURES,
    checkpoints: str | None = None,
    checkpoint_every: int = CHECKPOINT_EVERY,
    linger: bool = True,
) -> list[str]:
    """The exact ``acpstudy worker`` command line a local (or container) worker runs."""
    cmd = [
        sys.executable,
        "-m",
        "acpstudy",
        "worker",
        "--study",
        study_name,
        "--worker-index",
        str(worker_index),
        "--heartbeat-interval",
        str(options.heartbeat_interval),
        "--grace-period",
        str(options.grace_period),
    ]
    if storage_url:
        cmd += ["--storage", storage_url]
    if n_trials is not None:
        cmd += ["--n-trials", str(n_trials)]
    if cache_dir is not None:
        cmd += ["--cache-dir", str(cache_dir)]
    if artifacts is not None:
        cmd += ["--artifacts", artifacts]
    if max_failures != MAX_FAILURES:
        cmd += ["--max-failures", str(max_failures or 0)]
    if checkpoints is not None:
        cmd += ["--checkpoints", checkpoints]
    if checkpoint_every != CHECKPOINT_EVERY:
        cmd += ["--checkpoint-every", str(checkpoint_every)]
    if not linger:
        cmd.append("--no-linger")
    return cmd


def run_workers(
    study_name: str,
    storage_url: str | None,
    *,
    n_workers: int,
    n_trials: int | None,
    cache_dir: Path | None = None,
    artifacts: str | None = None,
    options: StorageOptions | None = None,
    progress: bool = True,
    max_failures: int | None = MAX_FAILURES,
    checkpoints: str | None = None,
    checkpoint_every: int = CHECKPOINT_EVERY,
    linger: bool = True,
) -> list[int]:
    """Spawn ``n_workers`` local worker processes and wait; returns their exit codes.

    ``progress``: a progress bar on a terminal, else a line on the ``acpstudy.progress`` logger
    whenever the counts change. Ctrl-C or SIGTERM stops the workers (each re-enqueues its trial)
    and is then raised again as KeyboardInterrupt, so that the caller reports a stop, not an error.
    """
    options = options or StorageOptions()
    study, spec = load_study(study_name, storage_url, write=True)
    total = n_trials if n_trials is not None else spec.grid_size
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    procs = []
    bar = None
    last: tuple[int, ...] | None = None

    def show() -> None:
        nonlocal last
        c = trial_counts(study)
        done = c[TrialState.COMPLETE] + c[TrialState.PRUNED]
        if bar is not None:
            bar.n = min(total or 0, done)
            bar.set_postfix(running=c[TrialState.RUNNING], failed=c[TrialState.FAIL])
            bar.refresh()
        elif progress and (now := (done, c[TrialState.RUNNING], c[TrialState.FAIL], c[TrialState.WAITING])) != last:
            last = now
            progress_log.info("study %s: %d%s trials finished, %d running, %d failed, %d waiting", study_name, done,
                              f"/{total}" if total is not None else "", *now[1:])

    with sigterm_as_interrupt():  # a SIGTERM to `study run` stops its workers too, not orphans them
        try:
            for i in range(n_workers):
                cmd = worker_command(study_name, storage_url, n_trials=n_trials, cache_dir=cache_dir,
                                     artifacts=artifacts, worker_index=i, options=options, max_failures=max_failures,
                                     checkpoints=checkpoints, checkpoint_every=checkpoint_every, linger=linger)
                procs.append(subprocess.Popen(cmd, env=env))
            if progress and total is not None and sys.stderr.isatty():
                from tqdm.auto import tqdm

                bar = tqdm(total=total, desc=f"{study_name} trials", unit="trial", leave=True)
            while any(p.poll() is None for p in procs):
                show()
                time.sleep(1.0)
        except KeyboardInterrupt:
            with stop_signals_ignored():
                for p in procs:
                    if p.poll() is None:  # SIGTERM, not SIGINT: a worker started from a background job ignores SIGINT
                        p.send_signal(signal.SIGTERM)
                for p in procs:
                    p.wait(timeout=300)
            raise
        finally:
            if bar is not None:
                show()
                bar.close()
    show()
    return [p.wait() for p in procs]
