"""Files written for a shared cache, bank or checkpoint folder are readable by other users, and
replaced whole or not at all."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from acpstudy.data import Trajectories
from acpstudy.fileio import replacing, temp_dir, temp_file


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


def test_replacing_keeps_the_old_file_when_the_write_fails(tmp_path: Path) -> None:
    dest = tmp_path / "record.json"
    dest.write_text("old")
    with pytest.raises(RuntimeError), replacing(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert dest.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["record.json"]  # no temporary left behind
    with replacing(dest) as tmp:
        tmp.write_text("new")
    assert dest.read_text() == "new" and dest.stat().st_mode & 0o777 == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["record.json"]


def test_replacing_without_creating_hands_over_a_fresh_name(tmp_path: Path) -> None:
    dest = tmp_path / "sub" / "artifact.bin"  # the folder is created
    with replacing(dest, create=False) as tmp:
        assert not tmp.exists() and tmp.parent == dest.parent
        tmp.write_bytes(b"x")
    assert dest.read_bytes() == b"x"
