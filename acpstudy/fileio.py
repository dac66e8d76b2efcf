"""Temporary files and folders for atomic writes, readable by other users once in place.

``tempfile`` makes files 0600 and folders 0700, and ``os.replace`` keeps those modes: a cache,
expert bank or checkpoint folder shared by the workers of several users would hold entries only
their writer can read. Everything written through here is rw-r--r-- (folders rwxr-xr-x).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["DIR_MODE", "FILE_MODE", "temp_dir", "temp_file"]

FILE_MODE = 0o644
DIR_MODE = 0o755


def temp_file(directory: Path, *, prefix: str, suffix: str = ".tmp") -> Path:
    """An empty temporary file in ``directory`` (to be ``os.replace``-d into place), mode 0644."""
    fd, name = tempfile.mkstemp(dir=directory, prefix=prefix, suffix=suffix)
    os.close(fd)
    os.chmod(name, FILE_MODE)
    return Path(name)


def temp_dir(directory: Path, *, prefix: str) -> Path:
    """An empty temporary folder in ``directory`` (to be ``os.replace``-d into place), mode 0755."""
    path = Path(tempfile.mkdtemp(dir=directory, prefix=prefix))
    os.chmod(path, DIR_MODE)
    return path
