"""Where a result came from: package versions, the git revision, the machine."""

from __future__ import annotations

import functools
import platform
import subprocess
import sys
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
    #: the CPU and the instruction set torch dispatches to. Trained weights can differ between
    #: machines at the same revision, versions, threads and seeds: InvertedDoublePendulum's ACP
    #: seed 0 BC policy scored 6,062 on 2026-12-15 and 6,792 on 2026-12-17, both at 06444de (the
    #: first machine's CPU was not recorded; since then it is)
    cpu: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def collect_provenance() -> Provenance:
    return Provenance(
        versions=dict(package_versions()),
        git_revision=git_revision(),
        host=platform.node(),
        platform=platform.platform(),
        torch_threads=training_threads(),
        cpu=cpu_description(),
    )


def cpu_description() -> str:
    """``"<model name> (torch AVX2)"``: /proc/cpuinfo's model and, if torch is loaded, the CPU
    capability its kernels use; the platform's processor string elsewhere."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    model = model or platform.processor() or platform.machine()
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            return f"{model} (torch {torch.backends.cpu.get_cpu_capability()})"
        except AttributeError:  # pragma: no cover - torch < 2.1
            pass
    return model
