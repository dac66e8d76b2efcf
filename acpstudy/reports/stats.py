"""The statistics of the reports: interquartile mean and stratified-bootstrap intervals (rliable).

Agarwal et al. (2021), "Deep Reinforcement Learning at the Edge of the Statistical Precipice":
with a handful of seeds per task, report the IQM and percentile intervals of a *stratified*
bootstrap, which resamples the runs within each task, never the tasks themselves. rliable is
their implementation; these functions adapt it to the reports' shapes (seeds of one method on
one task, and ACP against another method on each of several tasks).

Every interval is 95%, from ``BOOTSTRAP_SAMPLES`` resamples of a fixed seed (the same storage
exports the same table), and ``(nan, nan)`` where a resample cannot vary (fewer than 2 seeds).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["BOOTSTRAP_SAMPLES", "iqm", "mean_interval", "reduction", "reduction_interval", "reductions_interval"]

BOOTSTRAP_SAMPLES = 2000
_NAN = (math.nan, math.nan)

#: One task of a reduction: ACP's n_tot per seed, and the other method's (None: it did not converge,
#: the reduction is 100% whatever ACP's seeds).
TaskRuns = tuple[Sequence[float], Sequence[float] | None]


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50% (``floor(n/4)`` dropped at each end)."""
    from rliable import metrics  # on first use: rliable brings pandas and arch (56 MB, 0.7 s)

    if len(values) == 0:
        return math.nan
    return float(metrics.aggregate_iqm(np.asarray(values, dtype=float)))


def reduction(acp: Sequence[float] | np.ndarray, other: Sequence[float] | np.ndarray | None) -> float:
    """``100 (1 - mean n_tot(ACP) / mean n_tot(X))`` in percent; 100 where X did not converge."""
    if other is None:
        return 100.0
    return 100.0 * (1.0 - float(np.mean(acp)) / float(np.mean(other)))


def _interval(arrays: list[np.ndarray], func: Callable[..., float], seed: int) -> tuple[float, float]:
    """Percentile interval of ``func`` over a stratified bootstrap that resamples each array's
    runs (its rows) independently."""
    if not arrays or any(len(a) < 2 for a in arrays):
        return _NAN
    boot = _seeded_bootstrap()(*arrays, seed=seed)
    ci = boot.conf_int(lambda *xs: np.array([func(*xs)]), reps=BOOTSTRAP_SAMPLES, size=0.95, method="percentile")
    return (float(ci[0, 0]), float(ci[1, 0]))


@functools.cache
def _seeded_bootstrap() -> type:
    """rliable's stratified independent bootstrap, drawing its resamples from its own generator:
    rliable 1.2 draws them from numpy's global state whatever ``random_state`` says, so equal
    seeds gave different intervals, and seeding numpy globally would reseed the caller."""
    from rliable import library as rly

    class SeededStratifiedBootstrap(rly.StratifiedIndependentBootstrap):  # type: ignore[misc]
        def _get_indices(self, num_runs: int, array_shape: tuple[int, ...],
                         strata_indices: list[np.ndarray]) -> tuple[np.ndarray, ...]:
            indices = self.generator.choice(num_runs, array_shape, replace=True)  # arch's, from ``seed``
            return (indices, *strata_indices)

    return SeededStratifiedBootstrap


def mean_interval(values: Sequence[float], *, seed: int = 0) -> tuple[float, float]:
    """95% interval of the mean over the seeds of one method on one task."""
    x = np.asarray(values, dtype=float).reshape(-1, 1)  # runs x 1 task
    return _interval([x], lambda a: float(a.mean()), seed)


def reduction_interval(acp: Sequence[float], other: Sequence[float], *, seed: int = 0) -> tuple[float, float]:
    """95% interval of ACP's reduction against X on one task, the seeds of each resampled apart."""
    a, o = (np.asarray(v, dtype=float).reshape(-1, 1) for v in (acp, other))
    return _interval([a, o], lambda x, y: reduction(x[:, 0], y[:, 0]), seed)


def reductions_interval(
    tasks: Sequence[TaskRuns], aggregate: Callable[[Sequence[float]], float], *, seed: int = 0
) -> tuple[float, float]:
    """95% interval of an aggregate (mean, IQM) over tasks of ACP's per-task reduction: every
    task's seeds are resampled within that task (stratified), the tasks are kept."""
    arrays: list[np.ndarray] = []
    layout: list[tuple[int, int | None]] = []  # per task: index of ACP's array, of the other's (None: 100%)
    for acp, other in tasks:
        arrays.append(np.asarray(acp, dtype=float).reshape(-1, 1))
        if other is None:
            layout.append((len(arrays) - 1, None))
        else:
            arrays.append(np.asarray(other, dtype=float).reshape(-1, 1))
            layout.append((len(arrays) - 2, len(arrays) - 1))

    def func(*xs: np.ndarray) -> float:
        return aggregate([reduction(xs[i][:, 0], None if j is None else xs[j][:, 0]) for i, j in layout])

    return _interval(arrays, func, seed)
