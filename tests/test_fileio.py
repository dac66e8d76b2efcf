"""Files written for a shared cache, bank or checkpoint folder are readable by other users."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from acpstudy.data import Trajectories
from acpstudy.fileio import temp_dir, temp_file


def test_temporaries_are_readable_by_others(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        assert temp_file(tmp_path, prefix=".f.").stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600
        assert temp_dir(tmp_path, prefix=".d.").stat().st_mode & 0o777 == 0o755  # not mkdtemp's 0700
    finally:
        os.umask(old)


def test_saved_demonstrations_are_readable_by_others(tmp_path: Path) -> None:
    n = 3
    demos = Trajectories(observations=np.zeros((n, 2), np.float32), actions=np.zeros((n, 1), np.float32),
                         rewards=np.zeros(n), terminated=np.array([False, False, True]),
                         truncated=np.zeros(n, bool), timesteps=np.arange(n), env_id="InvertedPendulum-v5",
                         source="test")
    path = demos.save(tmp_path / "demos.npz")
    assert path.stat().st_mode & 0o777 == 0o644
