"""What a trial records: per-seed results and learning curves as typed frozen values.

The objective (:mod:`acpstudy.objectives.objective`) builds them from pipeline results, and the
reports (:mod:`acpstudy.reports.collect`) read them back; they are dicts only where Optuna stores
them, as trial user attributes (``per_seed``, ``curves`` and the summary keys of
:meth:`TrialRecord.user_attrs`). ``from_dict`` raises ``KeyError``, ``TypeError`` or
``ValueError`` for a corrupted record, which the reports turn into a problem line.

Importing this module imports no pipeline (torch, Stable-Baselines3): status and export read it.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ABSENT", "SEED_KEYS", "Change", "SeedCurve", "SeedResult", "SeedSummary", "TrialRecord", "dict_changes",
           "penalised_steps"]

#: The step counts (and ``reached``) every stored per-seed record has; the rest came later.
SEED_KEYS = ("n_exp", "n_rol", "n_fro", "n_fine", "n_tot", "reached")
_COUNTS = SEED_KEYS[:-1]


def _count(d: Mapping[str, Any], key: str) -> int | float:
    """A number as stored (an int stays an int: a re-export writes the same JSON)."""
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{key} must be a number, got {value!r}")
    return value


def _optional(d: Mapping[str, Any], key: str) -> int | float | None:
    return None if d.get(key) is None else _count(d, key)


def penalised_steps(n_tot: float, n_exp: float, n_rol: float, reached: bool, budget: int) -> float:
    """The steps a seed counts under the budget rule: ``n_tot`` if it reached ``G_tar`` within the
    budget, else ``n_exp + n_rol + budget`` (the objective's value, and the tables' penalised mean)."""
    return n_tot if reached else n_exp + n_rol + budget


@dataclass(frozen=True)
class SeedResult:
    """One seed of a trial: the paper's step accounting (environment steps) and its outcome."""

    seed: int | None  #: the run seed (None: a record written before seeds were stored)
    n_exp: int | float  #: demonstration steps (means of a re-evaluation may be fractional)
    n_rol: int | float  #: ACP rollout steps
    n_fro: int | float  #: PIRL steps with the actor frozen
    n_fine: int | float  #: fine-tuning steps to the first evaluation at G_tar
    n_tot: int | float  #: n_exp + n_rol + n_fro + n_fine
    reached: bool  #: G_tar reached within the budget (n_fro + n_fine <= budget)
    value: int | float | None = None  #: the objective's value of the seed (penalised n_tot; objectives.VALUE_RULE)
    reached_after_budget: bool = False  #: reached only in PPO's last rollout past the budget
    final_return: int | float = math.nan  #: mean evaluation return at the end
    pretrained_return: int | float | None = None  #: return of the pretrained policy (step 0)
    eval_steps: int = 0  #: evaluation steps, not part of n_tot
    t_ext: int | None = None  #: the extended step limit used (ACP)
    wall_seconds: Mapping[str, int | float] = field(default_factory=dict)  #: per stage, seconds
    critic_heldout_ev: float | None = None  #: ACP: the pretrained critic's explained variance on held-out episodes
    #: ACP: rollout states that were the critic's targets (0: the critic stayed untrained; None: not recorded)
    critic_targets: int | None = None
    #: ACP: the rollout episodes those targets came from; the held-out set is whole episodes, or with
    #: one episode its last part in time (None: not recorded, before the twenty-sixth session)
    critic_episodes: int | None = None
    resumed_at: tuple[int, ...] = ()  #: fine-tuning steps of the checkpoints the seed resumed from

    def __post_init__(self) -> None:
        for key in _COUNTS:
            if getattr(self, key) < 0:
                raise ValueError(f"SeedResult.{key} must be >= 0, got {getattr(self, key)!r}")

    def to_dict(self) -> dict[str, Any]:
        """The record as the ``per_seed`` user attribute stores it."""
        return {
            "seed": self.seed,
            "n_exp": self.n_exp,
            "n_rol": self.n_rol,
            "n_fro": self.n_fro,
            "n_fine": self.n_fine,
            "n_tot": self.n_tot,
            "value": self.value,
            "reached": self.reached,
            "reached_after_budget": self.reached_after_budget,
            "final_return": self.final_return,
            "pretrained_return": self.pretrained_return,
            "eval_steps": self.eval_steps,
            "t_ext": self.t_ext,
            "wall_seconds": dict(self.wall_seconds),
            "critic_heldout_ev": self.critic_heldout_ev,
            **({} if self.critic_targets is None else {"critic_targets": self.critic_targets}),
            **({} if self.critic_episodes is None else {"critic_episodes": self.critic_episodes}),
            **({"resumed_at": list(self.resumed_at)} if self.resumed_at else {}),
        }

    @classmethod
    def from_dict(cls, d: Any) -> SeedResult:
        """A stored record; KeyError, TypeError or ValueError for a corrupted one."""
        if not isinstance(d, Mapping):
            raise TypeError(f"a per-seed record must be a mapping, got {type(d).__name__}")
        counts = {key: _count(d, key) for key in _COUNTS}
        final = _optional(d, "final_return")
        wall = d.get("wall_seconds") or {}
        return cls(
            seed=None if d.get("seed") is None else int(d["seed"]),
            **counts,
            reached=bool(d["reached"]),
            value=_optional(d, "value"),
            reached_after_budget=bool(d.get("reached_after_budget", False)),
            final_return=math.nan if final is None else final,
            pretrained_return=_optional(d, "pretrained_return"),
            eval_steps=int(d.get("eval_steps") or 0),
            t_ext=None if d.get("t_ext") is None else int(d["t_ext"]),
            wall_seconds={str(k): _count(wall, k) for k in wall},
            critic_heldout_ev=None if d.get("critic_heldout_ev") is None else float(_count(d, "critic_heldout_ev")),
            critic_targets=None if d.get("critic_targets") is None else int(_count(d, "critic_targets")),
            critic_episodes=None if d.get("critic_episodes") is None else int(_count(d, "critic_episodes")),
            resumed_at=tuple(int(s) for s in d.get("resumed_at") or ()),
        )


@dataclass(frozen=True)
class SeedCurve:
    """The evaluation curve of one seed: mean and std of the return at training steps."""

    seed: int | None
    steps: tuple[float, ...]  #: fine-tuning steps of the evaluations
    mean: tuple[float, ...]  #: mean return over the evaluation episodes
    std: tuple[float, ...]
    screened: tuple[int, ...] = ()  #: indices of the points where only the screen's episodes ran
    #: (index, pooled mean) of the points at or above G_tar that ``eval.confirm`` re-evaluated
    pooled: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        if not self.steps or not len(self.steps) == len(self.mean) == len(self.std):
            raise ValueError(f"SeedCurve needs equal, non-empty steps, mean and std, got lengths "
                             f"{len(self.steps)}, {len(self.mean)}, {len(self.std)}")

    def to_dict(self) -> dict[str, Any]:
        """As the ``curves`` user attribute stores it (returns rounded to 4 decimals)."""
        d: dict[str, Any] = {"seed": self.seed, "steps": [int(s) for s in self.steps],
             "mean": [round(m, 4) for m in self.mean], "std": [round(s, 4) for s in self.std]}
        if self.screened:
            d["screened"] = list(self.screened)
        if self.pooled:
            d["pooled"] = [[i, round(m, 4)] for i, m in self.pooled]
        return d

    @classmethod
    def from_dict(cls, d: Any) -> SeedCurve:
        """A stored curve; KeyError, TypeError or ValueError for a corrupted one."""
        steps, mean, std = (tuple(map(float, d[k])) for k in ("steps", "mean", "std"))
        seed = d.get("seed")
        screened = tuple(int(i) for i in d.get("screened", ()))
        pooled = tuple((int(i), float(m)) for i, m in d.get("pooled", ()))
        return cls(None if seed is None else int(seed), steps, mean, std, screened, pooled)


class SeedSummary:
    """Summaries of ``per_seed`` (a tuple of :class:`SeedResult`), for the records that hold one."""

    per_seed: tuple[SeedResult, ...]

    @property
    def seeds(self) -> int:
        return len(self.per_seed)

    @property
    def reached(self) -> bool:
        """Every seed reached G_tar within the budget."""
        return bool(self.per_seed) and all(s.reached for s in self.per_seed)

    @property
    def n_reached(self) -> int:
        return sum(s.reached for s in self.per_seed)

    def values(self, key: str) -> list[float]:
        """``key`` (a :class:`SeedResult` field: ``n_tot``, ``value``, ...) of every seed."""
        return [float(getattr(s, key)) for s in self.per_seed]

    def mean(self, key: str) -> float:
        """Mean over seeds of ``key`` (NaN without seeds)."""
        v = self.values(key)
        return statistics.fmean(v) if v else math.nan


@dataclass(frozen=True)
class TrialRecord(SeedSummary):
    """What one run of the objective records on its trial: per-seed results so far and curves.

    Partial records (a pruned or failed trial) are valid: a seed is added after it finishes.
    """

    per_seed: tuple[SeedResult, ...] = ()
    curves: tuple[SeedCurve, ...] = ()
    wall_seconds: float = 0.0  #: since the trial started
    value_rule: str = ""

    def user_attrs(self) -> dict[str, Any]:
        """The trial user attributes of this record (summary keys only once a seed finished)."""
        out: dict[str, Any] = {
            "per_seed": [s.to_dict() for s in self.per_seed],
            "curves": [c.to_dict() for c in self.curves],
            "wall_seconds": round(self.wall_seconds, 3),
            "value_rule": self.value_rule,
        }
        if not self.per_seed:
            return out
        for key in _COUNTS:
            out[key] = self.mean(key)
        out["reached"] = self.reached
        out["n_reached"] = self.n_reached
        finals = [s.final_return for s in self.per_seed if not math.isnan(s.final_return)]
        if finals:
            out["final_return"] = statistics.fmean(finals)
        return out

    @classmethod
    def from_user_attrs(cls, attrs: Mapping[str, Any]) -> TrialRecord:
        """The record of a trial's user attributes; KeyError, TypeError or ValueError if corrupted."""
        per_seed = attrs.get("per_seed", [])
        curves = attrs.get("curves", [])
        if not isinstance(per_seed, Sequence) or not isinstance(curves, Sequence):
            raise TypeError("per_seed and curves must be lists")
        return cls(tuple(SeedResult.from_dict(s) for s in per_seed), tuple(SeedCurve.from_dict(c) for c in curves),
                   float(attrs.get("wall_seconds", 0.0)), str(attrs.get("value_rule", "")))


#: A key one of two compared records does not have.
ABSENT = "(absent)"


@dataclass(frozen=True)
class Change:
    """One leaf where two records differ: its dotted key, the recorded value and the other."""

    key: str
    recorded: Any
    now: Any


def dict_changes(recorded: Any, now: Any, prefix: str = "") -> list[Change]:
    """The leaves where two JSON-like values differ, as dotted keys (a missing key: ``(absent)``)."""
    if isinstance(recorded, Mapping) and isinstance(now, Mapping):
        changes = []
        for key in sorted(set(recorded) | set(now), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            changes += dict_changes(recorded.get(key, ABSENT), now.get(key, ABSENT), name)
        return changes
    if isinstance(recorded, (list, tuple)) and isinstance(now, (list, tuple)):
        recorded, now = list(recorded), list(now)
    return [] if _same(recorded, now) else [Change(prefix, recorded, now)]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)
