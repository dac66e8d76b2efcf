"""The reports' statistics (rliable): IQM and stratified-bootstrap intervals. Fast: no studies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from acpstudy.reports import stats


def test_iqm_drops_a_quarter_at_each_end() -> None:
    assert stats.iqm([1, 2, 3, 100]) == 2.5  # floor(4/4) = 1 dropped at each end
    assert stats.iqm([5.0, 7.0]) == 6.0  # fewer than 4: nothing to drop
    assert math.isnan(stats.iqm([]))


def test_mean_interval_is_reproducible_and_contains_the_mean() -> None:
    values = [1000.0, 1400.0, 1200.0]
    lo, hi = stats.mean_interval(values)
    assert (lo, hi) == stats.mean_interval(values)  # a fixed seed: the same storage exports the same table
    assert min(values) <= lo <= np.mean(values) <= hi <= max(values)
    assert all(math.isnan(v) for v in stats.mean_interval([1000.0]))  # one seed: no interval


def test_reduction_interval_resamples_each_method_apart() -> None:
    acp, other = [1000.0, 1200.0, 1400.0], [5000.0, 4000.0, 6000.0]
    assert stats.reduction(acp, other) == pytest.approx(76.0)
    lo, hi = stats.reduction_interval(acp, other)
    assert lo < 76.0 < hi
    assert stats.reduction(acp, None) == 100.0  # X did not converge


def test_the_average_over_tasks_resamples_seeds_within_tasks_not_tasks() -> None:
    tasks = [([1000.0, 1200.0, 1400.0], [5000.0, 4000.0, 6000.0]), ([500.0, 600.0, 700.0], None)]
    lo, hi = stats.reductions_interval(tasks, lambda v: float(np.mean(v)))
    # the second task is 100% in every resample; a bootstrap over the two tasks would reach 76 and 100
    assert 50.0 < lo < (76.0 + 100.0) / 2 < hi < 100.0
    same = [([1000.0, 1000.0], [2000.0, 2000.0])] * 2
    assert stats.reductions_interval(same, stats.iqm) == pytest.approx((50.0, 50.0))


def test_every_interval_is_the_same_on_every_call() -> None:
    """A fixed seed must fix the resamples: arch ignored rliable's random_state on a second call."""
    tasks = [([1000.0, 1200.0, 1400.0], [5000.0, 4000.0, 6000.0]), ([500.0, 600.0, 700.0], [900.0, 800.0, 1000.0])]
    first = [stats.reduction_interval(*tasks[0]), stats.reductions_interval(tasks, stats.iqm)]
    assert [stats.reduction_interval(*tasks[0]), stats.reductions_interval(tasks, stats.iqm)] == first
