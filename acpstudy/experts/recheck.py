"""Rechecking a shipped expert on episodes its training never saw.

A training accepts the first snapshot whose confirmation (100-400 fresh episodes) lands in the
window. Where the window is narrow against the spread of the episodes' returns (Ant: 34 wide,
episodes' std 757, so a 200-episode mean has a standard error of 54), that first landing is partly
luck: among many snapshots scored with noise, the one accepted is the one whose noise pushed it
in, and its recorded mean is biased toward the window (the winner's curse). A recheck scores the
accepted actor once more, on ``episodes`` episodes from a seed stream of its own, and stores what
it finds in the expert's record (``recheck`` in ``meta.json``): the mean, its standard error, a
95% interval of the normalised return, and whether the new mean lies in the window. The actor
file is not touched, so the expert's sha256 and the studies that used it stay valid.

Training does the same before it accepts (its ``holdout``, :func:`score_fresh`): a confirmation
in the window is scored once more on 400 episodes from a stream of their own, of a fixed count
(the confirmation stops pooling as soon as its mean is in, which favours landing), and an actor
whose 95% interval there lies wholly outside the window is not accepted.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ExpertError
from ..fileio import replacing
from .record import META_FILE

__all__ = ["recheck_expert", "score_fresh"]


def score_fresh(act: Callable[..., Any], env_id: str, window: dict[str, float], *, episodes: int, batch: int,
                seed: int, flatten: bool, progress: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """``act`` scored on ``episodes`` fresh deterministic episodes (``batch`` at a time) against
    ``window`` (``baseline``, ``target``, ``low``, ``high``): mean, standard error, the normalised
    return with a 95% interval, whether the mean lies in the window and where the interval lies
    (``interval``: "in" when it overlaps the window, else "below" or "above")."""
    from ..evaluation import VectorEvaluator
    from ..provenance import git_revision

    returns: list[float] = []
    started = time.perf_counter()
    with VectorEvaluator(env_id, n_episodes=min(batch, episodes), seed=seed, flatten=flatten) as evaluator:
        while len(returns) < episodes:
            returns.extend(evaluator.evaluate(act).returns)
            if progress is not None:
                progress(min(len(returns), episodes), float(np.mean(returns)))
    r = np.asarray(returns[:episodes])
    mean, se = float(r.mean()), float(r.std(ddof=1) / math.sqrt(len(r)))
    span = window["target"] - window["baseline"]
    norm = (mean - window["baseline"]) / span
    lo, hi = mean - 1.96 * se, mean + 1.96 * se
    return {
        "episodes": len(r), "seed": seed, "return": mean, "std": float(r.std()), "se": se, "normalised": norm,
        "normalised_se": se / span, "normalised_95": [norm - 1.96 * se / span, norm + 1.96 * se / span],
        "in_window": bool(window["low"] <= mean <= window["high"]),
        "interval": "below" if hi < window["low"] else "above" if lo > window["high"] else "in",
        "seconds": round(time.perf_counter() - started, 1), "git_revision": git_revision(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def recheck_expert(env_id: str, bank: Path, *, episodes: int = 400, batch: int = 50, seed: int | None = None,
                   progress: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """Score the bank's expert for ``env_id`` on ``episodes`` fresh deterministic episodes (``batch``
    at a time), store the result as ``recheck`` in its record, and return it."""
    from ..seeding import stage_seed
    from ..tasks import get_task
    from .loading import load_expert
    from .record import ACTOR_FILE, check_hash

    if episodes < 2 or batch < 1:
        raise ExpertError(f"a recheck needs at least 2 episodes and a batch of 1, got {episodes} and {batch}")
    folder = bank / env_id
    meta_file = folder / META_FILE
    if not meta_file.is_file():
        raise ExpertError(f"no shipped expert for {env_id} in {str(bank)!r}: nothing to recheck")
    try:
        meta = json.loads(meta_file.read_text())
        window = {k: float(meta["window"][k]) for k in ("baseline", "target", "low", "high")}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ExpertError(f"the record {str(meta_file)!r} is corrupted ({exc.__class__.__name__}): "
                          "no window to recheck against") from None
    check_hash(folder / ACTOR_FILE, meta)
    expert = load_expert(folder / ACTOR_FILE, get_task(env_id, target_return=window["target"]))  # any task
    seed = stage_seed(int(meta.get("seed") or 0), "expert-recheck") if seed is None else seed
    result = score_fresh(expert.act, env_id, window, episodes=episodes, batch=batch, seed=seed, flatten=False,
                         progress=progress)
    with replacing(meta_file) as tmp:  # the record is replaced whole or not at all
        tmp.write_text(json.dumps({**meta, "recheck": result}, indent=1))
    return result
