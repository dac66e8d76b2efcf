"""The Optuna objective: one full pipeline per seed, the mean n_tot as the value.

Value rule (also in the README): the objective is the mean over the study's seeds (3 by
default, as in the paper) of each seed's ``n_tot``. A seed that does not reach ``G_tar`` within
the budget counts as ``n_exp + n_rol + budget`` — the budget plus what it spent before — and the
trial records ``reached = false``. "Within the budget" means ``n_fro + n_fine <= budget``: PPO
collects whole rollouts, so its last one can overshoot the budget, and a hit there would count
more steps than a miss (10,240 against 10,000); it counts as a miss, so that the value never
falls as a seed needs more steps.

Misses ranked by shortfall (``miss_value="shortfall"``, a study option): under the rule above every
missed seed of a trial counts the same, so on a task where no configuration reaches ``G_tar`` within
the budget a sampler sees equal values and learns nothing. The shortfall rule adds to a miss
``budget * f``, ``f = (G_tar - best) / (G_tar - R_0)`` clipped to [0, 1], where ``best`` is the
seed's best evaluated mean return (the statistic a crossing of ``G_tar`` is judged by) and ``R_0``
the task's trivial return (:func:`acpstudy.experts.targets.task_trivial_return`). A miss that came
closer scores lower; every miss still scores at least every hit, so hits rank exactly as before.

Pruning: after every evaluation the objective reports the return shortfall ``G_tar - mean
return`` (lower is better, like the objective) at step ``seed_index * (budget + 1) + training
steps``, so that each seed of a trial is compared with the same seed of other trials. Optuna's
pruners then cut hopeless trials; a pruned trial keeps the per-seed results it has.
"""

from __future__ import annotations

import json
import logging
import math
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import optuna

from ..checkpoints import CHECKPOINT_EVERY
from ..data import Trajectories
from ..experts import Expert
from ..methods import get_method
from ..params import make_config
from ..pipelines import PipelineConfig, PipelineResult, run_pipeline, seed_checkpointing
from ..provenance import collect_provenance
from ..records import SeedCurve, SeedResult, TrialRecord, penalised_steps
from ..tasks import TaskSpec
from .spaces import SearchSpace

__all__ = ["MISS_VALUES", "IN_FLIGHT_ATTR", "RESULT_ATTRS", "RESUMED_ATTR", "Objective", "Shortfall", "penalised_n_tot",
           "reached_within_budget", "seed_value", "trial_step", "value_rule"]

log = logging.getLogger(__name__)
progress_log = logging.getLogger("acpstudy.progress")
#: Seconds between a worker's progress lines of the seed in flight (a seed can run for hours)
PROGRESS_EVERY = 120.0

VALUE_RULE = ("mean over seeds of n_tot; a seed that misses G_tar within the budget (n_fro + n_fine <= budget) "
              "counts as n_exp + n_rol + budget")
#: How a missed seed counts: ``budget`` (:data:`VALUE_RULE`, the default) or ``shortfall``
#: (:class:`Shortfall`: plus ``budget`` times how far its best return stayed below G_tar).
MISS_VALUES = ("budget", "shortfall")


@dataclass(frozen=True)
class Shortfall:
    """The scale of the shortfall rule: a miss adds ``budget * (target - best) / (target - r0)``,
    the fraction clipped to [0, 1] (``target <= r0``: 0 for a best at or above the target, else 1)."""

    target: float  #: G_tar
    r0: float  #: the task's trivial return R_0

    def fraction(self, best: float) -> float:
        if math.isnan(best):
            return 1.0
        if not self.target > self.r0:
            return 0.0 if best >= self.target else 1.0
        return min(1.0, max(0.0, (self.target - best) / (self.target - self.r0)))


def value_rule(shortfall: Shortfall | None = None) -> str:
    """The value rule's text, as each trial records it (``value_rule``)."""
    if shortfall is None:
        return VALUE_RULE
    return (f"{VALUE_RULE}, plus budget * (G_tar - best) / (G_tar - R_0) clipped to [0, 1] (best: the seed's best "
            f"evaluated mean return; G_tar {shortfall.target:.6g}, R_0 {shortfall.r0:.6g})")

#: The seed a RUNNING trial runs now, written at its start and with every progress line (every
#: :data:`PROGRESS_EVERY` seconds): ``seed``, ``steps`` (fine-tuning's), ``return`` (the last
#: evaluation's mean, None before the first), ``at`` (Unix time); None once the trial's seeds are
#: done. ``study status`` reads it, so that a worker on another machine shows where it is.
IN_FLIGHT_ATTR = "in_flight"

#: The user attributes a run of the objective writes on its trial (a retry starts without them).
RESULT_ATTRS = frozenset({
    "params", "seeds", "provenance", "worker", "config", "per_seed", "curves", "wall_seconds", "value_rule",
    "n_exp", "n_rol", "n_fro", "n_fine", "n_tot", "reached", "n_reached", "final_return", "artifacts", "failure",
    IN_FLIGHT_ATTR,
})

#: The user attribute of a retried trial with the seeds its failed run finished
#: (:func:`acpstudy.study.retry.carried_seeds`): the retry runs only the seeds still missing.
RESUMED_ATTR = "resumed"


def reached_within_budget(result: PipelineResult, budget: int) -> bool:
    """Whether the seed reached ``G_tar`` with at most ``budget`` fine-tuning steps."""
    return result.reached and result.n_fro + result.n_fine <= budget


def penalised_n_tot(result: PipelineResult, budget: int) -> int:
    """``n_tot`` of a seed that reached ``G_tar`` within the budget, else ``n_exp + n_rol + budget``
    (never less than a hit of the same seed: the value is monotone in the steps it took)."""
    return int(penalised_steps(result.n_tot, result.n_exp, result.n_rol, reached_within_budget(result, budget), budget))


def trial_step(seed_index: int, steps: int, budget: int) -> int:
    """The step a report of seed ``seed_index`` after ``steps`` training steps is filed under.

    ``steps`` past the budget (PPO's last rollout overshoots it) are filed at the budget: they
    would otherwise land on the next seed's steps, where Optuna ignores a second report.
    """
    return seed_index * (budget + 1) + min(steps, budget)


def resolve_tau(params: dict[str, Any], task: TaskSpec, space: SearchSpace) -> dict[str, Any]:
    """A sampled ``tau`` fraction becomes the absolute τ = fraction · r_max / (1 - gamma)."""
    dim = next((d for d in space.dimensions if d.name == "tau"), None)
    if dim is None or dim.kind != "tau_fraction" or "tau" not in params or task.r_max is None:
        return params
    gamma = float(params.get("ppo.gamma", task.gamma))
    fraction = float(params["tau"])
    return {**params, "tau": fraction * task.r_max / (1.0 - gamma), "tau_fraction": fraction}


def best_return(r: PipelineResult) -> float:
    """The seed's best evaluated mean return over fine-tuning (NaN: no evaluation)."""
    return max((p.mean for p in r.curve), default=math.nan)


def seed_value(r: PipelineResult, budget: int, shortfall: Shortfall | None = None) -> int:
    """The objective's value of one seed: :func:`penalised_n_tot`, a miss plus its shortfall's
    share of the budget under the shortfall rule."""
    value = penalised_n_tot(r, budget)
    if shortfall is None or reached_within_budget(r, budget):
        return value
    return value + round(budget * shortfall.fraction(best_return(r)))


def seed_result(r: PipelineResult, budget: int, shortfall: Shortfall | None = None) -> SeedResult:
    """The record of one seed's pipeline result under the study's budget (the value rule)."""
    return SeedResult(
        seed=r.seed,
        n_exp=r.n_exp,
        n_rol=r.n_rol,
        n_fro=r.n_fro,
        n_fine=r.n_fine,
        n_tot=r.n_tot,
        value=seed_value(r, budget, shortfall),
        reached=reached_within_budget(r, budget),
        reached_after_budget=r.reached and not reached_within_budget(r, budget),
        final_return=r.final_return,
        pretrained_return=r.pretrained_return,
        eval_steps=r.eval_steps,
        t_ext=r.t_ext,
        wall_seconds={k: round(v, 3) for k, v in r.wall_seconds.items()},
        critic_heldout_ev=None if (ev := r.critic_heldout_ev) is None else round(ev, 4),
        critic_targets=None if r.critic_targets is None else int(r.critic_targets["kept"]),
        critic_episodes=None if r.critic_targets is None else int(r.critic_targets["episodes"]),
        resumed_at=r.resumed_at,
    )


def seed_curve(r: PipelineResult) -> SeedCurve:
    return SeedCurve(r.seed, tuple(p.steps for p in r.curve), tuple(p.mean for p in r.curve),
                     tuple(p.std for p in r.curve), tuple(i for i, p in enumerate(r.curve) if p.screened),
                     tuple((i, p.pooled) for i, p in enumerate(r.curve) if p.pooled is not None))


@dataclass
class Objective:
    """Callable Optuna objective for one study (task, method variant, seeds, space).

    ``expert`` is the study's expert (shared by all trials); ``upload`` stores a file as an
    artifact of the trial and returns its id (None: no artifacts).
    """

    task: TaskSpec
    method: str
    seeds: tuple[int, ...]
    budget: int
    space: SearchSpace
    cache_dir: Path
    expert: Expert | None = None
    demonstrations: Trajectories | None = None
    upload: Callable[[optuna.Trial, Path], str] | None = None
    progress: bool = False
    worker: str = ""  #: recorded on each trial: which worker ran it (host:pid:index)
    checkpoints: Path | None = None  #: mid-seed checkpoints of fine-tuning (None: none)
    checkpoint_every: float = CHECKPOINT_EVERY  #: seconds between two checkpoints of a seed
    shortfall: Shortfall | None = None  #: rank misses by their shortfall (None: every miss counts the budget)

    def config_for(self, params: dict[str, Any], seed: int) -> PipelineConfig:
        variant = get_method(self.method)
        named = {k: v for k, v in params.items() if k != "tau_fraction"}
        return make_config(self.task, variant.method, seed=seed,
                           params={"budget": self.budget, **named, **variant.switches})

    def __call__(self, trial: optuna.Trial) -> float:
        params = resolve_tau(self.space.sample(trial), self.task, self.space)
        trial.set_user_attr("params", params)
        # Optuna (and so optuna-dashboard) shows the sampled quantities (one_minus_ppo.gamma,
        # log2_ppo.n_steps, tau_fraction); the true values go beside them, as rl_zoo3 does.
        for d in self.space.dimensions:
            if d.optuna_name != d.name:
                trial.set_user_attr(d.name, params[d.name])
        trial.set_user_attr("seeds", list(self.seeds))
        trial.set_user_attr("provenance", collect_provenance().to_dict())
        if self.worker:
            trial.set_user_attr("worker", self.worker)
        per_seed: list[SeedResult] = []
        curves: list[SeedCurve] = []
        start = time.perf_counter()
        try:
            config = self.config_for(params, self.seeds[0])
            described = {k: v for k, v in config.to_dict().items() if k != "seed"}
            trial.set_user_attr("config", described)
            start -= self._carry_over(trial, described, per_seed, curves)
            self._record(trial, per_seed, curves, start)  # a retried trial starts from what it keeps
            for i, seed in enumerate(self.seeds):
                if i < len(per_seed):
                    continue
                result = self._run_seed(trial, replace(config, seed=seed), i)
                per_seed.append(seed_result(result, self.budget, self.shortfall))
                curves.append(seed_curve(result))
                self._record(trial, per_seed, curves, start)
            trial.set_user_attr(IN_FLIGHT_ATTR, None)
        except optuna.TrialPruned:
            self._record(trial, per_seed, curves, start)
            raise
        except Exception as exc:
            trial.set_user_attr("failure", f"{type(exc).__name__}: {exc}")
            raise
        except KeyboardInterrupt:
            trial.set_user_attr("failure", "interrupted (SIGINT/SIGTERM): the worker stopped")
            raise
        return statistics.fmean(float(s.value) for s in per_seed if s.value is not None)

    def _carry_over(self, trial: optuna.Trial, config: dict[str, Any], per_seed: list[SeedResult],
                    curves: list[SeedCurve]) -> float:
        """Fill ``per_seed`` and ``curves`` with the seeds a failed run of this trial finished
        (:data:`RESUMED_ATTR`), in the study's seed order and only under the same configuration;
        returns the compute time they took."""
        carried = trial.user_attrs.get(RESUMED_ATTR)
        if not isinstance(carried, dict):
            return 0.0
        if json.loads(json.dumps(config)) != carried.get("config"):
            log.warning("trial %d: the seeds of trial %s ran another configuration; running all seeds again",
                        trial.number, carried.get("from_trial"))
            return 0.0
        by_seed = {int(s["seed"]): (SeedResult.from_dict(s), SeedCurve.from_dict(c))
                   for s, c in zip(carried.get("per_seed", []), carried.get("curves", []))}
        for seed in self.seeds:
            if seed not in by_seed:
                break
            per_seed.append(by_seed[seed][0])
            curves.append(by_seed[seed][1])
        if per_seed:
            kept = {f"seed{s.seed}/" for s in per_seed}
            artifacts = {k: v for k, v in dict(carried.get("artifacts", {})).items()
                         if any(k.startswith(p) for p in kept)}
            if artifacts:
                trial.set_user_attr("artifacts", artifacts)
            log.info("trial %d keeps seed(s) %s of trial %s", trial.number, ", ".join(str(s.seed) for s in per_seed),
                     carried.get("from_trial"))
            return float(carried.get("wall_seconds", 0.0))
        return 0.0

    def _run_seed(self, trial: optuna.Trial, config: PipelineConfig, index: int) -> PipelineResult:
        target = config.task.target_return
        assert target is not None  # PipelineConfig checks it

        last_line = [time.monotonic()]

        def in_flight(steps: int, mean_return: float | None) -> None:
            trial.set_user_attr(IN_FLIGHT_ATTR, {"seed": config.seed, "steps": steps, "return": mean_return,
                                                 "at": time.time()})

        in_flight(0, None)

        def report(steps: int, mean_return: float) -> None:
            if time.monotonic() - last_line[0] >= PROGRESS_EVERY:
                last_line[0] = time.monotonic()
                in_flight(int(steps), float(mean_return))
                progress_log.info("trial %d seed %d: %s steps of %s, return %.5g (G_tar %.5g)", trial.number,
                                  config.seed, f"{steps:,}", f"{self.budget:,}", mean_return, target)
            step = trial_step(index, steps, self.budget)
            trial.report(target - mean_return, step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned at seed {config.seed}, {steps} steps, return {mean_return:.4g}")

        with tempfile.TemporaryDirectory(prefix="acpstudy-trial-") as tmp:
            out = Path(tmp)
            try:
                result = run_pipeline(
                    config,
                    cache_dir=self.cache_dir,
                    expert=self.expert,
                    demonstrations=self.demonstrations,
                    reporter=report,
                    progress=self.progress,
                    output_dir=out if self.upload is not None else None,
                    checkpoints=self.checkpoints,
                    checkpoint_every=self.checkpoint_every,
                )
            except optuna.TrialPruned:
                if self.checkpoints is not None:  # a pruned seed is never resumed
                    seed_checkpointing(config, self.checkpoints).remove()
                raise
            if self.upload is not None:
                self._upload_outputs(trial, out, config.seed)
        return result

    def _upload_outputs(self, trial: optuna.Trial, out: Path, seed: int) -> None:
        assert self.upload is not None
        ids = dict(trial.user_attrs.get("artifacts", {}))
        for name in ("model.zip", "vecnormalize.pkl", "demonstrations.npz"):
            path = out / name
            if path.is_file():
                renamed = path.with_name(f"seed{seed}-{name}")
                path.rename(renamed)
                ids[f"seed{seed}/{name}"] = self.upload(trial, renamed)
        trial.set_user_attr("artifacts", ids)

    def _record(
        self, trial: optuna.Trial, per_seed: list[SeedResult], curves: list[SeedCurve], start: float
    ) -> None:
        """Per-seed breakdown and summary as user attributes (after every seed, so partial
        results survive pruning and failures)."""
        record = TrialRecord(tuple(per_seed), tuple(curves), time.perf_counter() - start, value_rule(self.shortfall))
        for key, value in record.user_attrs().items():
            trial.set_user_attr(key, value)
