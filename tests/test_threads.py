"""A run depends on its seed, not on the caller's torch thread count."""

from __future__ import annotations

import pytest
import torch

from acpstudy.experts import ExpertConfig, train_expert
from acpstudy.seeding import torch_threads
from acpstudy.tasks import get_task


def _weights(threads: int) -> list[torch.Tensor]:
    torch.set_num_threads(threads)
    expert = train_expert(get_task("InvertedPendulum-v5"), ExpertConfig(seed=3, eval_episodes=10))
    assert torch.get_num_threads() == threads  # the caller's count is restored
    return [p.detach().clone() for p in expert.model.policy.parameters()]


@pytest.mark.slow  # two expert trainings (about 12 s here)
def test_an_expert_is_the_same_whatever_the_callers_thread_count() -> None:
    before = torch.get_num_threads()
    try:
        one, two = _weights(1), _weights(2)
    finally:
        torch.set_num_threads(before)
    assert all(torch.equal(a, b) for a, b in zip(one, two, strict=True))


def test_torch_threads_follows_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("ACPSTUDY_TORCH_THREADS", "2")
    torch.set_num_threads(1)
    with torch_threads():
        assert torch.get_num_threads() == 2
    assert torch.get_num_threads() == 1
