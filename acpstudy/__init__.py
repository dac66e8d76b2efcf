"""acpstudy: Optuna studies of actor-critic pretraining for PPO.

The paper's four pipelines (NP, AP, PIRL, ACP) on Gymnasium tasks, each followed by
Stable-Baselines3 PPO fine-tuning until a target return, with every environment step counted.
"""

from .errors import AcpStudyError, ConfigError, DataError, ExpertError, StorageError, TaskError
from .pipelines import Method, PipelineConfig, PipelineResult, run_pipeline
from .tasks import PAPER_TASKS, TaskSpec, get_task

__version__ = "0.1.0"

__all__ = [
    "PAPER_TASKS",
    "AcpStudyError",
    "ConfigError",
    "DataError",
    "ExpertError",
    "Method",
    "PipelineConfig",
    "PipelineResult",
    "StorageError",
    "TaskError",
    "TaskSpec",
    "__version__",
    "get_task",
    "run_pipeline",
]
