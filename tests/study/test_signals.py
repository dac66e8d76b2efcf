"""A worker's stop signals, on this process's own signal handlers."""

from __future__ import annotations

import os
import signal

import pytest

from acpstudy.study.signals import stop_once


def test_a_second_stop_signal_does_not_interrupt_the_first_ones_clean_up() -> None:
    """The first SIGTERM stops; one more (SIGTERM or ctrl-C) while the worker re-enqueues its
    trial is ignored, and the handlers come back afterwards."""
    before = signal.getsignal(signal.SIGTERM)
    cleaned = False
    with stop_once():
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # would raise KeyboardInterrupt inside Optuna's tell
        os.kill(os.getpid(), signal.SIGINT)
        cleaned = True
    assert cleaned
    assert signal.getsignal(signal.SIGTERM) is before
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
