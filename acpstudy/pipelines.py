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

import os
import time
from pathlib import Path
from typing import Any

from gymnasium import spaces

from .bc_cache import cached_behavioural_cloning
from .checkpoints import seed_checkpointing
from .data import Trajectories
from .discrete import action_dim
from .envs import make_vec_env
from .evaluation import VectorEvaluator
from .experts import Expert, get_expert
from .experts.targets import far_threshold, screen_threshold
from .finetune import FineTuneConfig, Reporter, fine_tune
from .methods import Method
from .normalization import Normalizer, observation_statistics, set_observation_statistics, wrap_vec_normalize
from .pipeline_config import ROLLOUT_MODES, PipelineConfig, default_cache_dir
from .policies import build_policy, policy_spec
from .provenance import collect_provenance
from .results import PipelineResult
from .seeding import stage_seeds, torch_threads
from .stages import CriticStage, check_demonstrations, critic_stage, demonstration_stage, save_outputs

__all__ = [
    "ROLLOUT_MODES", "Method", "PipelineConfig", "PipelineResult", "default_cache_dir", "run_pipeline",
    "seed_checkpointing",
]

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

