"""How ``n_exp = auto`` and ``n_rol = auto`` size the data: the configuration of
:mod:`acpstudy.autosize`, apart from it so that reading a configuration imports no trainer."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .config import check_fraction, check_positive_int
from .errors import ConfigError

__all__ = ["AutoConfig"]


@dataclass(frozen=True)
class AutoConfig:
    """How ``n_exp = auto`` and ``n_rol = auto`` size the data (:mod:`acpstudy.autosize`).

    Data comes in rounds whose sizes grow by ``growth`` from ``exp_start`` / ``rol_start`` up to
    ``exp_max`` / ``rol_max`` steps (``exp_start = None``: the task's time limit T, so the first
    rounds hold whole expert episodes and each round's new steps include new initial states).
    After each round the fit on the data before it and the fit one round earlier are scored on
    the round's new steps. Collection stops once the newer fit is not better by more than
    ``tolerance`` (relative) for ``patience`` rounds in a row.
    """

    #: 0.3 measured better than 0.1 or as good on four tasks (benchmarks/results/auto_sizes/)
    tolerance: float = 0.3
    patience: int = 1
    growth: float = 2.0
    exp_start: int | None = None
    exp_max: int = 50_000
    rol_start: int = 250
    rol_max: int = 50_000
    #: n_rol = auto: no rollout at all when the BC policy already reaches G_tar (its step-0
    #: evaluation, made before the rollouts instead of after; evaluation steps are not counted)
    skip_if_reached: bool = True

    def __post_init__(self) -> None:
        check_fraction("auto.tolerance", self.tolerance, high=1.0, closed_low=True)
        check_positive_int("auto.patience", self.patience)
        if not (isinstance(self.growth, (int, float)) and math.isfinite(self.growth) and 1.0 < self.growth <= 10.0):
            raise ConfigError(f"auto.growth must lie in (1, 10], got {self.growth!r}")
        for kind in ("exp", "rol"):
            start, cap = getattr(self, f"{kind}_start"), getattr(self, f"{kind}_max")
            check_positive_int(f"auto.{kind}_max", cap)
            if start is None:
                continue
            check_positive_int(f"auto.{kind}_start", start)
            if cap < start:
                raise ConfigError(f"auto.{kind}_max must be at least auto.{kind}_start ({start}), got {cap}")
        if not isinstance(self.skip_if_reached, bool):
            raise ConfigError(f"auto.skip_if_reached must be true or false, got {self.skip_if_reached!r}")

    def sizes(self, kind: str, *, time_limit: int | None = None) -> list[int]:
        """The round sizes of ``kind`` (``"exp"`` or ``"rol"``): start, start * growth, ... max
        (a start of None: ``time_limit``, the task's T)."""
        size, cap = getattr(self, f"{kind}_start"), getattr(self, f"{kind}_max")
        if size is None:
            if time_limit is None:
                raise ConfigError(f"auto.{kind}_start is the task's time limit here; give one")
            size = min(time_limit, cap)
        out = [size]
        while size < cap:
            size = min(cap, max(size + 1, int(round(size * self.growth))))
            out.append(size)
        return out
