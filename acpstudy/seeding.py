"""Explicit seeds for every stage of a pipeline.

One run seed fans out into one seed per stage through :class:`numpy.random.SeedSequence`, keyed
by the stage's name. Stages therefore never share a random stream, and in particular an expert
never shares one with an NP run of the same seed (DESIGN.md: "an expert and an NP run with the
same seed are the same run until the expert stops").
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["STAGES", "stage_seed", "stage_seeds"]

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
