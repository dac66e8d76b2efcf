"""How Table I prints a number: steps in thousands, percentages, intervals, task names."""

from __future__ import annotations

import math

__all__: list[str] = []  # private helpers of the report modules (table, ablations, paper)


def _k(steps: float) -> str:
    """Steps in thousands, one decimal, as the paper prints them."""
    return f"{steps / 1000:.1f}"


def _name(task: str) -> str:
    return task.split("-v")[0]


def _pct(v: float | None) -> str:
    return "n/a" if v is None else ("100%" if v == 100.0 else f"{v:.1f}%")


def _ci_k(ci: tuple[float, float]) -> str:
    return "" if math.isnan(ci[0]) else f" [{_k(ci[0])}, {_k(ci[1])}]"


def _ci_pct(ci: tuple[float, float]) -> str:
    return "" if math.isnan(ci[0]) else f" [{ci[0]:.1f}, {ci[1]:.1f}]"
