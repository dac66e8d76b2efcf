"""The pipeline's data stages: ``D_exp`` and ``D_rol``, of fixed or automatic size; and its outputs.

:func:`~acpstudy.pipelines.run_pipeline` calls these in order; each returns what the next stage
and the result need. Fixed sizes collect exactly ``n`` steps; ``auto`` grows the data round by
round (:mod:`acpstudy.autosize`) from the same streams, so the data of an automatic run is that of
a fixed run of the size it chose.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize

from .autosize import AutoReport, auto_demonstrations, auto_rollouts, bc_reaches
from .data import Trajectories
from .demonstrations import collect_demonstrations
from .errors import DataError
from .experts import Expert
from .normalization import Normalizer, rollout_normalizer
from .pretraining import FitReport, critic_targets, pretrain_critic, rollout_policy
from .streams import DemonstrationStream, RolloutStream

if TYPE_CHECKING:
    from .pipelines import PipelineConfig
    from .results import PipelineResult

__all__ = ["CriticStage", "critic_stage", "demonstration_stage", "save_outputs"]

log = logging.getLogger(__name__)


def demonstration_stage(
    config: PipelineConfig,
    policy: ActorCriticPolicy,
    *,
    expert: Expert | None,
    given: Trajectories | None,
    seed: int,
    bc_seed: int,
    cache_dir: Path,
) -> tuple[Trajectories, AutoReport | None]:
    """``D_exp``: the expert's first ``n_exp`` steps, or the head of the given demonstrations;
    with ``n_exp = auto``, as many as :func:`~acpstudy.autosize.auto_demonstrations` chooses."""
    task = config.task
    if not config.auto_n_exp:
        if given is not None:
            return (given.head(config.n_exp) if isinstance(config.n_exp, int) else given), None
        assert expert is not None
        return collect_demonstrations(expert, task, int(config.expert_steps), seed=seed), None
    ppo = config.ppo_config
    kwargs: dict[str, Any] = {"bc": config.bc, "normalize_obs": ppo.normalize_obs, "min_std": config.min_std,
                              "cfg": config.auto, "seed": bc_seed, "cache_dir": cache_dir,
                              "time_limit": task.time_limit}
    if given is not None:
        return auto_demonstrations(given, policy, **kwargs)
    assert expert is not None
    with DemonstrationStream(expert, task, seed=seed) as stream:
        return auto_demonstrations(stream, policy, **kwargs)


@dataclass(frozen=True)
class CriticStage:
    """What critic pretraining gave: the rollout steps, the fit, the targets, the return statistic."""

    n_rol: int = 0
    report: FitReport | None = None
    targets: dict[str, int] | None = None
    ret_rms: RunningMeanStd | None = None
    auto: AutoReport | None = None
    eval_steps: int = 0  #: evaluation steps of auto's check of the BC policy (not counted)
    walls: dict[str, float] | None = None


def critic_stage(
    config: PipelineConfig, policy: ActorCriticPolicy, obs_rms: RunningMeanStd | None, *, seeds: dict[str, int]
) -> CriticStage:
    """ACP's ``D_rol`` and critic pretraining on it (the policy's critic trained in place)."""
    task, ppo = config.task, config.ppo_config
    walls: dict[str, float] = {}
    t0 = time.perf_counter()
    auto = None
    eval_steps = 0
    if config.auto_n_rol:
        checked: list[int] = []

        def reached() -> bool:
            ok, steps = bc_reaches(policy, task, obs_rms, episodes=config.eval.episodes,
                                   deterministic=config.eval.deterministic, seed=seeds["evaluation"])
            checked.append(steps)
            return ok

        with RolloutStream(policy, task, Normalizer(obs_rms=obs_rms), max_episode_steps=config.t_ext,
                           seed=seeds["rollouts"]) as stream:
            rollouts, auto = auto_rollouts(
                stream, policy, task, obs_rms=obs_rms, ppo=ppo, critic=config.critic, min_tail=config.min_tail,
                cfg=config.auto, seed=seeds["critic"], reached=reached,
            )
        eval_steps = sum(checked)
        if rollouts is None:
            return CriticStage(auto=auto, eval_steps=eval_steps, walls={"rollouts": time.perf_counter() - t0})
    else:
        rollouts = rollout_policy(
            policy, task, Normalizer(obs_rms=obs_rms), int(config.n_rol), max_episode_steps=config.t_ext,
            seed=seeds["rollouts"], whole_episodes=config.rollout_mode == "episodes",
        )
    walls["rollouts"] = time.perf_counter() - t0
    normalizer = rollout_normalizer(rollouts, obs_rms, ppo, time_limit=task.time_limit)
    targets = critic_targets(
        rollouts, gamma=ppo.gamma, time_limit=task.time_limit, normalizer=normalizer, min_tail=config.min_tail
    )
    report = None
    if len(targets):
        t0 = time.perf_counter()
        report = pretrain_critic(policy, targets, normalizer, config.critic, seed=seeds["critic"])
        walls["critic"] = time.perf_counter() - t0
    else:
        # Every rollout state's return is cut short by more than tau: none is a fair target.
        log.warning(
            "ACP on %s: none of the %d rollout steps has a return within tau of its true value "
            "(cut %d steps after it at most, %d needed); the critic stays untrained (roll out more "
            "than %d steps with --n-rol, or raise --tau, or --no-extended-step-limit)",
            task.env_id, len(rollouts), len(rollouts), config.min_tail, config.min_tail,
        )
    return CriticStage(len(rollouts), report, targets.summary(), normalizer.ret_rms, auto, eval_steps, walls)


def check_demonstrations(demos: Trajectories, env_id: str, obs_dim: int, act_dim: int) -> None:
    """One-line errors for demonstrations of another task or of other spaces."""
    if demos.env_id and demos.env_id != env_id:
        raise DataError(f"demonstrations were recorded on {demos.env_id}, not {env_id}")
    if demos.obs_dim != obs_dim or demos.act_dim != act_dim:
        raise DataError(
            f"demonstrations have observations of size {demos.obs_dim} and actions of size "
            f"{demos.act_dim}; {env_id} needs {obs_dim} and {act_dim}"
        )


def save_outputs(directory: Path, result: PipelineResult, model: Any, venv: Any, demos: Trajectories | None) -> None:
    """A run's ``output_dir``: the fine-tuned model, its normalisation, the demonstrations, the result."""
    directory.mkdir(parents=True, exist_ok=True)
    # The fine-tuning hook holds the evaluator and the reporter: not part of the model.
    model.save(directory / "model.zip", exclude=["after_update", "stop_requested"])
    if isinstance(venv, VecNormalize):
        venv.save(str(directory / "vecnormalize.pkl"))
    if demos is not None:
        demos.save(directory / "demonstrations.npz")
    (directory / "result.json").write_text(result.to_json(indent=2))
