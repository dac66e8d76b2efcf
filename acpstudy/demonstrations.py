"""``D_exp``: the expert's demonstrations (the paper's Problem Formulation).

``n_exp`` steps of the expert acting deterministically, whole episodes back to back, each step
``(s_t, a_t, r_{t+1})`` with its termination and truncation flags; the last episode is cut by the
step budget and marked truncated. Observations are stored raw (unnormalised) and flattened for
goal-conditioned tasks, as PPO sees them.
"""

from __future__ import annotations

import os

from .config import check_positive_int
from .data import Trajectories
from .experts import Expert
from .streams import DemonstrationStream, take
from .tasks import TaskSpec

__all__ = ["collect_demonstrations", "load_demonstrations"]


def load_demonstrations(source: str | os.PathLike[str], task: TaskSpec) -> Trajectories:
    """Demonstrations a user brings: an acpstudy ``.npz`` file, or ``minari:DATASET_ID`` (local)."""
    from .data import load_trajectories
    from .minari_datasets import is_minari, load_minari

    return load_minari(str(source), task) if is_minari(source) else load_trajectories(source)


def collect_demonstrations(expert: Expert, task: TaskSpec, n_steps: int, *, seed: int) -> Trajectories:
    """Exactly ``n_steps`` steps of ``expert`` on ``task``, the environment seeded with ``seed``."""
    check_positive_int("n_exp", n_steps)
    return take(DemonstrationStream(expert, task, seed=seed), n_steps)
