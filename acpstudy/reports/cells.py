"""How Table I prints a number: steps in thousands, percentages, intervals, task names."""

from __future__ import annotations

import math

from ..tasks import DISCRETE_TASKS, PAPER_TASKS

__all__: list[str] = []  # private helpers of the report modules (table, ablations, paper)


def _k(steps: float) -> str:
    """Steps in thousands, one decimal, as the paper prints them."""
    return f"{steps / 1000:.1f}"


def _name(task: str) -> str:
    """A registry task as the paper names it (no version); another task by its whole id, so that
    Ant-v4 beside the paper's Ant-v5 in one storage is a row of its own name."""
    return task.split("-v")[0] if task in PAPER_TASKS or task in DISCRETE_TASKS else task


def _pct(v: float | None) -> str:
    return "n/a" if v is None else ("100%" if v == 100.0 else f"{v:.1f}%")


def _ci_k(ci: tuple[float, float]) -> str:
    return "" if math.isnan(ci[0]) else f" [{_k(ci[0])}, {_k(ci[1])}]"


def _ci_pct(ci: tuple[float, float]) -> str:
    return "" if math.isnan(ci[0]) else f" [{ci[0]:.1f}, {ci[1]:.1f}]"
