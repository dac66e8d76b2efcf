"""What an expert is: its configuration (:class:`ExpertConfig`), its record (:class:`ExpertInfo`),
and the actor with the record (:class:`Expert`), stored as ``policy.npz`` and ``meta.json``."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import check_fraction, check_positive_int
from ..errors import ConfigError, ExpertError
from .actor import ActorNet
from .recipe import ALGORITHMS, BACKENDS

__all__ = ["ACTOR_FILE", "META_FILE", "Expert", "ExpertConfig", "ExpertInfo", "check_hash"]

ACTOR_FILE = "policy.npz"
META_FILE = "meta.json"


@dataclass(frozen=True)
class ExpertConfig:
    """How the expert is made: algorithm and backend (None: the task's), seed, window, budget."""

    algo: str | None = None
    backend: str | None = None  #: "sb3" or "sbx" (None: SBX for off-policy algorithms where installed)
    seed: int = 0
    fraction: float = 0.65  #: c: the window's lower edge, normalised
    window: float = 0.1  #: w: the window is [c, c + w], normalised
    budget: int | None = None  #: training steps at most (None: the zoo's n_timesteps)
    #: steps between evaluations far below the window (None: PPO max(update, 2048), off-policy 2000);
    #: near it every update / 1,000 steps, denser after a jump past it
    eval_every: int | None = None
    eval_episodes: int = 30  #: episodes of the quick evaluations during training
    final_episodes: int = 100  #: fresh episodes that must confirm the window
    snapshot_every: int | None = None  #: path steps between disk snapshots (None: budget/20 in 5k..25k)

    def __post_init__(self) -> None:
        if self.algo is not None and self.algo not in ALGORITHMS:
            raise ConfigError(f"expert algorithm must be one of {', '.join(ALGORITHMS)}, got {self.algo!r}")
        if self.backend is not None and self.backend not in BACKENDS:
            raise ConfigError(f"expert backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        check_positive_int("expert.seed", self.seed, minimum=0)
        check_fraction("expert.fraction (c)", self.fraction, high=1.0)
        if not (self.window > 0 and self.fraction + self.window <= 1.0):
            raise ConfigError(f"expert.window must be > 0 with c + window <= 1, got {self.window!r}")
        for name in ("budget", "eval_every", "snapshot_every"):
            if getattr(self, name) is not None:
                check_positive_int(f"expert.{name}", getattr(self, name))
        check_positive_int("expert.eval_episodes", self.eval_episodes)
        check_positive_int("expert.final_episodes", self.final_episodes)


@dataclass(frozen=True)
class ExpertInfo:
    """What is known of an expert: where it came from and what it achieved."""

    env_id: str
    algo: str
    source: str  #: "trained", "bank:<folder>" or "file:<path>"
    backend: str = ""
    seed: int | None = None
    target_return: float | None = None  #: G_exp, the window's lower edge
    window: dict[str, float] | None = None  #: ExpertWindow.to_dict()
    achieved_return: float | None = None  #: mean of the final evaluation (``final_episodes`` fresh episodes)
    achieved_std: float | None = None
    final_episodes: int | None = None
    normalised: float | None = None
    in_window: bool | None = None
    training_steps: int | None = None  #: steps of the kept path
    spent_steps: int | None = None  #: all training steps, paths stepped back from included
    overshoots: int | None = None
    resumed_from: list[int] = field(default_factory=list)
    reached: bool | None = None  #: in_window (kept for older records)
    wall_seconds: float | None = None
    hyperparams: str = ""  #: zoo source of the hyperparameters
    fingerprint: str = ""
    cache_key: str = ""
    file_sha256: str = ""
    history: list[dict[str, Any]] = field(default_factory=list)
    torch_threads: int | None = None
    versions: dict[str, str] = field(default_factory=dict)
    recheck: dict[str, Any] | None = None  #: a later score on episodes training never saw (:mod:`.recheck`)
    #: the accepted actor on the holdout episodes that decided its acceptance (since 2026-12-18)
    holdout: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExpertInfo:
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in data.items() if k in known})


class Expert:
    """An expert's deterministic actor and its record (and the trained model, when at hand)."""

    def __init__(self, actor: ActorNet, info: ExpertInfo, *, model: Any = None,
                 model_path: Path | None = None) -> None:
        self.actor = actor
        self.info = info
        self.model = model  #: the SB3/SBX model, if this process trained or loaded one
        self.model_path = model_path  #: the file it was loaded from or saved to, if any

    def act(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """Deterministic actions for a batch of raw observations."""
        return self.actor(obs)

    def save(self, directory: Path) -> Path:
        """``policy.npz`` and ``meta.json`` into ``directory``; returns the actor file."""
        directory.mkdir(parents=True, exist_ok=True)
        digest = self.actor.save(directory / ACTOR_FILE)
        self.info = ExpertInfo.from_dict({**self.info.to_dict(), "file_sha256": digest})
        (directory / META_FILE).write_text(json.dumps(self.info.to_dict(), indent=1))
        return directory / ACTOR_FILE


def check_hash(path: Path, meta: dict[str, Any]) -> None:
    """An expert file must be the one its record (``meta``) hashed: changed or damaged, it is refused."""
    want = meta.get("file_sha256")
    if want and hashlib.sha256(path.read_bytes()).hexdigest() != want:
        raise ExpertError(f"expert file {str(path)!r} does not match the sha256 of its record (changed or damaged)")
