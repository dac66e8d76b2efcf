"""Studies: specs stored in the study, workers, local multi-process runs, status."""

from .service import (
    StudyStatus,
    WorkerReport,
    create_study,
    ensure_expert,
    list_studies,
    load_spec,
    load_study,
    run_worker,
    run_workers,
    study_status,
    worker_command,
)
from .spec import PRUNERS, SAMPLERS, SPEC_ATTR, StudySpec, make_pruner, make_sampler

__all__ = [
    "PRUNERS",
    "SAMPLERS",
    "SPEC_ATTR",
    "StudySpec",
    "StudyStatus",
    "WorkerReport",
    "create_study",
    "ensure_expert",
    "list_studies",
    "load_spec",
    "load_study",
    "make_pruner",
    "make_sampler",
    "run_worker",
    "run_workers",
    "study_status",
    "worker_command",
]
