"""The paper's four pipelines as library functions: ``PipelineConfig -> PipelineResult``.

=======  ================  ==========================================  =====================================
method   actor init        critic init                                 fine-tuning
=======  ================  ==========================================  =====================================
NP       random            random                                      PPO (the zoo's network exactly)
AP       BC on D_exp       random                                      PPO
PIRL     BC on D_exp       random                                      PPO, actor frozen until the value
                                                                       loss converges (change < 10%)
ACP      BC on D_exp       MSE onto returns of D_rol, rolled out by    PPO; residual actor: backbone frozen
                           the BC policy up to T_ext
=======  ================  ==========================================  =====================================

Step accounting, the paper's headline metric: ``n_tot = n_exp + n_rol + n_fro + n_fine``, every
environment step taken for data or training. Evaluation steps are reported apart; expert
training is not counted (the expert is assumed given).
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gymnasium import spaces

from .auto_config import AutoConfig
from .autosize import is_auto
from .bc_cache import cached_behavioural_cloning
from .checkpoints import seed_checkpointing
from .config import (
    BCConfig,
    CriticConfig,
    EvalConfig,
    GuardConfig,
    PPOConfig,
    check_fraction,
    check_positive_int,
)
from .data import Trajectories, extended_step_limit
from .discrete import action_dim
from .envs import make_vec_env
from .errors import ConfigError, TaskError
from .evaluation import VectorEvaluator
from .experts import Expert, ExpertConfig, get_expert
from .experts.targets import far_threshold, screen_threshold
from .finetune import FineTuneConfig, Reporter, fine_tune
from .methods import Method
from .normalization import Normalizer, observation_statistics, set_observation_statistics, wrap_vec_normalize
from .policies import build_policy, policy_spec
from .provenance import collect_provenance
from .results import PipelineResult
from .seeding import stage_seeds, torch_threads
from .stages import CriticStage, check_demonstrations, critic_stage, demonstration_stage, save_outputs
from .tasks import TaskSpec

__all__ = [
    "ROLLOUT_MODES", "Method", "PipelineConfig", "PipelineResult", "default_cache_dir", "run_pipeline",
    "seed_checkpointing",
]

log = logging.getLogger(__name__)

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


@torch_threads()
def run_pipeline(
    config: PipelineConfig,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    expert: Expert | None = None,
    demonstrations: Trajectories | None = None,
    reporter: Reporter | None = None,
    progress: bool = False,
    output_dir: str | os.PathLike[str] | None = None,
    checkpoints: str | os.PathLike[str] | None = None,
    checkpoint_every: float = 300.0,
) -> PipelineResult:
    """Run one pipeline end to end: expert, demonstrations, pretraining, PPO fine-tuning.

    ``expert`` or ``demonstrations`` replace the cached, zoo-trained expert; ``reporter`` is
    called after each evaluation (Optuna pruning). ``progress`` shows progress bars.
    ``output_dir`` receives the fine-tuned model (``model.zip``), its normalisation
    (``vecnormalize.pkl``), the demonstrations (``demonstrations.npz``) and ``result.json``.
    ``checkpoints`` (a folder) turns on mid-seed checkpoints of fine-tuning, at most every
    ``checkpoint_every`` seconds: a stopped run of the same configuration resumes from there
    (:mod:`acpstudy.checkpoints`; pretraining is short and seeded, so it runs again).
    """
    # at the start: the revision and versions that run, not those of a checkout changed meanwhile
    provenance = collect_provenance().to_dict()
    task, method, ppo = config.task, config.method, config.ppo_config
    seeds = stage_seeds(config.seed)
    walls: dict[str, float] = {}
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    assert task.target_return is not None  # checked by PipelineConfig
    raw_venv = make_vec_env(task.env_id, n_envs=ppo.n_envs, seed=seeds["finetune"])
    obs_dim = spaces.flatdim(raw_venv.observation_space)
    act_dim = action_dim(raw_venv.action_space)  # a Discrete action is one number (its index)

    policy_class, policy_kwargs = policy_spec(ppo, pretrained=method.pretrained, residual=config.uses_residual,
                                              log_std=config.bc.log_std, head_arch=config.head_arch,
                                              fixed_actor_input=config.fixed_actor_stats)
    # Built now for its observation space (VecNormalize bounds it); its statistics are set below.
    venv = wrap_vec_normalize(raw_venv, ppo)
    policy = build_policy(policy_class, policy_kwargs, venv.observation_space, venv.action_space, seed=seeds["bc"])

    demos: Trajectories | None = None
    expert_info: dict[str, Any] | None = None
    auto: dict[str, Any] = {}
    if method.pretrained:
        if demonstrations is None:
            t0 = time.perf_counter()
            if expert is None:
                expert = get_expert(task, config.expert, cache_dir=cache, progress=progress)
            walls["expert"] = time.perf_counter() - t0
            expert_info = expert.info.to_dict()
        else:
            check_demonstrations(demonstrations, task.env_id, obs_dim, act_dim)
            expert_info = {"source": demonstrations.source}
        t0 = time.perf_counter()
        demos, exp_auto = demonstration_stage(config, policy, expert=expert, given=demonstrations,
                                              seed=seeds["demonstrations"], bc_seed=seeds["bc"], cache_dir=cache)
        walls["demonstrations"] = time.perf_counter() - t0
        if exp_auto is not None:
            auto["n_exp"] = exp_auto.to_dict()

    obs_rms = (observation_statistics(demos.observations, min_std=config.min_std)
               if (demos is not None and ppo.normalize_obs) else None)
    set_observation_statistics(venv, obs_rms, freeze=config.frozen_obs_stats and method.pretrained,
                               weight=config.obs_stats_weight)

    bc_report = None
    bc_cache_hit = False
    if demos is not None:
        t0 = time.perf_counter()
        bc_report, bc_cache_hit = cached_behavioural_cloning(
            policy, demos, Normalizer(obs_rms=obs_rms), config.bc, seed=seeds["bc"], cache_dir=cache
        )
        walls["bc"] = time.perf_counter() - t0
    critic = CriticStage()
    if method is Method.ACP and (config.auto_n_rol or int(config.n_rol) > 0):
        critic = critic_stage(config, policy, obs_rms, seeds=seeds)
        walls.update(critic.walls or {})
        if critic.ret_rms is not None:
            venv.ret_rms = critic.ret_rms.copy()  # type: ignore[attr-defined]
        if critic.auto is not None:
            auto["n_rol"] = critic.auto.to_dict()

    ft_cfg = FineTuneConfig(
        target=float(task.target_return),
        budget=config.budget,
        eval=config.eval,
        pirl=method is Method.PIRL,
        pirl_threshold=config.pirl_threshold,
        pirl_window=config.pirl_window,
        pirl_patience=config.pirl_patience,
        freeze_backbone=config.uses_residual,
        backbone_obs_rms=obs_rms if config.backbone_stats_matter and config.backbone_fixed_stats else None,
        actor_obs_rms=obs_rms if config.fixed_actor_stats else None,
        guard=config.guard_config,
        screen_threshold=screen_threshold(task, config.eval),
        far_threshold=far_threshold(task, config.eval),
    )
    with VectorEvaluator(task.env_id, n_episodes=config.eval.episodes, seed=seeds["evaluation"]) as evaluator:
        ft, model = fine_tune(
            policy,
            policy_kwargs,
            venv,
            ppo,
            ft_cfg,
            evaluator,
            seed=seeds["finetune"],
            reporter=reporter,
            progress=progress,
            checkpointing=None if checkpoints is None else seed_checkpointing(config, checkpoints, checkpoint_every),
        )
    walls["finetune"] = ft.wall_seconds - ft.eval_seconds  # training alone
    walls["evaluation"] = ft.eval_seconds
    result = PipelineResult(
        env_id=task.env_id,
        method=method.value,
        seed=config.seed,
        n_exp=len(demos) if demos is not None else 0,
        n_rol=critic.n_rol,
        n_fro=ft.n_fro,
        n_fine=ft.n_fine,
        reached=ft.reached,
        target=float(task.target_return),
        final_return=ft.final_return,
        pretrained_return=ft.curve[0].mean if method.pretrained else None,
        eval_steps=ft.eval_steps + critic.eval_steps,
        curve=ft.curve,
        wall_seconds=walls,
        seeds={"run": config.seed, **seeds, "expert": config.expert.seed},
        config=config.to_dict(),
        provenance=provenance,
        expert=expert_info,
        bc=bc_report,
        bc_cache_hit=bc_cache_hit,
        critic=critic.report,
        t_ext=config.t_ext if method is Method.ACP else None,
        pirl_value_losses=ft.value_losses if method is Method.PIRL else (),
        critic_targets=critic.targets,
        early_updates=ft.early_updates,
        auto=auto or None,
        resumed_at=ft.resumed_at,
    )
    if output_dir is not None:
        save_outputs(Path(output_dir), result, model, venv, demos)
    venv.close()
    return result

