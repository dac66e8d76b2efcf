"""The study service against a real PostgreSQL server, with concurrent worker processes.

The server's URL comes from ACPSTUDY_TEST_POSTGRES_URL (``.ci/run`` sets it to this machine's
``postgresql://postgres@127.0.0.1:5432/test``); without it these tests skip.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import uuid
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from acpstudy.storage import StorageOptions
from acpstudy.study import create_study, study_status, worker_command

URL = os.environ.get("ACPSTUDY_TEST_POSTGRES_URL")
pytestmark = [
    pytest.mark.postgres,
    pytest.mark.skipif(URL is None,
                       reason="ACPSTUDY_TEST_POSTGRES_URL is not set: no PostgreSQL server to test against"),
]


@pytest.fixture
def study_name():
    name = f"test-{uuid.uuid4().hex[:10]}"
    yield name
    with contextlib.suppress(KeyError):
        optuna.delete_study(study_name=name, storage=URL)


@pytest.mark.slow
@pytest.mark.integration
def test_three_workers_on_postgresql(study_name: str, quick_spec, cache_dir: Path, tmp_path: Path, ip_expert) -> None:
    assert URL is not None
    artifacts = str(tmp_path / "artifacts")
    create_study(study_name, quick_spec(), storage_url=URL, artifacts=artifacts, cache_dir=cache_dir)
    options = StorageOptions(heartbeat_interval=2, grace_period=10)
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1"}
    procs = [subprocess.Popen(worker_command(study_name, URL, n_trials=6, cache_dir=cache_dir, artifacts=artifacts,
                                             worker_index=i, options=options),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
             for i in range(3)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], outs
    study = optuna.load_study(study_name=study_name, storage=URL)
    states = [t.state for t in study.trials]
    assert states.count(TrialState.COMPLETE) == 6 and TrialState.RUNNING not in states
    assert len({t.user_attrs["worker"] for t in study.trials}) == 3  # every worker ran trials
    status = study_status(study_name, URL)
    assert status.counts["COMPLETE"] == 6 and status.best is not None


def test_resuming_on_postgresql_keeps_the_study(study_name: str, quick_spec, cache_dir: Path, tmp_path: Path,
                                                ip_expert) -> None:
    assert URL is not None
    first, created = create_study(study_name, quick_spec(), storage_url=URL, artifacts=str(tmp_path),
                                  cache_dir=cache_dir)
    again, created_again = create_study(study_name, quick_spec(), storage_url=URL, artifacts=str(tmp_path),
                                        cache_dir=cache_dir)
    assert created and not created_again and first._study_id == again._study_id
