"""One G_tar and one expert per task row: studies that ran to another target than the task's
current one stay out, as do studies that learned from another expert than the bank's for the task
and studies marked superseded."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .collect import StudyInfo

__all__ = ["expert_identity", "one_expert_per_task", "one_target_per_task", "shipped_window", "superseded"]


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


def expert_identity(attrs: dict[str, Any]) -> str | None:
    """What a study's pretraining learned from, as a row compares it: its expert's algorithm and
    file (sha256), or its demonstrations' file; None for a study with neither (NP, or a study whose
    first worker has not built its expert yet)."""
    from ..study.names import DEMOS_ATTR, EXPERT_ATTR

    expert, demos = attrs.get(EXPERT_ATTR), attrs.get(DEMOS_ATTR)
    if isinstance(expert, dict) and isinstance(expert.get("info"), dict):
        info = expert["info"]
        return _expert_label(info.get("algo"), info.get("file_sha256") or expert.get("artifact_id"))
    if isinstance(demos, dict):
        return f"demonstrations {demos.get('source') or demos.get('file')}"
    return None


def _bank_identity(task: str) -> str | None:
    """:func:`expert_identity` of the bank's expert of ``task`` (``acpstudy experts``), if there is a
    bank (``$ACPSTUDY_EXPERT_BANK=none``: none) and it has one."""
    from ..errors import ExpertError
    from ..experts.bank import bank_entries

    try:
        info = next((e.info for e in bank_entries() if e.task == task), None)
    except ExpertError:
        return None
    return None if info is None else _expert_label(info.algo, info.file_sha256)


def _expert_label(algo: str | None, sha256: str | None) -> str:
    return f"{algo or '?'} expert {str(sha256 or '')[:12]}"


def one_expert_per_task(specs: dict[str, StudyInfo], problems: list[str]) -> dict[str, StudyInfo]:
    """A task's row compares its pretrained methods on one expert (the paper fixes n_exp for all of
    them). Where the task's studies learned from different experts (one run with ``--set
    expert.algo=ppo`` or ``--expert`` beside the default passes, say), those of the bank's expert
    for the task stay and each other one is left out and named; where none learned from the
    bank's, the row mixes them and says so."""
    by_task: dict[str, list[str]] = {}
    for name, spec in specs.items():
        if spec.expert is not None:
            by_task.setdefault(spec.task, []).append(name)
    keep = dict(specs)
    for task, names in sorted(by_task.items()):
        experts = sorted({str(specs[n].expert) for n in names})
        if len(experts) <= 1:
            continue
        shipped = _bank_identity(task)
        if shipped not in experts:
            problems.append(f"{task}: its studies learned from {len(experts)} experts ({'; '.join(experts)}); "
                            "its row mixes them")
            continue
        for n in sorted(names):
            if specs[n].expert != shipped:
                del keep[n]
                problems.append(f"study {n}: learned from the {specs[n].expert}, not {task}'s bank {shipped}; "
                                "left out of the tables")
    return keep


def shipped_window(task: str, target: float) -> dict[str, float] | None:
    """``baseline`` (R_trivial: the better of random and centre actions) and ``fraction`` (where
    the expert sits, of the way from it to G_tar) of the task's shipped expert window, from its
    bank record, where that window is for this G_tar; else None."""
    from ..errors import ExpertError
    from ..experts.store import bank_dir, read_meta

    bank = bank_dir()
    if bank is None or not (bank / task).is_dir():
        return None
    try:
        window = read_meta(bank / task).get("window") or {}
        base, of, fraction = float(window["baseline"]), float(window["target"]), float(window["fraction"])
    except (ExpertError, KeyError, TypeError, ValueError, AttributeError):
        return None
    if not math.isclose(of, target, rel_tol=1e-6) or math.isclose(of, base):
        return None
    return {"baseline": base, "fraction": fraction}
