"""What one pipeline run returns: :class:`PipelineResult`, the step accounting with where it came from."""

from __future__ import annotations

import enum
import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .pretraining import FitReport

__all__ = ["CurvePoint", "PipelineResult", "UpdateStats"]


@dataclass(frozen=True)
class CurvePoint:
    """One evaluation: training steps so far, mean and std of the episode returns."""

    steps: int
    mean: float
    std: float
    eval_steps: int = 0  #: environment steps this evaluation took
    screened: bool = False  #: only ``eval.screen`` episodes ran (their mean was below the screen's threshold)
    pooled: float | None = None  #: mean over this evaluation and its ``eval.confirm`` batches, if they ran


@dataclass(frozen=True)
class UpdateStats:
    """What one PPO update did (SB3's ``train/*`` values)."""

    steps: int  #: training steps after the update
    value_loss: float
    explained_variance: float  #: of the critic's values at collection time vs the update's returns
    approx_kl: float
    epochs: int  #: epochs begun (SB3's count; fewer than ``n_epochs`` when ``target_kl`` stopped the update)
    actor_trainable: bool
    actor_learning_rate: float


@dataclass(frozen=True)
class PipelineResult:
    """The outcome of one pipeline run, with where it came from."""

    env_id: str
    method: str
    seed: int
    n_exp: int
    n_rol: int
    n_fro: int
    n_fine: int
    reached: bool
    target: float
    final_return: float
    pretrained_return: float | None  #: return of the pretrained policy before fine-tuning (step 0)
    eval_steps: int  #: evaluation steps, not part of n_tot
    curve: tuple[CurvePoint, ...]
    wall_seconds: dict[str, float]
    seeds: dict[str, int]
    config: dict[str, Any]
    provenance: dict[str, Any]
    expert: dict[str, Any] | None = None
    bc: FitReport | None = None
    critic: FitReport | None = None
    t_ext: int | None = None
    pirl_value_losses: tuple[float, ...] = ()
    #: ACP: rollout steps kept as critic targets and left out (t >= T; tail too short after a cut)
    critic_targets: dict[str, int] | None = None
    early_updates: tuple[UpdateStats, ...] = ()  #: per-update PPO statistics of the first updates
    #: BC's weights came from the cache (``acpstudy.bc_cache``): the same as a fit, not refitted
    bc_cache_hit: bool = False
    #: n_exp = auto / n_rol = auto: how each size was chosen (acpstudy.autosize.AutoReport.to_dict)
    auto: dict[str, Any] | None = None
    resumed_at: tuple[int, ...] = ()  #: fine-tuning steps of the checkpoints the run resumed from

    @property
    def critic_heldout_ev(self) -> float | None:
        """Explained variance of the pretrained critic on held-out rollout episodes (ACP)."""
        return None if self.critic is None else self.critic.validation_explained_variance

    @property
    def n_tot(self) -> int:
        return self.n_exp + self.n_rol + self.n_fro + self.n_fine

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["n_tot"] = self.n_tot
        d["critic_heldout_ev"] = self.critic_heldout_ev
        d["curve"] = {
            "steps": [p.steps for p in self.curve],
            "mean": [p.mean for p in self.curve],
            "std": [p.std for p in self.curve],
            "eval_steps": [p.eval_steps for p in self.curve],
            **({"pooled": [p.pooled for p in self.curve]} if any(p.pooled is not None for p in self.curve) else {}),
        }
        d["pirl_value_losses"] = list(self.pirl_value_losses)
        return d

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), default=_json_default, **kwargs)


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, enum.Enum):
        return value.value
    raise TypeError(f"cannot serialise {type(value).__name__}")
