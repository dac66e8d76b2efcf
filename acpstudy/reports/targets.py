"""One G_tar per task row: studies that ran to another target than the task's current one stay out."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .collect import StudyInfo

__all__ = ["one_target_per_task"]


def one_target_per_task(specs: dict[str, StudyInfo], problems: list[str]) -> dict[str, StudyInfo]:
    """A task's row compares its methods at one G_tar. Where the task's studies ran to different
    targets (a target the registry has changed since, say), those at the task's current G_tar
    (``acpstudy tasks``) stay and each other one is left out and named."""
    from ..tasks import registry

    by_task: dict[str, list[str]] = {}
    for name, spec in specs.items():
        by_task.setdefault(spec.task, []).append(name)
    keep = dict(specs)
    for task, names in sorted(by_task.items()):
        targets = {specs[n].target for n in names}
        if len(targets) <= 1:
            continue
        known = registry().get(task)
        current = None if known is None else known.target_return
        if current is None or not any(_same_target(specs[n].target, current) for n in names):
            shown = ", ".join(sorted(f"{t:g}" for t in targets if t is not None))
            problems.append(f"{task}: its studies ran to different G_tar ({shown}); its row mixes them")
            continue
        for n in sorted(names):
            target = specs[n].target
            if not _same_target(target, current):
                del keep[n]
                shown = "none" if target is None else f"{target:g}"
                problems.append(f"study {n}: ran to G_tar {shown}, not {task}'s current {current:g}; "
                                "left out of the tables")
    return keep


def _same_target(a: float | None, b: float) -> bool:
    return a is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)
