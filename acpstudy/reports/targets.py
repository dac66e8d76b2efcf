"""One G_tar per task row: studies that ran to another target than the task's current one stay out,
as do studies marked superseded."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .collect import StudyInfo

__all__ = ["one_target_per_task", "superseded"]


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


def superseded(summary: Any, problems: list[str]) -> bool:
    """Whether a study (an Optuna ``FrozenStudy``) is marked superseded (:data:`SUPERSEDED_ATTR`);
    if so, it is named in ``problems`` with the reason it was given."""
    from ..study.names import SUPERSEDED_ATTR

    reason = summary.user_attrs.get(SUPERSEDED_ATTR)
    if not reason:
        return False
    problems.append(f"study {summary.study_name}: superseded ({reason}); left out of the tables")
    return True


def _same_target(a: float | None, b: float) -> bool:
    return a is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)
