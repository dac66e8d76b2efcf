"""Studies: specs stored in the study, workers, local multi-process runs, status.

The names are imported on first use (PEP 562): ``study status`` needs only :mod:`.status`, not
the pipelines behind the workers (torch, Stable-Baselines3).
"""

from .._lazy import lazy_names

_LAZY = {
    "StudyStatus": "status",
    "list_studies": "status",
    "study_status": "status",
    "WorkerReport": "worker",
    "create_study": "service",
    "ensure_expert": "artifacts",
    "load_spec": "service",
    "load_study": "service",
    "run_worker": "worker",
    "run_workers": "spawn",
    "worker_command": "spawn",
    "PRUNERS": "spec",
    "SAMPLERS": "spec",
    "StudySpec": "spec",
    "make_pruner": "spec",
    "make_sampler": "spec",
    "SPEC_ATTR": "names",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_names(__name__, _LAZY, globals())
