"""Stop signals: SIGTERM as a user's stop (every command), and the stops of a worker held back
where they would lose a trial."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["StopGate", "sigterm_as_interrupt", "stop_once", "stop_signals_ignored"]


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


class StopGate:
    """A worker's stop: the first SIGINT or SIGTERM raises KeyboardInterrupt, later ones are ignored
    (:func:`stop_once`), and between :meth:`hold` and :meth:`release` a stop waits, to be raised by
    :meth:`release`: where an interrupt would lose a trial, between Optuna popping it (RUNNING in
    the storage) and the objective learning its number, and inside Optuna's ``tell``.

    Held in Python, not with ``pthread_sigmask``: a mask holds a signal back from the main thread
    only, and the kernel hands a process's signal to any thread that does not block it (Optuna's
    heartbeat thread, torch's threads), whose C handler then has the main thread raise anyway."""

    def __init__(self) -> None:
        self.holding = False
        self.pending: str | None = None  #: the signal that came while holding
        self.stopped = False

    def handler(self, signum: int, _frame: Any) -> None:
        if self.stopped:
            return
        name = signal.Signals(signum).name
        if self.holding:
            self.pending = name
            return
        self._stop(name)

    def hold(self) -> None:
        self.holding = True

    def release(self) -> None:
        """Stop holding; raise the stop that came meanwhile."""
        self.holding = False
        if self.pending is not None and not self.stopped:
            name, self.pending = self.pending, None
            self._stop(name)

    def _stop(self, name: str) -> None:
        self.stopped = True
        raise KeyboardInterrupt(f"signal {name}")


@contextlib.contextmanager
def stop_once(gate: StopGate | None = None) -> Iterator[StopGate]:
    """SIGINT and SIGTERM stop a worker once, through ``gate`` (:class:`StopGate`): the first raises
    KeyboardInterrupt, later ones are ignored until the context ends. A second signal (``study
    run`` forwards SIGTERM, and a user's ``pkill`` reaches the worker too) landed in Optuna's
    ``tell`` after the first had interrupted the objective; Optuna then raised UnboundLocalError,
    the worker never re-enqueued its trial, and the trial stayed RUNNING until a heartbeat check
    counted it as a dead worker's."""
    gate = gate or StopGate()
    if threading.current_thread() is not threading.main_thread():  # only the main thread has handlers
        yield gate
        return
    previous = {s: signal.signal(s, gate.handler) for s in _STOP_SIGNALS}
    try:
        yield gate
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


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
