"""PIRL's rule for unfreezing the actor: the value loss has converged.

The ACP paper: "Once the value loss converges, the actor weights are unfrozen. We define critic
convergence as a 10% change rate in the value loss". PIRL (Ramrakhya et al. 2023, PIRLNav) trains
the critic alone first with the actor frozen, then unfreezes the actor with its learning rate
warmed up from zero; its published code (``pirlnav/utils/lr_scheduler.py``) switches phases at
fixed update counts, not on a loss criterion. Read literally on PPO's per-update value losses, a
10% change between two updates happens by chance (InvertedPendulum: 0.20, 0.31, 1.2, 3.6 — noise,
not convergence). So the criterion is applied to a moving average of ``pirl_window`` value losses
and must hold for ``pirl_patience`` consecutive updates; ``pirl_window = pirl_patience = 1`` is the
literal rule. :mod:`acpstudy.finetune` applies it after every update of the frozen phase.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence

__all__ = ["value_loss_converged"]


def value_loss_converged(losses: Sequence[float], *, threshold: float, window: int = 1, patience: int = 1) -> bool:
    """PIRL's convergence test on the value losses of the updates so far.

    The moving average over ``window`` updates must change by less than ``threshold`` (relative)
    between consecutive updates, ``patience`` times in a row; ``window = patience = 1`` is the
    literal rule (one pair of consecutive losses within ``threshold``).
    """
    if len(losses) < window + patience:
        return False
    last = range(len(losses) - patience - 1, len(losses))
    averages = [statistics.fmean(losses[i - window + 1 : i + 1]) for i in last]
    return all(_relative_change(a, b) < threshold for a, b in zip(averages, averages[1:]))


def _relative_change(previous: float, current: float) -> float:
    if previous == 0.0:
        return 0.0 if current == 0.0 else math.inf
    return abs(current - previous) / abs(previous)
