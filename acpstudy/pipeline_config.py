"""What one pipeline run depends on: :class:`PipelineConfig`, validated and resolved against its task.

:func:`acpstudy.pipelines.run_pipeline` runs one; ``PipelineConfig.to_dict`` is the configuration
every result records (the study's trials are told apart by it), so a field that changes nothing for
a method or task is left out of it, and earlier records keep matching.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .auto_config import AutoConfig
from .autosize import is_auto
from .config import (
    BCConfig,
    CriticConfig,
    EvalConfig,
    GuardConfig,
    PPOConfig,
    check_fraction,
    check_positive_int,
)
from .data import extended_step_limit
from .errors import ConfigError, TaskError
from .experts import ExpertConfig
from .methods import Method
from .tasks import TaskSpec

__all__ = ["ROLLOUT_MODES", "PipelineConfig", "default_cache_dir"]

#: ``steps``: rollouts stop at exactly n_rol steps (the paper fixes n_rol as a step count);
#: ``episodes``: the running episode is finished (whole episodes, up to T_ext - 1 steps more).
ROLLOUT_MODES = ("steps", "episodes")


def default_cache_dir() -> Path:
    """``$ACPSTUDY_CACHE`` or ``~/.cache/acpstudy``: experts and demonstrations live here."""
    return Path(os.environ.get("ACPSTUDY_CACHE", Path.home() / ".cache" / "acpstudy"))


@dataclass(frozen=True)
class PipelineConfig:
    """Everything one pipeline run depends on. ``None`` fields take the task's default."""

    task: TaskSpec
    method: Method
    seed: int = 0
    #: expert demonstration steps (None: the task's, Table I; "auto": chosen, acpstudy.autosize)
    n_exp: int | str | None = None
    n_rol: int | str = 1000  #: ACP rollout steps; 0: no critic pretraining; "auto": chosen (acpstudy.autosize)
    rollout_mode: str = "steps"  #: see ROLLOUT_MODES
    budget: int = 1_000_000  #: fine-tuning steps at most (n_fro + n_fine)
    tau: float | None = None  #: extended step limit tolerance (None: the task's default)
    extended_step_limit: bool = True  #: ACP ablation switch
    residual: bool = True  #: ACP ablation switch
    head_arch: tuple[int, ...] | None = None  #: residual head's hidden layers (None: one, backbone-wide)
    #: residual actor under running statistics: the frozen backbone keeps the demonstrations' ones
    backbone_fixed_stats: bool = True
    #: pretrained methods under running statistics: the whole actor keeps the demonstrations' ones
    actor_fixed_stats: bool = False
    freeze_obs_stats: bool | None = None  #: keep pretraining's observation statistics (None: the task's)
    obs_stats_weight: int | None = None  #: steps updating demonstration statistics weigh (None: theirs)
    #: floor of the per-dimension std of the demonstration statistics (0: none; None: the task's)
    obs_min_std: float | None = None
    pirl_threshold: float = 0.1
    pirl_window: int = 3  #: PIRL: moving average of this many value losses
    pirl_patience: int = 3  #: PIRL: consecutive updates the criterion must hold
    ppo: PPOConfig | None = None  #: None: the task's (the zoo's)
    #: fine-tuning guards (None: the task's measured ones, TaskSpec.guard, for AP, PIRL and ACP; none for NP)
    guard: GuardConfig | None = None
    bc: BCConfig = field(default_factory=BCConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    auto: AutoConfig = field(default_factory=AutoConfig)  #: how n_exp = auto and n_rol = auto choose

    def __post_init__(self) -> None:
        if not isinstance(self.method, Method):
            try:
                object.__setattr__(self, "method", Method(self.method))
            except ValueError:
                raise ConfigError(f"method must be one of np, ap, pirl, acp; got {self.method!r}") from None
        check_positive_int("seed", self.seed, minimum=0)
        if self.n_exp is not None and not is_auto(self.n_exp):
            check_positive_int("n_exp", self.n_exp)  # type: ignore[arg-type]
        if not is_auto(self.n_rol):
            check_positive_int("n_rol", self.n_rol, minimum=0)  # type: ignore[arg-type]
        check_positive_int("budget", self.budget)
        check_fraction("pirl_threshold", self.pirl_threshold, high=10.0)
        check_positive_int("pirl_window", self.pirl_window)
        check_positive_int("pirl_patience", self.pirl_patience)
        if self.rollout_mode not in ROLLOUT_MODES:
            raise ConfigError(f"rollout_mode must be one of {', '.join(ROLLOUT_MODES)}, got {self.rollout_mode!r}")
        if self.obs_min_std is not None and not (math.isfinite(self.obs_min_std) and self.obs_min_std >= 0):
            raise ConfigError(f"obs_min_std must be a finite number >= 0, got {self.obs_min_std!r}")
        if self.obs_stats_weight is not None:
            check_positive_int("obs_stats_weight", self.obs_stats_weight)
            if not self.method.pretrained or self.frozen_obs_stats:
                raise ConfigError("obs_stats_weight weighs updating demonstration statistics: " + (
                    "NP has none" if not self.method.pretrained else "it needs freeze_obs_stats=false"))
        if self.actor_fixed_stats and not self.method.pretrained:
            raise ConfigError("actor_fixed_stats keeps the demonstration statistics for the actor: NP has none")
        if self.task.target_return is None:
            raise TaskError(f"{self.task.env_id} has no default target return ({self.task.target_note}); give one")
        if self.uses_extended_step_limit:
            if self.task.r_max is None:
                raise ConfigError(
                    f"ACP's extended step limit needs the reward bound r_max of {self.task.env_id}: "
                    "give r_max=VALUE, or disable it with extended_step_limit=False"
                )
            self.t_ext  # noqa: B018 - validates tau against r_max / (1 - gamma)

    # -- resolved values -----------------------------------------------------------------------
    @property
    def expert_steps(self) -> int | str:
        """Demonstration steps: the given ones, else the task's (Table I); "auto" when chosen."""
        return self.n_exp if self.n_exp is not None else self.task.n_exp

    @property
    def auto_n_exp(self) -> bool:
        return self.method.pretrained and is_auto(self.n_exp)

    @property
    def auto_n_rol(self) -> bool:
        return self.method is Method.ACP and is_auto(self.n_rol)

    @property
    def ppo_config(self) -> PPOConfig:
        return self.ppo if self.ppo is not None else self.task.ppo

    @property
    def frozen_obs_stats(self) -> bool:
        """Whether fine-tuning keeps the demonstrations' statistics: the given choice, else the task's."""
        return self.freeze_obs_stats if self.freeze_obs_stats is not None else self.task.freeze_obs_stats

    @property
    def min_std(self) -> float:
        """The std floor in effect: the given one, else the task's (0.1 on InvertedDoublePendulum)."""
        return self.obs_min_std if self.obs_min_std is not None else self.task.obs_min_std

    @property
    def guard_config(self) -> GuardConfig:
        """The guards in effect: the given ones, else the task's measured ones (none for NP)."""
        if self.guard is not None:
            return self.guard
        return self.task.guard if self.method.pretrained else GuardConfig.off()

    @property
    def uses_extended_step_limit(self) -> bool:
        return self.method is Method.ACP and self.extended_step_limit

    @property
    def uses_residual(self) -> bool:
        return self.method is Method.ACP and self.residual

    @property
    def backbone_stats_matter(self) -> bool:
        """Whether ``backbone_fixed_stats`` can change anything: a residual actor under running statistics."""
        return self.uses_residual and not self.frozen_obs_stats and not self.fixed_actor_stats

    @property
    def fixed_actor_stats(self) -> bool:
        """Whether the whole actor sees the demonstration statistics: asked for, and they can move."""
        return self.actor_fixed_stats and self.method.pretrained and not self.frozen_obs_stats

    @property
    def tolerance(self) -> float | None:
        """τ: the given one, else 0.1 · r_max / (1 - γ) with the γ PPO uses (``ppo.gamma``)."""
        return self.tau if self.tau is not None else self.task.tau_for(self.ppo_config.gamma)

    @property
    def t_ext(self) -> int:
        """Rollout step limit: ``T_ext`` with the extended step limit, else ``T``."""
        if not self.uses_extended_step_limit:
            return self.task.time_limit
        assert self.task.r_max is not None and self.tolerance is not None  # checked in __post_init__
        return extended_step_limit(self.task.time_limit, self.ppo_config.gamma, self.tolerance, self.task.r_max)

    @property
    def min_tail(self) -> int:
        """Recorded steps a critic target needs after it in an episode that did not terminate:
        ``T_ext - T`` (the extended step limit's bound applied to a cut), 0 without it."""
        return self.t_ext - self.task.time_limit

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task.to_dict(),
            "method": self.method.value,
            "seed": self.seed,
            "n_exp": self.expert_steps if self.method.pretrained else 0,
            "n_rol": self.n_rol if self.method is Method.ACP else 0,
            "rollout_mode": self.rollout_mode if self.method is Method.ACP else None,
            "budget": self.budget,
            "tau": self.tolerance if self.uses_extended_step_limit else None,
            "t_ext": self.t_ext if self.method is Method.ACP else None,
            "extended_step_limit": self.uses_extended_step_limit,
            "residual": self.uses_residual,
            "head_arch": list(self.head_arch) if self.head_arch else None,
            "freeze_obs_stats": self.frozen_obs_stats,
            **({"backbone_fixed_stats": self.backbone_fixed_stats} if self.backbone_stats_matter else {}),
            **({"actor_fixed_stats": True} if self.fixed_actor_stats else {}),
            "obs_min_std": self.min_std,
            **({"obs_stats_weight": self.obs_stats_weight} if self.obs_stats_weight is not None else {}),
            "pirl_threshold": self.pirl_threshold if self.method is Method.PIRL else None,
            "pirl_window": self.pirl_window if self.method is Method.PIRL else None,
            "pirl_patience": self.pirl_patience if self.method is Method.PIRL else None,
            "guard": asdict(self.guard_config),
            "ppo": self.ppo_config.to_dict(),
            "bc": asdict(self.bc),
            "critic": asdict(self.critic),
            "eval": self.eval.to_dict(),
            "expert": asdict(self.expert),
            "auto": asdict(self.auto) if (self.auto_n_exp or self.auto_n_rol) else None,
        }
