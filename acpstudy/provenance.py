"""Where a result came from: package versions, the git revision, the machine."""

from __future__ import annotations

import functools
import platform
import subprocess
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from .seeding import training_threads

__all__ = ["Provenance", "collect_provenance", "git_revision", "package_versions"]

_PACKAGES = (
    "acpstudy",
    "stable-baselines3",
    "sb3-contrib",
    "rl_zoo3",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "torch",
    "numpy",
    "optuna",
)


@functools.cache
def package_versions() -> dict[str, str]:
    """Installed versions of the packages a result depends on ("missing" if absent)."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "missing"
    versions["python"] = platform.python_version()
    return versions


@functools.cache
def git_revision() -> str:
    """The git revision of the acpstudy checkout, with ``-dirty`` when it has local changes.

    ``"unknown"`` when acpstudy is not run from a git checkout (an installed wheel).
    """
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{rev}-dirty" if dirty else rev


@dataclass(frozen=True)
class Provenance:
    """Versions, git revision and host of one result."""

    versions: dict[str, str]
    git_revision: str
    host: str
    platform: str
    torch_threads: int = 1  #: threads of training runs (results depend on it)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def collect_provenance() -> Provenance:
    return Provenance(
        versions=dict(package_versions()),
        git_revision=git_revision(),
        host=platform.node(),
        platform=platform.platform(),
        torch_threads=training_threads(),
    )
