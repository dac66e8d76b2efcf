"""Temporary files and folders for atomic writes, readable by other users once in place.

``tempfile`` makes files 0600 and folders 0700, and ``os.replace`` keeps those modes: a cache,
expert bank or checkpoint folder shared by the workers of several users would hold entries only
their writer can read. Everything written through here is rw-r--r-- (folders rwxr-xr-x).

:func:`replacing` is the one way a file is written in place here: the block writes a temporary
file beside the destination, which replaces it only if the block succeeds, so a reader (another
worker, the next session) sees the old file or the new one, never half of one, and a failed write
leaves no temporary file behind.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["DIR_MODE", "FILE_MODE", "replacing", "temp_dir", "temp_file"]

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


@contextmanager
def replacing(dest: Path, *, suffix: str = ".tmp", create: bool = True) -> Iterator[Path]:
    """A temporary path beside ``dest`` for the block to write; it replaces ``dest`` if the block succeeds.

    The destination's folder is created. ``suffix`` keeps an extension that a writer insists on
    (``np.savez`` appends ``.npz`` otherwise, matplotlib picks the format from it). ``create=False``
    hands over a name that does not exist yet, for writers that refuse an existing file (Optuna's
    ``download_artifact``). If the block raises, ``dest`` is untouched and the temporary file removed.
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_file(dest.parent, prefix=f".{dest.name}.", suffix=suffix)
    if not create:
        tmp.unlink()
    try:
        yield tmp
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)
