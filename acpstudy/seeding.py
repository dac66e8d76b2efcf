"""Explicit seeds for every stage of a pipeline.

One run seed fans out into one seed per stage through :class:`numpy.random.SeedSequence`, keyed
by the stage's name. Stages therefore never share a random stream, and in particular an expert
never shares one with an NP run of the same seed (DESIGN.md: "an expert and an NP run with the
same seed are the same run until the expert stops").
"""

from __future__ import annotations

import contextlib
import os
import zlib
from collections.abc import Iterator
from typing import Any

import numpy as np

__all__ = ["STAGES", "stage_seed", "stage_seeds", "torch_seeded", "torch_threads", "training_threads"]

STAGES = ("demonstrations", "bc", "rollouts", "critic", "finetune", "evaluation")


def stage_seed(seed: int, stage: str) -> int:
    """A 31-bit seed for ``stage`` derived from ``seed``; distinct stages give unrelated seeds."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    tag = zlib.crc32(stage.encode())
    return int(np.random.SeedSequence([seed, tag]).generate_state(1)[0] & 0x7FFFFFFF)


def stage_seeds(seed: int) -> dict[str, int]:
    """The seed of every stage for run seed ``seed``."""
    return {stage: stage_seed(seed, stage) for stage in STAGES}


@contextlib.contextmanager
def torch_seeded(seed: int) -> Iterator[None]:
    """Torch's global generator seeded with ``seed`` inside the body and restored after: SB3 draws
    initial weights and ``predict`` samples from it, and a library call must not reseed its caller."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def training_threads() -> int:
    """Torch threads of every training run: ``$ACPSTUDY_TORCH_THREADS``, else 1."""
    return int(os.environ.get("ACPSTUDY_TORCH_THREADS", "1"))


class torch_threads(contextlib.ContextDecorator):
    """Run the body (or the decorated function) with torch on :func:`training_threads` threads,
    restoring the caller's count after.

    The thread count changes the order of floating-point sums and with it every result: an expert
    trained on 2 threads is not the one trained on 1 from the same seed. Fixing it makes a run
    depend on its seed alone, whether the CLI, a worker or a library caller starts it.
    """

    def __enter__(self) -> torch_threads:
        import torch

        self._before = torch.get_num_threads()
        torch.set_num_threads(training_threads())
        return self

    def __exit__(self, *exc: Any) -> None:
        import torch

        torch.set_num_threads(self._before)
