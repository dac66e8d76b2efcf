"""Training an expert until it lands inside its window, resumably.

One ``model.learn`` call runs the zoo's recipe; a callback evaluates the current deterministic
actor at the start of a rollout (after the previous update, before new data), which is the one
point where SB3 and SBX models hold no half-done work:

* below the window: keep an in-memory snapshot to come back to, and now and then a disk snapshot
  to resume from; evaluate every update (PPO) or every 1,000 steps (off-policy) once the return
  is within 0.2 of the window, coarser before (every 4th update; every 2,000 steps);
* in the window on the quick evaluation (30 episodes), or within one standard error of it
  (noisy tasks: Ant's 30-episode mean has an error of 110 against a window 34 wide): confirm on
  ``final_episodes`` (100) fresh episodes, pooled with 100 more while the pooled mean is outside
  the window but within two standard errors of it, up to ``confirm_max`` episodes
  (:func:`.targets.confirm`); pooled mean in the window: a holdout of ``holdout_episodes`` (400)
  more, a fixed count from a seed stream of their own (:func:`.recheck.score_fresh`), and unless
  the 95% interval of its mean lies wholly outside the window, stop: that actor is the expert
  (below: train on; above: as a jump past);
* above it (the confirmation's pooled mean; a quick evaluation more than a standard error above,
  or above at all within ``eval_near`` steps of the last confirmation): step back to
  the last snapshot below and go on with evaluations twice as dense (the random streams are not
  restored, so the path differs). Each jump past is recorded.

A stop (SIGINT, SIGTERM) of a run with snapshots finishes the current environment step, writes a
disk snapshot there (a PPO expert's half-collected rollout is dropped) and raises
KeyboardInterrupt; the same command resumes from it, so a stop loses nothing but that rollout.
An off-policy snapshot without its replay buffer (one committed without it) resumes by collecting
the recipe's ``learning_starts`` steps with the trained policy, without updates or evaluations,
before it updates again.

If the budget (path steps) runs out, or three budgets of steps are spent, without an actor in
the window, :class:`~acpstudy.errors.ExpertError` says so with the returns seen: a too-good (or
too-weak) expert is never handed to the pipelines.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from ..envs import make_vec_env
from ..errors import ExpertError
from ..evaluation import Evaluation, VectorEvaluator
from ..seeding import stage_seed
from ..tasks import TaskSpec
from .actor import ActorNet, actor_from_model
from .recheck import score_fresh
from .recipe import Recipe, algorithm_class
from .snapshots import MemorySnapshot, load_snapshot_buffer, read_disk_snapshot, write_disk_snapshot
from .targets import ExpertWindow, SearchSettings, confirm, near_window

__all__ = ["SearchSettings", "TrainingOutcome", "train_in_window"]

log = logging.getLogger(__name__)


@dataclass
class TrainingOutcome:
    actor: ActorNet
    final: Evaluation
    history: list[dict[str, Any]]
    steps: int  #: training steps of the kept path
    spent: int  #: all training steps, discarded paths included
    overshoots: int
    resumed_from: list[int]
    wall_seconds: float
    model: Any = field(repr=False, default=None)
    vec_normalize: Any = field(repr=False, default=None)
    holdout: dict[str, Any] | None = None  #: the accepted actor on the holdout episodes (:func:`.score_fresh`)


class _WindowSearch(BaseCallback):
    def __init__(self, run: _Run) -> None:
        super().__init__()
        self.run = run

    def _on_rollout_start(self) -> None:
        self.run.checkpoint()

    def _on_step(self) -> bool:
        return self.run.after_step()


class _Run:
    """The state of one expert search; everything in ``state`` survives a resume."""

    def __init__(self, task: TaskSpec, recipe: Recipe, window: ExpertWindow, settings: SearchSettings, *,
                 seed: int, snapshot_dir: Path | None, progress: Callable[[str], None] | None,
                 fingerprint: str) -> None:
        self.task, self.recipe, self.window, self.settings = task, recipe, window, settings
        self.seed, self.snapshot_dir, self.progress, self.fingerprint = seed, snapshot_dir, progress, fingerprint
        goal = task.goal_conditioned
        self.quick = VectorEvaluator(task.env_id, n_episodes=settings.eval_episodes,
                                     seed=stage_seed(seed, "expert-eval"), flatten=not goal)
        self.final_ev = VectorEvaluator(task.env_id, n_episodes=settings.final_episodes,
                                        seed=stage_seed(seed, "expert-final"), flatten=not goal)
        self.state: dict[str, Any] = {"steps": 0, "spent": 0, "next_eval": settings.eval_every, "refine": 0,
                                      "overshoots": 0, "history": [], "resumed_from": [], "wall": 0.0,
                                      "fingerprint": fingerprint}
        self.model: Any = None
        self.vec_normalize: Any = None
        self.last_below: MemorySnapshot | None = None
        self.accepted: tuple[ActorNet, Evaluation] | None = None
        self.holdout: dict[str, Any] | None = None
        self.stop_reason = ""
        self._t0 = time.perf_counter()
        self.wall_before = 0.0
        self._last_disk = (0, time.perf_counter())
        self.stop_signal = ""  #: set by SIGINT/SIGTERM: stop after this step and write a snapshot
        self._refill_until = 0  #: a resume without its replay buffer collects up to here before updating
        self._gradient_steps = 0

    # -- building --------------------------------------------------------------------------

    def build(self) -> None:
        recipe, task = self.recipe, self.task
        seed = stage_seed(self.seed, "expert")
        venv: Any = make_vec_env(task.env_id, n_envs=recipe.n_envs, seed=seed, flatten=not task.goal_conditioned)
        cls = algorithm_class(recipe.algo, recipe.backend)
        saved = read_disk_snapshot(self.snapshot_dir) if self.snapshot_dir is not None else None
        if saved is not None:
            self._resume(saved, venv, cls)
            return
        if recipe.norm_obs or recipe.norm_reward:
            venv = self.vec_normalize = VecNormalize(venv, norm_obs=recipe.norm_obs, norm_reward=recipe.norm_reward,
                                                     gamma=float(recipe.kwargs.get("gamma", 0.99)))
        try:
            self.model = cls(recipe.policy, venv, seed=seed, verbose=0, device="cpu", **recipe.build_kwargs(task))
        except TypeError as exc:
            raise ExpertError(f"{recipe.source}: {cls.__name__} rejects these hyperparameters: {exc}") from None

    def _resume(self, saved: dict[str, Any], venv: Any, cls: Any) -> None:
        directory = self.snapshot_dir
        assert directory is not None
        if saved.get("fingerprint") != self.fingerprint:
            raise ExpertError(
                f"expert snapshot {str(directory)!r} is of another recipe or window "
                f"({saved.get('fingerprint')} vs {self.fingerprint}); delete it to train from scratch"
            )
        try:
            if (directory / "vecnormalize.pkl").is_file():
                venv = self.vec_normalize = VecNormalize.load(str(directory / "vecnormalize.pkl"), venv)
                self.vec_normalize.training = True
            custom = {"action_noise": self.recipe.build_kwargs(self.task).get("action_noise")}
            self.model = cls.load(directory / "model.zip", env=venv, device="cpu", custom_objects=custom)
            buffer: Any = getattr(self.model, "replay_buffer", None)
            kind = "none" if buffer is None else load_snapshot_buffer(buffer, directory)
            if buffer is not None and kind == "none":  # a snapshot committed without its buffer: refill
                self._refill_with_policy()
        except ExpertError:
            raise
        except Exception as exc:  # noqa: BLE001 - any damage to the files: one clear error
            raise ExpertError(
                f"expert snapshot {str(directory)!r} is unreadable ({type(exc).__name__}: {exc}); "
                "delete it to train from scratch"
            ) from None
        self.model._last_obs = None  # the environments are new: reset them
        self.state = saved
        # fresh episodes after a resume too: the evaluators' seeds follow their call count
        history, batch = saved["history"], self.settings.final_episodes
        self.quick.calls = len(history)
        self.final_ev.calls = sum(-(-h.get("confirm_episodes", batch) // batch) for h in history if "confirm" in h)
        self.wall_before = float(saved.get("wall", 0.0))
        self.state["resumed_from"].append(int(self.model.num_timesteps))
        if kind == "tail":  # recorded: this resume was not exact
            self.state.setdefault("tail_resumes", []).append([int(self.model.num_timesteps), int(buffer.pos)])
        self._last_disk = (int(self.model.num_timesteps), time.perf_counter())
        tail = f" with the newest {buffer.pos:,} transitions of its buffer" if kind == "tail" else ""
        self._say(f"resumed from the snapshot at step {self.model.num_timesteps:,}{tail}")

    def _refill_with_policy(self) -> None:
        """Collect the recipe's ``learning_starts`` steps with the trained policy (its exploration
        included) before updating again.

        Raising ``learning_starts`` instead, as until 2026-12-17, refilled with uniformly random
        actions: Ant's SAC policy (mean return 1,140) fell to 300 within 1,000 updates on them.
        Zero gradient steps is SB3's own switch for collecting without updates; ``learning_starts``
        is set back to the recipe's (a snapshot of that time saved the raised value)."""
        default = inspect.signature(type(self.model).__init__).parameters["learning_starts"].default
        steps = self.model.learning_starts = int(self.recipe.kwargs.get("learning_starts", default))
        self._gradient_steps, self.model.gradient_steps = self.model.gradient_steps, 0
        self._refill_until = int(self.model.num_timesteps) + steps
        log.warning("%s: resuming without a replay buffer; collecting %d steps with the policy before updates",
                    self.task.env_id, steps)

    def _end_refill(self) -> None:
        if self._refill_until and self.model.num_timesteps >= self._refill_until:
            self.model.gradient_steps, self._refill_until = self._gradient_steps, 0

    def _write_disk(self, steps: int) -> None:
        """A disk snapshot at ``steps``, of the model as its recipe built it (not mid-refill)."""
        assert self.snapshot_dir is not None
        self.state["steps"], self.state["wall"] = steps, self.wall()
        if not self._refill_until:  # (PPO has no gradient steps; only a refill changes them)
            write_disk_snapshot(self.snapshot_dir, self.model, self.vec_normalize, self.state)
            return
        self.model.gradient_steps = self._gradient_steps
        try:
            write_disk_snapshot(self.snapshot_dir, self.model, self.vec_normalize, self.state)
        finally:
            self.model.gradient_steps = 0

    # -- the search ------------------------------------------------------------------------

    def _say(self, message: str) -> None:
        if self.progress is not None:
            self.progress(message)
        else:
            log.info("expert %s: %s", self.task.env_id, message)

    def after_step(self) -> bool:
        self.state["spent"] += self.model.n_envs
        self._end_refill()
        if self.accepted is not None or self.stop_signal:
            return False
        if self.state["spent"] >= self.settings.spend_factor * self.recipe.budget:
            self.stop_reason = f"spent {self.state['spent']:,} steps ({self.settings.spend_factor:g} budgets)"
            return False
        return True

    def checkpoint(self) -> None:
        model, st, s = self.model, self.state, self.settings
        steps = int(model.num_timesteps)
        if self.last_below is None:
            self.last_below = MemorySnapshot.take(model, self.vec_normalize)
        if steps < st["next_eval"] or self.accepted is not None or self._refill_until:
            return  # (refilling the buffer: the policy has not changed since the last evaluation)
        actor = actor_from_model(model, self.vec_normalize)
        quick = self.quick.evaluate(actor)
        where = self.window.position(quick.mean)
        entry = {"step": steps, "spent": st["spent"], "return": round(quick.mean, 4), "where": where}
        # a quick evaluation near but outside the window confirms at most once per eval_near steps
        if where == "in" or (near_window(quick, self.window) and steps >= st.get("next_confirm", 0)):
            final = confirm(lambda: self.final_ev.evaluate(actor), self.window, max_episodes=s.confirm_max)
            where = self.window.position(final.mean)
            entry.update(confirm=round(final.mean, 4), confirm_std=round(final.std, 4),
                         confirm_episodes=len(final.returns), where=where)
            st["next_confirm"] = steps + s.eval_near
            if where == "in" and s.holdout_episodes:
                self.holdout = self._holdout(actor)
                entry.update(holdout=round(self.holdout["return"], 4), holdout_se=round(self.holdout["se"], 4),
                             holdout_episodes=self.holdout["episodes"], where=self.holdout["interval"])
                where = self.holdout["interval"]  # "in" unless its 95% interval lies wholly outside
            if where == "in":
                self.accepted = (actor, final)
                st["steps"] = steps
        st["history"].append(entry)
        x = self.window.normalise(quick.mean)
        confirmed = ""
        if "confirm" in entry:
            confirmed = f"; {entry['confirm_episodes']} fresh episodes: {entry['confirm']:.4g}"
            if "holdout" in entry:
                h = entry
                confirmed += f"; {h['holdout_episodes']} holdout: {h['holdout']:.4g} ± {h['holdout_se']:.3g}"
        self._say(f"step {steps:,}: return {quick.mean:.4g} (normalised {x:.3f}; window {self.window.low:.4g}"
                  f"..{self.window.high:.4g}{confirmed}) {where}" + (" - accepted" if self.accepted else ""))
        if self.accepted is not None:
            return
        if where == "above":
            st["overshoots"] += 1
            st["refine"] += 1
            self.last_below.restore(model, self.vec_normalize)
            steps = int(model.num_timesteps)
            self._say(f"jumped past the window: back to step {steps:,}, evaluating more densely")
        else:
            self.last_below = MemorySnapshot.take(model, self.vec_normalize)
            self._maybe_write_disk(steps)
        interval = s.eval_near if x >= self.window.fraction - s.near or where == "above" else s.eval_every
        interval = max(s.eval_min, interval >> st["refine"])
        st["steps"], st["next_eval"] = steps, steps + interval

    def _holdout(self, actor: Any) -> dict[str, Any]:
        """A confirmed actor on ``holdout_episodes`` more episodes of a stream of their own (:mod:`.recheck`)."""
        k = sum(1 for h in self.state["history"] if "holdout" in h)
        return score_fresh(actor, self.task.env_id, self.window.to_dict(), episodes=self.settings.holdout_episodes,
                           batch=self.settings.final_episodes, seed=stage_seed(self.seed, f"expert-holdout-{k}"),
                           flatten=not self.task.goal_conditioned)

    def _maybe_write_disk(self, steps: int) -> None:
        if self.snapshot_dir is None:
            return
        last_steps, last_time = self._last_disk
        if steps - last_steps < self.settings.snapshot_every and \
                time.perf_counter() - last_time < self.settings.snapshot_seconds:
            return
        self._write_disk(steps)
        self._last_disk = (steps, time.perf_counter())
        self._say(f"snapshot written at step {steps:,}")

    def write_stop_snapshot(self) -> None:
        """The snapshot of a stopped run, at the step it stopped (not at its last evaluation)."""
        steps = int(self.model.num_timesteps)
        self._write_disk(steps)
        self._say(f"stopped by {self.stop_signal}: snapshot written at step {steps:,}; the same command resumes")

    def wall(self) -> float:
        """Wall time of the search so far, over all resumed runs."""
        return self.wall_before + time.perf_counter() - self._t0

    def close(self) -> None:
        self.quick.close()
        self.final_ev.close()


@contextlib.contextmanager
def _stops_write_a_snapshot(run: _Run) -> Iterator[None]:
    """SIGINT/SIGTERM during a training with snapshots: finish the current step, write a snapshot
    there, then stop (KeyboardInterrupt), instead of losing the steps since the last periodic
    snapshot (up to ``snapshot_seconds``). A second signal stops at once."""
    if run.snapshot_dir is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        if run.stop_signal:
            raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")
        run.stop_signal = signal.Signals(signum).name
        log.warning("expert %s: %s: writing a snapshot after this step", run.task.env_id, run.stop_signal)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def train_in_window(
    task: TaskSpec,
    recipe: Recipe,
    window: ExpertWindow,
    settings: SearchSettings,
    *,
    seed: int,
    fingerprint: str,
    snapshot_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> TrainingOutcome:
    """Train ``recipe`` on ``task`` until an actor scores inside ``window`` (see the module doc)."""
    run = _Run(task, recipe, window, settings, seed=seed, snapshot_dir=snapshot_dir, progress=progress,
               fingerprint=fingerprint)
    try:
        with _stops_write_a_snapshot(run):
            run.build()
            remaining = recipe.budget - int(run.model.num_timesteps)
            if remaining > 0:
                run.model.learn(total_timesteps=remaining, callback=_WindowSearch(run), reset_num_timesteps=False)
            if run.stop_signal and run.accepted is None:
                run.write_stop_snapshot()
                raise KeyboardInterrupt(f"signal {run.stop_signal}")
    finally:
        run.close()
    st = run.state
    if run.accepted is None:
        seen = [h["return"] for h in st["history"]]
        shown = ", ".join(f"{r:.4g}" for r in seen[-10:]) or "none"
        reason = run.stop_reason or f"the budget of {recipe.budget:,} steps ran out"
        best = f"; best {max(seen):.4g}" if seen else ""
        raise ExpertError(
            f"no {recipe.algo} expert of {task.env_id} landed in the window [{window.low:.4g}, {window.high:.4g}] "
            f"({reason}; {len(seen)} evaluations, {st['overshoots']} jumps past it{best}; last returns: {shown})"
        )
    actor, final = run.accepted
    if math.isnan(final.mean):  # pragma: no cover - defensive
        raise ExpertError(f"the {task.env_id} expert's final evaluation is not a number")
    return TrainingOutcome(
        actor=actor, final=final, history=st["history"], steps=int(st["steps"]), spent=int(st["spent"]),
        overshoots=int(st["overshoots"]), resumed_from=list(st["resumed_from"]), wall_seconds=run.wall(),
        model=run.model, vec_normalize=run.vec_normalize, holdout=run.holdout,
    )
