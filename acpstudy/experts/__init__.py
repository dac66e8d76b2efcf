"""Experts: trained with the zoo's recipe until they score inside a window below G_tar.

The paper (Evaluation, Sec. A) trains each expert with the RL Baselines3 Zoo's recommended
algorithm and hyperparameters and stops it at ``c · G_tar`` (c = 0.65), so that fine-tuning has room
to improve. Here an expert must land in ``[c, c + w]`` of the normalised return, confirmed on 100
fresh episodes (:mod:`.targets`, :mod:`.training`); off-policy experts train on SBX (:mod:`.recipe`);
an expert is stored as its deterministic actor (:mod:`.actor`); the repository ships a bank of
them and the cache keeps the rest (:mod:`.store`).

The names below load their modules on first use: ``acpstudy study status`` and ``export``
register the ``experts`` command without importing torch, SB3 or JAX.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # what the lazy names are, for type checkers
    from .actor import ActorNet, actor_from_model
    from .loading import load_expert
    from .recipe import Recipe, default_backend
    from .record import Expert, ExpertConfig, ExpertInfo
    from .store import bank_dir, expert_fingerprint, get_expert, shipped_expert, train_expert
    from .targets import ExpertWindow, centre_return, expert_target, expert_window, random_return, trivial_return

_WHERE = {
    "ActorNet": "actor",
    "actor_from_model": "actor",
    "Recipe": "recipe",
    "default_backend": "recipe",
    "load_expert": "loading",
    "Expert": "record",
    "ExpertConfig": "record",
    "ExpertInfo": "record",
    "bank_dir": "store",
    "expert_fingerprint": "store",
    "get_expert": "store",
    "shipped_expert": "store",
    "train_expert": "store",
    "ExpertWindow": "targets",
    "centre_return": "targets",
    "expert_target": "targets",
    "expert_window": "targets",
    "random_return": "targets",
    "trivial_return": "targets",
}

__all__ = [
    "ActorNet",
    "Expert",
    "ExpertConfig",
    "ExpertInfo",
    "ExpertWindow",
    "Recipe",
    "actor_from_model",
    "bank_dir",
    "centre_return",
    "default_backend",
    "expert_fingerprint",
    "expert_target",
    "expert_window",
    "get_expert",
    "load_expert",
    "random_return",
    "shipped_expert",
    "train_expert",
    "trivial_return",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
