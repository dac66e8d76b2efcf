"""Signals of a worker: SIGTERM as a user's stop, and stops held back where they would lose a trial."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["hold_stop_signals", "release_stop_signals", "sigterm_as_interrupt", "stop_once", "stop_signals_ignored"]


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM behaves like Ctrl-C: the running trial is marked FAIL and the worker stops."""
    if threading.current_thread() is not threading.main_thread():  # only the main thread has handlers
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def stop_once() -> Iterator[None]:
    """SIGINT and SIGTERM stop a worker once: the first raises KeyboardInterrupt, later ones are
    ignored until the context ends. A second signal (``study run`` forwards SIGTERM, and a user's
    ``pkill`` reaches the worker too) landed in Optuna's ``tell`` after the first had interrupted
    the objective; Optuna then raised UnboundLocalError, the worker never re-enqueued its trial,
    and the trial stayed RUNNING until a heartbeat check counted it as a dead worker's."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        for s in _STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    previous = {s: signal.signal(s, handler) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def hold_stop_signals() -> set[int | signal.Signals] | None:
    """Hold SIGINT/SIGTERM back until :func:`release_stop_signals`: between Optuna popping a
    trial (RUNNING in the storage) and the objective learning its number, an interrupt would
    leave that trial RUNNING and unknown to the worker."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)


def release_stop_signals(previous: set[int | signal.Signals] | None) -> None:
    """Deliver what was held back (a KeyboardInterrupt is raised here)."""
    if previous is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def stop_signals_ignored() -> Iterator[None]:
    """While a stopping worker re-enqueues its trial, a second signal (ctrl-C reaches the whole
    process group, and ``study run`` then sends SIGTERM too) must not interrupt it half-way."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
